"""Namespaces, topic names and frame prefixes of one or several vehicles (pure, no rclpy).

One rule, used by the three nodes, the estimator's frame screening, ``auv-servo run
--vehicles N`` and the bag tools:

* Every vehicle topic is relative, so ``-r __ns:=/auv1`` moves a vehicle's whole graph to
  ``/auv1/sonar/range`` ...; ``/clock`` and ``/diagnostics`` (as ROS tools expect them) stay
  global. (The servo's own topic list: :mod:`auv_sonar_servo.topics`.)
* Frame ids are ``frame_prefix + frame`` (``'auv1/' + 'sonar'``). The ``frame_prefix``
  parameter of every node is resolved by :func:`resolve_frame_prefix`: empty (the default)
  derives it from the node's namespace (``/`` -> none, ``/auv1`` -> ``auv1/``), ``/`` forces no
  prefix, anything else is used with one trailing ``/``.
* Vehicle ``i`` (0-based) of a fleet lives in ``/auv{i+1}`` and draws noise from ``seed + i``.
"""

from __future__ import annotations

__all__ = ['normalize_namespace', 'namespace_prefix', 'resolve_frame_prefix', 'prefixed_frame',
           'topic_in', 'vehicle_namespace', 'vehicle_seed', 'diagnostic_name', 'node_section']

def normalize_namespace(namespace: str | None) -> str:
    """``None``, ``''`` or ``'/'`` -> ``'/'``; ``'auv1'`` or ``'/auv1/'`` -> ``'/auv1'``."""
    parts = [p for p in (namespace or '').split('/') if p]
    return '/' + '/'.join(parts)


def namespace_prefix(namespace: str | None) -> str:
    """The frame prefix of a namespace: ``'/'`` -> ``''``, ``'/a/auv1'`` -> ``'a/auv1/'``."""
    ns = normalize_namespace(namespace).strip('/')
    return f'{ns}/' if ns else ''


def resolve_frame_prefix(frame_prefix: str, namespace: str | None) -> str:
    """The prefix a node puts before its frame ids (see module docstring)."""
    if frame_prefix == '':
        return namespace_prefix(namespace)
    stripped = frame_prefix.strip('/')
    return f'{stripped}/' if stripped else ''


def prefixed_frame(prefix: str, frame: str) -> str:
    """``prefix + frame``; an empty ``frame`` (= any frame, in screening) stays empty."""
    return f'{prefix}{frame}' if frame else ''


def topic_in(namespace: str | None, topic: str) -> str:
    """Fully qualified name of a relative vehicle ``topic`` in ``namespace`` (global topics and
    absolute names are returned unchanged)."""
    if topic.startswith('/'):
        return topic
    ns = normalize_namespace(namespace)
    return f'/{topic}' if ns == '/' else f'{ns}/{topic}'


def vehicle_namespace(index: int) -> str:
    """Namespace of vehicle ``index`` (0-based) of a fleet: ``/auv1``, ``/auv2``, ..."""
    return f'/auv{index + 1}'


def vehicle_seed(seed: int, index: int) -> int:
    """Noise seed of vehicle ``index`` (0-based): ``seed + index``."""
    return int(seed) + int(index)


def diagnostic_name(namespace: str | None, node_name: str) -> str:
    """``DiagnosticStatus.name`` of a node: ``range_estimator``, ``auv1/range_estimator``."""
    return f'{namespace_prefix(namespace)}{node_name}'


def node_section(doc: object, node_name: str) -> dict | None:
    """The ``ros__parameters`` of ``node_name`` in a ROS parameter file's mapping: its
    ``/**/NAME`` section (any namespace, as the shipped ``config/*.yaml``), ``NAME`` or
    ``/NAME`` (the root namespace), else the first ``/NS/NAME`` (a ``ros2 param dump
    /auv1/NAME``), else None."""
    if not isinstance(doc, dict):
        return None
    namespaced = [k for k in doc if isinstance(k, str) and k.startswith('/')
                  and k.endswith(f'/{node_name}')]
    for key in (f'/**/{node_name}', node_name, f'/{node_name}', *namespaced):
        section = doc.get(key)
        if isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict):
            return section['ros__parameters']
    return None
