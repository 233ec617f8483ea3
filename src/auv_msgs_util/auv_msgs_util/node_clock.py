"""The watch over the publishers of a node's clock topic (rclpy side of
:mod:`auv_msgs_util.clock_watch`): on sim time a node says in its log and on its
``/diagnostics`` when more than one node publishes its ``/clock``. Installed on every node by
``ros_params.declare_parameters``.
"""

from __future__ import annotations

from weakref import WeakKeyDictionary

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from auv_msgs_util.clock_watch import CLOCK_WATCH_PERIOD_S, WARN, ClockWatch, node_label

__all__ = ['watch_clock', 'add_clock_diagnostics']

_WATCHES: WeakKeyDictionary[Node, ClockWatch] = WeakKeyDictionary()


def watch_clock(node: Node, period_s: float = CLOCK_WATCH_PERIOD_S) -> ClockWatch:
    """Poll the publishers of ``node``'s clock topic every ``period_s`` [s] and log changes.

    The topic is ``/clock`` as the node resolves it (remapping applies, as to the
    subscription of its time source). A poll on sim time hands the fully qualified names of
    the publishing nodes (``get_publishers_info_by_topic``) to a :class:`ClockWatch`, which
    decides what to log: one WARN per change of a set of more than one, one INFO when it is
    back to one. A node that neither subscribes nor publishes the topic itself (its time set
    directly by an in-process runner) and a node off sim time are not warned. The timer runs
    on steady time, so a clock that stopped does not stop the watch.

    Returns
    -------
    ClockWatch
        The watch (its ``warning`` is what :func:`add_clock_diagnostics` reports).
    """
    topic = node.resolve_topic_name('/clock')
    watch = ClockWatch(topic)
    _WATCHES[node] = watch
    me = (node.get_name(), node.get_namespace())

    def poll() -> None:
        if node.get_parameter('use_sim_time').value:
            infos = node.get_publishers_info_by_topic(topic)
            publishers = [node_label(i.node_name, i.node_namespace) for i in infos]
            # a node that reads the clock, or publishes it itself (a plant owning time)
            listening = len(publishers) < 2 or any(
                (i.node_name, i.node_namespace) == me for i in infos) or any(
                (i.node_name, i.node_namespace) == me
                for i in node.get_subscriptions_info_by_topic(topic))
        else:
            publishers, listening = [], False
        said = watch.update(publishers, listening)
        if said is not None:
            level, line = said
            if level == WARN:       # one call site per severity (rclpy's logger insists)
                node.get_logger().warning(line)
            else:
                node.get_logger().info(line)

    node.create_timer(period_s, poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
    return watch


def add_clock_diagnostics(node: Node, status: DiagnosticStatus) -> DiagnosticStatus:
    """Add ``node``'s clock warning (:func:`watch_clock`) to ``status`` and return it.

    While more than one node publishes the clock topic the level is at least WARN, the
    message ends with ``; N publishers on /clock: /a, /b`` and the key ``clock_publishers``
    lists them; otherwise ``status`` is unchanged.
    """
    watch = _WATCHES.get(node)
    if watch is None or watch.warning is None:
        return status
    names = ', '.join(sorted(set(watch.publishers)))
    if status.level < DiagnosticStatus.WARN:
        status.level = DiagnosticStatus.WARN
    status.message += (f'; {len(watch.publishers)} publishers on {watch.topic}: {names}'
                       if status.message else watch.warning)
    status.values.append(KeyValue(key='clock_publishers', value=names))
    return status
