"""The topics of one vehicle's servo graph (pure, no rclpy): their relative names, the global ones,
and how a recorded topic name splits into vehicle namespace and topic."""

from __future__ import annotations

from auv_msgs_util.namespaces import normalize_namespace

__all__ = ['VEHICLE_TOPICS', 'GLOBAL_TOPICS', 'split_topic', 'namespaces_in']

VEHICLE_TOPICS = ('sonar/range', 'truth/odom', 'thruster/thrust', 'thruster/command',
                  'thruster/wrench', 'range_estimate', 'controller/state', 'disturbance_estimate',
                  'controller/lag_estimate', 'range_estimator/return_status', 'setpoint')
"""The relative topic names of one vehicle's graph."""
GLOBAL_TOPICS = ('/clock', '/diagnostics')
"""Topics that stay global under a namespace (one /clock, the ROS-wide /diagnostics)."""



def split_topic(topic: str) -> tuple[str, str] | None:
    """``'/auv1/sonar/range'`` -> ``('/auv1', 'sonar/range')``; None for a non-vehicle topic."""
    for rel in VEHICLE_TOPICS:
        if topic == f'/{rel}':
            return '/', rel
        if topic.endswith(f'/{rel}') and topic.startswith('/'):
            return normalize_namespace(topic[:-len(rel) - 1]), rel
    return None


def namespaces_in(topics: list[str] | tuple[str, ...] | set[str]) -> list[str]:
    """The vehicle namespaces with a ``sonar/range`` topic among ``topics``, sorted (``/auv2``
    before ``/auv10``)."""
    found = {s[0] for s in map(split_topic, topics) if s is not None and s[1] == 'sonar/range'}

    def key(ns: str) -> tuple:
        digits = ''.join(c for c in ns if c.isdigit())
        return (ns.rstrip('0123456789'), int(digits) if digits else -1, ns)
    return sorted(found, key=key)
