"""QoS profiles <-> rosbag2 ``offered_qos_profiles`` YAML (metadata version 9)."""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import yaml

from auv_msgs_util.bag_common import BagError

__all__ = ['qos_dict_to_ints', 'qos_profile_to_yaml', 'qos_profiles_from_yaml',
           'qos_profiles_to_dicts']

_INFINITE_NS = 2**63 - 1

# --------------------------------------------------------------------------------------
# QoS <-> rosbag2 YAML (metadata version 9: policies as lowercase strings)
# --------------------------------------------------------------------------------------

# rmw enum value -> rmw_qos_*_policy_to_str() text (rosbag2_storage/qos.cpp, version >= 9).
_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
               4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown',
               5: 'best_available'}
_POLICIES = {'history': _HISTORY, 'reliability': _RELIABILITY,
             'durability': _DURABILITY, 'liveliness': _LIVELINESS}
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
_QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
             'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')


def _policy_str(kind: str, value: Any) -> str:
    table = _POLICIES[kind]
    if isinstance(value, str):
        text = value.strip().lower()
        if text in table.values():
            return text
        raise BagError(f'unknown QoS {kind} policy {value!r}')
    try:
        return table[int(value)]
    except (KeyError, TypeError, ValueError):
        raise BagError(f'unknown QoS {kind} policy {value!r}') from None


def _policy_int(kind: str, value: Any) -> int:
    table = _POLICIES[kind]
    if isinstance(value, str):
        for num, text in table.items():
            if text == value.strip().lower():
                return num
        return 3 if kind != 'liveliness' else 4  # unknown
    return int(value)


def _duration_dict(value: Any) -> dict[str, int]:
    """Return ``{sec, nsec}`` from an rclpy Duration, int ns, float s or ``{sec, nsec}``."""
    if isinstance(value, Mapping):
        return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
    if hasattr(value, 'nanoseconds'):
        ns = int(value.nanoseconds)
    elif isinstance(value, float):
        ns = int(round(value * 1e9))
    else:
        ns = int(value)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profiles_to_dicts(profiles: Iterable[Any]) -> list[dict[str, Any]]:
    """Convert rclpy ``QoSProfile`` objects (or dicts) to rosbag2 v9 QoS dicts.

    Parameters
    ----------
    profiles
        ``rclpy.qos.QoSProfile`` instances or mappings with the rosbag2 keys; policy values
        may be enums, ints or strings, durations rclpy ``Duration``, ns ints or ``{sec, nsec}``.

    Returns
    -------
    list of dict
        Ordered like rosbag2: history, depth, reliability, durability, deadline, lifespan,
        liveliness, liveliness_lease_duration, avoid_ros_namespace_conventions.
    """
    out: list[dict[str, Any]] = []
    for prof in profiles:
        if isinstance(prof, Mapping):
            get = prof.get
        else:
            def get(key: str, default: Any = None, _p: Any = prof) -> Any:
                return getattr(_p, key, default)
        dct: dict[str, Any] = {
            'history': _policy_str('history', get('history', 3)),
            'depth': int(get('depth', 0) or 0),
            'reliability': _policy_str('reliability', get('reliability', 3)),
            'durability': _policy_str('durability', get('durability', 3)),
            'deadline': _duration_dict(get('deadline', 0)),
            'lifespan': _duration_dict(get('lifespan', 0)),
            'liveliness': _policy_str('liveliness', get('liveliness', 4)),
            'liveliness_lease_duration': _duration_dict(get('liveliness_lease_duration', 0)),
            'avoid_ros_namespace_conventions': bool(get('avoid_ros_namespace_conventions',
                                                        False)),
        }
        out.append(dct)
    return out


def qos_profile_to_yaml(profiles: Iterable[Any]) -> str:
    """Serialize QoS profiles as rosbag2 Jazzy's ``offered_qos_profiles`` channel metadata.

    Byte-for-byte what ``rosbag2_storage::serialize_rclcpp_qos_vector`` (yaml-cpp
    ``YAML::Dump``, metadata version 9) emits: a block sequence, policies as strings,
    durations as ``{sec, nsec}``, no trailing newline; ``[]`` for no profiles.
    """
    dcts = qos_profiles_to_dicts(profiles)
    if not dcts:
        return '[]'
    lines: list[str] = []
    for dct in dcts:
        first = True
        for key in _QOS_KEYS:
            prefix = '- ' if first else '  '
            first = False
            val = dct[key]
            if key in _DURATIONS:
                lines.append(f'{prefix}{key}:')
                lines.append(f'    sec: {val["sec"]}')
                lines.append(f'    nsec: {val["nsec"]}')
            elif isinstance(val, bool):
                lines.append(f'{prefix}{key}: {"true" if val else "false"}')
            else:
                lines.append(f'{prefix}{key}: {val}')
    return '\n'.join(lines)


def qos_profiles_from_yaml(text: str | list | None) -> list[dict[str, Any]]:
    """Parse ``offered_qos_profiles`` (v8 integer or v9 string form) into v9 dicts.

    Returns an empty list for empty input; raises :class:`BagError` on malformed YAML.
    """
    if not text:
        return []
    try:
        items = yaml.safe_load(text) if isinstance(text, str) else text
    except yaml.YAMLError as exc:
        raise BagError(f'malformed offered_qos_profiles YAML: {str(exc).splitlines()[0]}') \
            from None
    if not items:
        return []
    if not isinstance(items, list) or not all(isinstance(x, Mapping) for x in items):
        raise BagError('malformed offered_qos_profiles: expected a list of QoS mappings')
    try:
        return qos_profiles_to_dicts(items)
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f'malformed offered_qos_profiles entry: {exc}') from None


def qos_dict_to_ints(dct: Mapping[str, Any]) -> dict[str, Any]:
    """Return a v9 QoS dict with policies as rmw integers and durations as ns."""
    out = dict(dct)
    for kind in _POLICIES:
        out[kind] = _policy_int(kind, dct[kind])
    for key in _DURATIONS:
        d = dct[key]
        out[key] = min(int(d['sec']) * 1_000_000_000 + int(d['nsec']), _INFINITE_NS)
    return out
