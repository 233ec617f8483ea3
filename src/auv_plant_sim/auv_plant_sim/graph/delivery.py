"""In-process delivery of the graph's own topics in lockstep (``graph.DIRECT_DELIVERY``).

Every node of an ``auv-servo run`` graph lives in one process, so a message of one of the
graph's own topics need not cross the middleware to reach the graph's other nodes: each
publisher's ``publish`` is wrapped (:func:`deliver_in_process`) so that one call

- hands the message to the graph's own subscribers of that topic at once, by calling their
  callbacks with the message itself, its 32-bit ``float`` fields rounded in place as the wire
  rounds them (``sensor_msgs/Range``), or with the message as the wire carries it when such a
  field is nested deeper (:func:`wire_rounding`): a callback sees exactly what its
  subscription would have delivered;
- serializes the message once (:mod:`auv_plant_sim.graph.encode` for the graph's frequent
  types), and only when someone needs the bytes: the recorder's queue
  for the topic (:meth:`auv_msgs_util.recorder.BagRecorder.fed_queue`, written at its next
  drain as a subscription's messages were) or a subscriber elsewhere;
- publishes nothing on the middleware while the graph's own subscriptions are the topic's
  only ones. When another subscriber is matched (``ros2 topic echo``, a second recorder, a
  test's node: a late one gets every message from then on) the bytes are published instead of
  called back, and every subscriber, the graph's own included, takes them from the middleware
  as before (the lockstep then waits for them as it did).

The graph's subscriptions stay, so messages from other publishers (a foreign or hostile one)
still arrive through the executor. A lockstep step then waits for nothing in flight: the
sonar return is filtered and the estimate reaches the controller inside the plant's publish,
the command reaches the plant inside the controller's timer callback. Inactive lifecycle
publishers drop their messages as before (``is_activated``).
"""

from __future__ import annotations

import importlib
import time
from array import array
from collections.abc import Callable, Collection, Iterable
from functools import lru_cache
from typing import Any

from rclpy.serialization import deserialize_message, serialize_message

from auv_plant_sim.graph.encode import encoder_for

__all__ = ['deliver_in_process', 'wire_exact', 'wire_rounding']


def _nested(kind: str) -> type | None:
    """The message class a field type names (``pkg/Name``, an array or sequence of it), or
    None for a basic type."""
    base = (kind.split('<', 1)[1].split('>', 1)[0].split(',')[0].strip()
            if kind.startswith('sequence<') else kind.split('[', 1)[0])
    if '/' not in base:
        return None
    pkg, name = base.split('/')
    nested: type = getattr(importlib.import_module(f'{pkg}.msg'), name)
    return nested


@lru_cache(maxsize=None)
def wire_exact(msg_type: Any) -> bool:
    """Whether every field of ``msg_type`` holds after a CDR round trip exactly the value a
    Python message holds (False when some field, nested ones included, is a scalar 32-bit
    ``float``: Python keeps it as a 64-bit float, the wire rounds it; arrays and sequences of
    ``float`` are 32-bit in Python too)."""
    for kind in msg_type.get_fields_and_field_types().values():
        nested = _nested(kind)
        if kind == 'float' or (nested is not None and not wire_exact(nested)):
            return False
    return True


@lru_cache(maxsize=None)
def wire_rounding(msg_type: Any) -> tuple[str, ...] | None:
    """The fields of ``msg_type`` to round to 32 bits so that a Python message holds what a
    CDR round trip gives: ``()`` when :func:`wire_exact`, the top-level scalar ``float``
    fields when every nested message is exact, None when a nested field needs rounding."""
    rounded = []
    for name, kind in msg_type.get_fields_and_field_types().items():
        nested = _nested(kind)
        if kind == 'float':
            rounded.append(name)
        elif nested is not None and not wire_exact(nested):
            return None
    return tuple(rounded)


def _float32(value: float) -> float:
    # the C cast of the message's conversion to its C struct, as the wire carries the field
    return array('f', (value,))[0]


def _wrap(publisher: Any, consumers: list[Callable[[Any], None]], own: int,
          queue: list[tuple[bytes, int]] | None) -> None:
    publish = publisher.publish       # the publisher's own (lifecycle check included)
    msg_type = publisher.msg_type
    rounding = wire_rounding(msg_type)
    serialize = encoder_for(msg_type) or serialize_message    # the graph's types: struct
    exact = rounding is not None      # the message itself can be delivered
    remote = publisher.handle.get_subscription_count    # (the public call, less its guard)
    active = (lambda: publisher.is_activated) if hasattr(publisher, 'is_activated') \
        else (lambda: True)

    def direct_publish(msg: Any) -> None:
        if not active():
            publish(msg)               # an inactive lifecycle publisher drops it
            return
        raw = isinstance(msg, bytes)
        elsewhere = remote() > own       # a subscriber besides the graph's own
        direct = bool(consumers) and not elsewhere
        data = b''
        if raw:
            data = msg
        elif queue is not None or elsewhere or (direct and not exact):
            data = serialize(msg)
        if elsewhere:
            publish(data)                # to every subscriber, the graph's own included
        if queue is not None:
            queue.append((data, time.time_ns()))
        if direct:
            if exact and not raw:
                delivered = msg
                for name in rounding or ():
                    setattr(msg, name, _float32(getattr(msg, name)))
            else:
                delivered = deserialize_message(data, msg_type)
            for callback in consumers:
                callback(delivered)

    publisher.publish = direct_publish


def deliver_in_process(nodes: Iterable[Any], topics: Collection[str],
                       fed: Callable[[str], list[tuple[bytes, int]] | None]) -> list[str]:
    """Wrap the publishers of ``nodes`` on ``topics`` for in-process delivery (module
    docstring) and return the topics wired.

    ``fed(topic)`` is the recorder's queue of (CDR bytes, publish time [ns, wall]) for that
    topic, or None when nothing records it. The subscriptions of ``nodes`` on ``topics`` (a
    message callback each, not raw) are the ones called directly.
    """
    nodes = list(nodes)
    wired = sorted({pub.topic_name for n in nodes for pub in n.publishers
                    if pub.topic_name in topics})
    consumers: dict[str, list[Callable[[Any], None]]] = {t: [] for t in wired}
    for node in nodes:
        for sub in node.subscriptions:
            if sub.topic_name in consumers and not sub.raw:
                consumers[sub.topic_name].append(sub.callback)
    for node in nodes:
        for pub in node.publishers:
            if pub.topic_name in consumers:
                own = len(consumers[pub.topic_name])
                _wrap(pub, consumers[pub.topic_name], own, fed(pub.topic_name))
    return wired
