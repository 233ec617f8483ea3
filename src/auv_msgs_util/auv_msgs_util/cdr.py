"""Fixed-offset decoders of the few CDR fields the analysis needs (no rclpy, no copies).

Little-endian CDR only; offsets relative to the 4-byte encapsulation header. A message that
is not little-endian CDR raises :class:`CdrError`; a short or malformed one raises
``struct.error`` or ``IndexError`` (callers name the topic).
"""

from __future__ import annotations

import struct

__all__ = ['CdrError', 'decode_joint_state', 'decode_odometry', 'decode_point_stamped_x',
           'decode_range_return',
           'decode_range', 'decode_range_variance']


class CdrError(ValueError):
    """A message is not little-endian CDR."""


_I4 = struct.Struct('<i')
_U4 = struct.Struct('<I')
_II = struct.Struct('<iI')
_RANGE_TAIL = struct.Struct('<fffff')
_D3 = struct.Struct('<ddd')
_D1 = struct.Struct('<d')


def _header(data: bytes) -> tuple[float, int]:
    """(stamp [s], offset after frame_id, relative to the CDR body) of a std_msgs/Header."""
    if len(data) < 16 or data[1] != 1:
        raise CdrError('message is not little-endian CDR')
    sec, nsec = _II.unpack_from(data, 4)
    (n,) = _U4.unpack_from(data, 12)
    return sec + nsec * 1e-9, 12 + n


def _align(pos: int, a: int) -> int:
    return (pos + a - 1) & ~(a - 1)


def decode_range(data: bytes) -> tuple[float, float, float, float]:
    """(stamp [s], range, min_range, max_range) of a CDR sensor_msgs/msg/Range."""
    t, p = _header(data)
    p = _align(p + 1, 4)  # after radiation_type (uint8)
    _fov, rmin, rmax, r, _var = _RANGE_TAIL.unpack_from(data, p + 4)
    return t, r, rmin, rmax


def decode_range_return(data: bytes) -> tuple[int, float, float, float, str, int, float]:
    """(stamp [ns], range, min_range, max_range [m], frame_id, radiation_type, variance
    [m^2]) of a CDR sensor_msgs/msg/Range: every field the range estimator's screening,
    validity and signal-quality rules use (the order of its ``SonarReturn``)."""
    _t, p = _header(data)
    sec, nsec = _II.unpack_from(data, 4)
    (n,) = _U4.unpack_from(data, 12)
    frame_id = bytes(data[16:16 + max(n - 1, 0)]).decode('utf-8', errors='replace')
    kind = data[4 + p]
    p = _align(p + 1, 4)
    _fov, rmin, rmax, r, var = _RANGE_TAIL.unpack_from(data, p + 4)
    return sec * 1_000_000_000 + nsec, r, rmin, rmax, frame_id, kind, var


def decode_range_variance(data: bytes) -> tuple[float, float, float]:
    """(stamp [s], range [m], variance [m^2]) of a CDR sensor_msgs/msg/Range."""
    t, p = _header(data)
    p = _align(p + 1, 4)
    _fov, _rmin, _rmax, r, var = _RANGE_TAIL.unpack_from(data, p + 4)
    return t, r, var


def decode_odometry(data: bytes) -> tuple[float, float, float, float, float]:
    """(stamp [s], position x, twist linear x, pose cov[0], twist cov[0]) of nav_msgs/Odometry."""
    t, p = _header(data)
    p = _align(p, 4)
    (n,) = _U4.unpack_from(data, p + 4)
    p = _align(p + 4 + n, 8)
    (x,) = _D1.unpack_from(data, p + 4)
    pc = p + 7 * 8
    (pc0,) = _D1.unpack_from(data, pc + 4)
    tw = pc + 36 * 8
    (vx,) = _D1.unpack_from(data, tw + 4)
    (tc0,) = _D1.unpack_from(data, tw + 6 * 8 + 4)
    return t, x, vx, pc0, tc0


def decode_joint_state(data: bytes) -> tuple[float, list[str], list[float], list[float]]:
    """(stamp [s], names, positions, velocities) of a CDR sensor_msgs/msg/JointState."""
    t, p = _header(data)
    p = _align(p, 4)
    (count,) = _U4.unpack_from(data, p + 4)
    p += 4
    names = []
    for _ in range(count):
        p = _align(p, 4)
        (n,) = _U4.unpack_from(data, p + 4)
        names.append(data[p + 8:p + 8 + n - 1].decode('utf-8', 'replace'))
        p += 4 + n
    arrays = []
    for _ in range(2):
        p = _align(p, 4)
        (m,) = _U4.unpack_from(data, p + 4)
        p += 4
        if m:
            p = _align(p, 8)
            arrays.append(list(struct.unpack_from(f'<{m}d', data, p + 4)))
            p += 8 * m
        else:
            arrays.append([])
    return t, names, arrays[0], arrays[1]


def decode_point_stamped_x(data: bytes) -> tuple[float, float]:
    """(stamp [s], point.x) of a CDR geometry_msgs/msg/PointStamped."""
    t, p = _header(data)
    p = _align(p, 8)
    (x,) = _D1.unpack_from(data, p + 4)
    return t, x
