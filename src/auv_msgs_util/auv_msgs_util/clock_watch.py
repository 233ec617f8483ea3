"""Is one clock driving sim time? The rule over the publishers of ``/clock`` (pure, no rclpy).

A node on sim time (``use_sim_time`` true) takes its time from every message on its ``/clock``
topic. Two publishers there (a second plant started without ``publish_clock:=false``, a bag
played with ``--clock`` into a running simulation) interleave two time lines: the node's time
jumps back and forth, so estimates look stale, timers fire in bursts and the controller fails
safe, and nothing else says why.

:class:`ClockWatch` is fed, every poll, the nodes (fully qualified names) that publish the
node's clock topic; it returns a line to log only when that set changes: a WARN naming them
while there is more than one, an INFO when it is back to one or none. ``node_clock``
installs the poll on every managed node (``watch_clock``) and puts the warning on its
``/diagnostics``.
"""

from __future__ import annotations

from collections import Counter
from typing import Iterable, Sequence

__all__ = ['CLOCK_WATCH_PERIOD_S', 'WARN', 'INFO', 'UNNAMED', 'ClockWatch',
           'clock_publishers_warning', 'node_label']

#: How often the node polls the publishers of its clock topic [s] (steady time: a clock
#: that stopped must not stop the watch). One poll costs about 60 us (``rclpy`` graph query).
CLOCK_WATCH_PERIOD_S = 1.0
WARN = 'warn'
INFO = 'info'
#: The node name rmw reports for an endpoint whose node it has not yet discovered.
UNNAMED = '_NODE_NAME_UNKNOWN_'


def node_label(name: str, namespace: str) -> str:
    """Fully qualified node name: ``('plant_sim', '/sim2')`` -> ``'/sim2/plant_sim'``."""
    return namespace.rstrip('/') + '/' + name


def _unnamed(name: str) -> bool:
    return UNNAMED in name


def _listed(publishers: Sequence[str]) -> str:
    counts = Counter('(unnamed node)' if _unnamed(p) else p for p in publishers)
    return ', '.join(name if n == 1 else f'{name} (x{n})' for name, n in sorted(counts.items()))


def clock_publishers_warning(publishers: Sequence[str], topic: str = '/clock') -> str | None:
    """The warning for these publishers of ``topic`` (one line), or None for one or none.

    Parameters
    ----------
    publishers : sequence of str
        Fully qualified name of the node behind each publisher (two nodes of one name, or a
        node with two publishers, appear twice: listed once with ``(x2)``).
    topic : str
        The clock topic the node subscribes (``/clock`` unless remapped).
    """
    if len(publishers) <= 1:
        return None
    return (f'{len(publishers)} publishers on {topic}: {_listed(publishers)}; sim time jumps '
            'between their clocks (estimates go stale, the controller fails safe): keep one '
            'clock source (start any other plant with publish_clock:=false)')


class ClockWatch:
    """What to say about the publishers of one clock topic, once per change of their set.

    Parameters
    ----------
    topic : str
        The clock topic (named in the lines).

    Attributes
    ----------
    publishers : tuple of str
        The publishers seen at the last :meth:`update` (sorted).
    warning : str or None
        The current warning (:func:`clock_publishers_warning`), None while all is well.
    """

    def __init__(self, topic: str = '/clock') -> None:
        self.topic = topic
        self.publishers: tuple[str, ...] = ()
        self.warning: str | None = None
        self._key: tuple[tuple[str, ...], bool] = ((), True)
        self._held: tuple[tuple[str, ...], bool] | None = None

    def update(self, publishers: Iterable[str],
               listening: bool = True) -> tuple[str, str] | None:
        """Record the publishers seen now; return ``(level, line)`` to log, or None.

        Parameters
        ----------
        publishers : iterable of str
            Fully qualified node name behind each publisher of the clock topic.
        listening : bool
            Whether the node subscribes the topic now (off sim time, or a node whose time
            is set directly, cannot be confused by it: no warning).

        Returns
        -------
        tuple of (str, str) or None
            ``(WARN, line)`` when the set changed and has more than one publisher,
            ``(INFO, line)`` when a warned-about set is back to one or none, else None. A new
            set with a publisher whose node is not yet named (:data:`UNNAMED`, just
            discovered) is held back one poll, so its name usually comes in the same line.
        """
        seen = tuple(sorted(publishers))
        key = (seen, bool(listening))
        if key == self._key:
            self._held = None
            return None
        if any(map(_unnamed, seen)) and self._held != key:
            self._held = key
            return None
        self._held = None
        self._key = key
        self.publishers = seen
        before = self.warning
        self.warning = clock_publishers_warning(seen, self.topic) if listening else None
        if self.warning is not None:
            return WARN, self.warning
        if before is not None:
            now = ('no longer followed (off sim time)' if not listening else
                   f'one publisher again: {seen[0]}' if seen else 'no publisher')
            return INFO, f'{self.topic}: {now}'
        return None
