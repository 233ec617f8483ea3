"""CDR encoders of the graph's most frequent message types, for the recorder's bytes in
lockstep (:mod:`auv_plant_sim.graph.delivery`): ``struct`` packing of the fields in their
wire layout (little-endian CDR, XCDR1 alignment relative to the body), a few times cheaper
than ``rclpy.serialization.serialize_message``'s conversion to a C message. Each encoder's
bytes decode to the message it was given (``tests/test_graph_delivery.py`` checks this
against ``deserialize_message``); the padding bytes are zeros.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Callable
from typing import Any

from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Range

__all__ = ['encoder_for']

_ENCAPSULATION = b'\x00\x01\x00\x00'     # CDR, little-endian
_STAMP = struct.Struct('<iI')
_U4 = struct.Struct('<I')
_D6 = struct.Struct('<6d')
_D7 = struct.Struct('<7d')
_F5 = struct.Struct('<5f')
_NAMES: dict[tuple[str, ...], bytes] = {}   # a JointState's names, encoded (names repeat)


def _string(buf: bytearray, text: str) -> None:
    buf += b'\x00' * (-len(buf) % 4)
    data = text.encode()
    buf += _U4.pack(len(data) + 1)
    buf += data
    buf += b'\x00'


def _header(buf: bytearray, header: Any) -> None:
    stamp = header.stamp
    buf += _STAMP.pack(stamp.sec, stamp.nanosec)
    _string(buf, header.frame_id)


def _doubles(buf: bytearray, values: Any) -> None:
    # a sequence<double> (array.array('d')): its length, then 8-aligned values if any
    buf += b'\x00' * (-len(buf) % 4)
    buf += _U4.pack(len(values))
    if len(values):
        buf += b'\x00' * (-len(buf) % 8)
        buf += values.tobytes()


def _joint_state(msg: Any) -> bytes:
    buf = bytearray(_ENCAPSULATION)
    body = bytearray()
    _header(body, msg.header)
    names = tuple(msg.name)
    encoded = _NAMES.get(names)
    if encoded is None:       # 4-aligned where it starts, so its padding is its own
        part = bytearray()
        part += _U4.pack(len(names))
        for name in names:
            _string(part, name)
        encoded = bytes(part)
        if len(_NAMES) < 64:
            _NAMES[names] = encoded
    body += b'\x00' * (-len(body) % 4)
    body += encoded
    for values in (msg.position, msg.velocity, msg.effort):
        _doubles(body, values)
    buf += body
    return bytes(buf)


def _odometry(msg: Any) -> bytes:
    body = bytearray()
    _header(body, msg.header)
    _string(body, msg.child_frame_id)
    body += b'\x00' * (-len(body) % 8)
    pose, twist = msg.pose, msg.twist
    p, o = pose.pose.position, pose.pose.orientation
    body += _D7.pack(p.x, p.y, p.z, o.x, o.y, o.z, o.w)
    body += pose.covariance.astype('<f8', copy=False).tobytes()
    lin, ang = twist.twist.linear, twist.twist.angular
    body += _D6.pack(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
    body += twist.covariance.astype('<f8', copy=False).tobytes()
    return _ENCAPSULATION + bytes(body)


def _wrench_stamped(msg: Any) -> bytes:
    body = bytearray()
    _header(body, msg.header)
    body += b'\x00' * (-len(body) % 8)
    f, t = msg.wrench.force, msg.wrench.torque
    body += _D6.pack(f.x, f.y, f.z, t.x, t.y, t.z)
    return _ENCAPSULATION + bytes(body)


def _clock(msg: Any) -> bytes:
    stamp = msg.clock
    return _ENCAPSULATION + _STAMP.pack(stamp.sec, stamp.nanosec)


def _range(msg: Any) -> bytes:
    body = bytearray()
    _header(body, msg.header)
    body += bytes((msg.radiation_type,))
    body += b'\x00' * (-len(body) % 4)
    body += _F5.pack(msg.field_of_view, msg.min_range, msg.max_range, msg.range, msg.variance)
    return _ENCAPSULATION + bytes(body)


_ENCODERS: dict[type, Callable[[Any], bytes]] = {
    JointState: _joint_state, Odometry: _odometry, WrenchStamped: _wrench_stamped,
    Clock: _clock, Range: _range}


def encoder_for(msg_type: type) -> Callable[[Any], bytes] | None:
    """The CDR encoder of ``msg_type`` (None: no encoder here, or a big-endian host, where
    the ``array`` bytes are not the wire's). A message it cannot pack (a value outside its
    field's range) is serialized by rclpy, which then says why."""
    encode = _ENCODERS.get(msg_type) if sys.byteorder == 'little' else None
    if encode is None:
        return None

    def safe(msg: Any) -> bytes:
        try:
            return encode(msg)
        except (struct.error, OverflowError, ValueError, TypeError):
            return serialize_message(msg)

    return safe
