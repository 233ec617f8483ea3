"""In-process delivery of the graph's own topics in lockstep (``graph.DIRECT_DELIVERY``).

Every node of an ``auv-servo run`` graph lives in one process, so a message of one of the
graph's own topics need not cross the middleware to reach the graph's other nodes: each
publisher's ``publish`` is wrapped (:func:`deliver_in_process`) so that one call

- hands the message to the graph's own subscribers of that topic at once, by calling their
  callbacks (their ROS subscriptions are destroyed, so nothing arrives twice): the message
  itself when every field survives the wire unchanged, else (a ``float`` field, which the
  wire rounds to 32 bits) the message as the wire carries it, so a callback sees exactly what a
  subscription would have delivered;
- serializes the message once, and only when someone needs the bytes: the recorder's queue
  for the topic (:meth:`auv_msgs_util.recorder.BagRecorder.fed_queue`, written at its next
  drain as a subscription's messages were) and a subscriber in another process;
- publishes those bytes on the middleware only while the topic has a subscriber there
  (``ros2 topic echo``, another recorder: a late one gets every message from then on).

A lockstep step then waits for nothing in flight: the sonar return is filtered and the
estimate reaches the controller inside the plant's publish, the command reaches the plant
inside the controller's timer callback. Inactive lifecycle publishers drop their messages as
before (``is_activated``). The foreign-publisher checks are unchanged (the publishers stay).
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Collection, Iterable
from functools import lru_cache
from typing import Any

from rclpy.serialization import deserialize_message, serialize_message

__all__ = ['deliver_in_process', 'wire_exact']


@lru_cache(maxsize=None)
def wire_exact(msg_type: type) -> bool:
    """Whether every field of ``msg_type`` holds after a CDR round trip exactly the value a
    Python message holds (False when some field, nested ones included, is a scalar 32-bit
    ``float``: Python keeps it as a 64-bit float, the wire rounds it)."""
    for field in msg_type.get_fields_and_field_types().values():
        base = (field.split('<', 1)[1].split('>', 1)[0].split(',')[0].strip()
                if field.startswith('sequence<') else field.split('[', 1)[0])
        if field == 'float':
            return False
        if '/' in base:
            pkg, name = base.split('/')
            nested = getattr(importlib.import_module(f'{pkg}.msg'), name)
            if not wire_exact(nested):
                return False
    return True


def _wrap(publisher: Any, consumers: list[Callable[[Any], None]],
          queue: list[tuple[bytes, int]] | None) -> None:
    publish = publisher.publish       # the publisher's own (lifecycle check included)
    msg_type = publisher.msg_type
    exact = wire_exact(msg_type)
    remote = publisher.get_subscription_count
    active = (lambda: publisher.is_activated) if hasattr(publisher, 'is_activated') \
        else (lambda: True)

    def direct_publish(msg: Any) -> None:
        if not active():
            publish(msg)               # an inactive lifecycle publisher drops it
            return
        raw = isinstance(msg, bytes)
        data = msg if raw else None
        elsewhere = remote() > 0
        if data is None and (queue is not None or elsewhere or (consumers and not exact)):
            data = serialize_message(msg)
        if elsewhere:
            publish(data)
        if queue is not None:
            queue.append((data, time.time_ns()))
        if consumers:
            delivered = msg if exact and not raw else deserialize_message(data, msg_type)
            for callback in consumers:
                callback(delivered)

    publisher.publish = direct_publish


def deliver_in_process(nodes: Iterable[Any], topics: Collection[str],
                       fed: Callable[[str], list[tuple[bytes, int]] | None]) -> list[str]:
    """Wrap the publishers of ``nodes`` on ``topics`` for in-process delivery (module
    docstring) and return the topics wired.

    ``fed(topic)`` is the recorder's queue of (CDR bytes, publish time [ns, wall]) for that
    topic, or None when nothing records it. The subscriptions of ``nodes`` on ``topics`` are
    destroyed: their callbacks are called by the publishers instead.
    """
    nodes = list(nodes)
    wired = sorted({pub.topic_name for n in nodes for pub in n.publishers
                    if pub.topic_name in topics})
    consumers: dict[str, list[Callable[[Any], None]]] = {t: [] for t in wired}
    for node in nodes:
        for sub in list(node.subscriptions):
            if sub.topic_name in consumers and not sub.raw:
                consumers[sub.topic_name].append(sub.callback)
                node.destroy_subscription(sub)
    for node in nodes:
        for pub in node.publishers:
            if pub.topic_name in consumers:
                _wrap(pub, consumers[pub.topic_name], fed(pub.topic_name))
    return wired
