"""What the Foxglove bridge forwards on each channel, and how often (no rclpy, no SDK import).

:class:`ServedTopic` is one advertised topic with its client count; :class:`RateLimit` is the
per-channel token bucket that thins a faster-than-real-time stream for the live view;
:class:`Forward` is the callable of a raw ROS subscription that logs to a channel through it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

from auv_msgs_util.errors import UserError

__all__ = ['BURST_S', 'DEFAULT_MAX_RATE_HZ', 'TIME_BROADCAST_NS', 'Forward', 'RateLimit',
           'ServedTopic', 'check_max_rate']

#: Messages a channel forwards per second of wall time on average at most (0: every
#: message), with bursts of :data:`BURST_S` of that rate. A run faster than real time
#: publishes its 20 Hz topics at 2 kHz (100x); no display shows more than ~100 frames a
#: second, and serializing and sending every message cost the lockstep graph 22-51 % of its
#: wall time with one client (benchmarks/bench_foxglove.py). At real time every message of a
#: topic up to 100 Hz is forwarded, its jitter absorbed by the burst.
DEFAULT_MAX_RATE_HZ = 100.0
#: Burst a channel may forward at once, in seconds of ``max_rate_hz`` (at least 1 message).
BURST_S = 0.1
#: Shortest wall time between two time broadcasts from /clock [ns].
TIME_BROADCAST_NS = 10_000_000


@dataclass
class ServedTopic:
    """One advertised topic; its ROS subscription exists only while a client wants it (for
    /clock, the time source: while any client subscribes to a channel), and never for a
    topic the bridge's ``tap`` forwards."""

    type_name: str
    msg_type: type
    qos: Any
    channel: Any
    sub: Any = None
    clients: int = 0
    tokens: float = 0.0          # the rate limit's token bucket (refilled from last_ns)
    last_ns: int = 0             # monotonic time of the bucket's last refill [ns]


def check_max_rate(value: float, name: str = '--max-rate') -> float:
    """``value`` [Hz] as a float if it is a number >= 0 (0: every message), else a
    :class:`UserError` naming ``name``: the one check of the bridge's option, of ``auv-servo
    run --foxglove-max-rate`` and of :class:`RateLimit`."""
    if not (isinstance(value, (int, float)) and value >= 0.0):
        raise UserError(f'{name} = {value} is not allowed: must be >= 0 Hz (0: every message)')
    return float(value)


class RateLimit:
    """The token bucket of every channel: ``max_rate_hz`` messages per second of wall time on
    average, bursts of :data:`BURST_S` of it (at least one message); 0 (or inf) forwards
    every message. ``max_rate_hz`` may be set later (checked by :func:`check_max_rate`).
    """

    def __init__(self, max_rate_hz: float = DEFAULT_MAX_RATE_HZ) -> None:
        self.max_rate_hz = max_rate_hz

    @property
    def max_rate_hz(self) -> float:
        """The average rate [Hz] (0: every message)."""
        return self._max_rate_hz

    @max_rate_hz.setter
    def max_rate_hz(self, value: float) -> None:
        self._max_rate_hz = check_max_rate(value)
        unlimited = value == 0 or value == float('inf')
        self._per_ns = 0.0 if unlimited else value * 1e-9
        self._burst = 0.0 if unlimited else max(1.0, value * BURST_S)

    def due(self, served: ServedTopic) -> bool:
        """True (and a token taken from ``served``'s bucket) if it may forward a message now."""
        rate = self._per_ns
        if rate == 0.0:
            return True
        now = time.monotonic_ns()
        tokens = min(self._burst, served.tokens + (now - served.last_ns) * rate)
        served.last_ns = now
        if tokens < 1.0:
            served.tokens = tokens
            return False
        served.tokens = tokens - 1.0
        return True


class Forward:
    """Callable of one raw subscription: CDR bytes -> the topic's Foxglove channel, while a
    client subscribes to it and ``limit`` (the bridge's :class:`RateLimit`) allows;
    ``on_clock(data)`` too, for /clock."""

    __slots__ = ('served', 'limit', 'channel', 'now_ns', 'on_clock')

    def __init__(self, served: ServedTopic, limit: RateLimit,
                 now_ns: Callable[[], int], on_clock: Any = None) -> None:
        self.served, self.limit = served, limit
        self.channel = served.channel.base   # the SDK's native channel: one call per message
        self.now_ns = now_ns
        self.on_clock = on_clock

    def __call__(self, data: bytes) -> None:
        if self.served.clients > 0 and self.limit.due(self.served):
            self.channel.log(data, self.now_ns(), None)
        if self.on_clock is not None:
            self.on_clock(data)
