"""Sonar latency: each return delivered late, stamped at acquisition (pure numpy core).

A return acquired at ``t_a`` [s] keeps the header stamp ``t_a`` and is due for delivery at::

    t_due = max(t_a + latency + J,  t_due of the previous return),   J ~ U[0, latency_jitter]

The ``max`` keeps the order of acquisition: a real driver hands its returns on in the order it
took them (one serial link, one queue), so a short jitter after a long one makes the later
return wait rather than overtake (the estimator's screening would drop an overtaken return as
out of order). A return is delivered at the first tick (plant step) at or after its due time,
so the delay is quantised up to the plant period.

The jitter ``J`` comes from a generator of its own, seeded ``[seed, JITTER_STREAM]``, and is
drawn only when ``latency_jitter > 0``: the sonar's own draws (noise, faults, stamps) are the
same with or without latency. One seed per batch row (a sweep): each row draws one jitter per
return, shared by the row's other axes, as :class:`~auv_plant_sim.plant.sonar.RowStreams`
shares the noise; one seed for the batch: one generator draws the whole batch.

:class:`DeliveryQueue` holds the returns in flight, batch-shaped; the plant node (one sonar)
and the closed-loop simulation (a batch) both queue and deliver through it.
"""

from __future__ import annotations

from typing import Any, Iterator, NamedTuple, Sequence, cast

import numpy as np

JITTER_STREAM = 0x1A7E
"""Second word of the jitter generator's seed ``[seed, JITTER_STREAM]``."""


def has_latency(params: Any) -> bool:
    """The sonar parameters ``params`` delay their returns (latency or jitter > 0)."""
    return params.latency > 0.0 or params.latency_jitter > 0.0


class Delivery(NamedTuple):
    """Returns delivered at one tick, batch-shaped.

    Attributes
    ----------
    present : ndarray of bool (or bool for one sonar)
        The element has a return delivered now.
    stamp_ns : ndarray of int64 (or int)
        Acquisition stamp [ns] (only where present).
    payload : tuple
        What was queued with the return (ranges [m] etc., each batch-shaped).
    """

    present: Any
    stamp_ns: Any
    payload: tuple


class DeliveryQueue:
    """Returns in flight from acquisition to delivery (FIFO per element).

    Parameters
    ----------
    seed : int or sequence of int
        The sonar's seed (one, or one per batch row); the jitter's generator is seeded
        ``[seed, JITTER_STREAM]``.
    batch_shape : tuple of int
        Number of independent sonars.
    """

    def __init__(self, seed: int | Sequence[int], batch_shape: tuple[int, ...] = ()) -> None:
        self.batch_shape = tuple(batch_shape)
        self._per_row = np.ndim(seed) > 0
        seeds = list(cast(Sequence[int], seed)) if self._per_row else [int(cast(int, seed))]
        self._rngs = [np.random.default_rng([int(s), JITTER_STREAM]) for s in seeds]
        self._entries: list[list[Any]] = []       # [due_ns, stamp_ns, delivered, payload]
        self._last_due: Any = None

    def __len__(self) -> int:
        return len(self._entries)

    def _jitter(self, width: float) -> Any:
        shape = self.batch_shape
        if width <= 0.0:
            return np.zeros(shape) if shape else 0.0
        if not self._per_row:
            draw = self._rngs[0].uniform(0.0, width, shape)
            return draw if shape else float(draw)
        values = np.array([g.uniform(0.0, width) for g in self._rngs])
        return np.broadcast_to(values.reshape((-1,) + (1,) * (len(shape) - 1)), shape).copy()

    def push(self, acquired_ns: int, stamp_ns: Any, latency: float, jitter: float,
             *payload: Any) -> Any:
        """Queue the return acquired at ``acquired_ns`` [ns] with header stamp ``stamp_ns``
        (the acquisition time, or what a faulty driver stamps), ``latency`` [s] and
        ``latency_jitter`` [s]; returns its due time [ns] (per element)."""
        delay = latency + self._jitter(jitter)
        due_ns = acquired_ns + np.round(np.asarray(delay) * 1e9).astype(np.int64)
        if self._last_due is not None:
            due_ns = np.maximum(due_ns, self._last_due)
        due: Any = due_ns if self.batch_shape else int(due_ns)
        self._last_due = due
        delivered = np.zeros(self.batch_shape, dtype=bool) if self.batch_shape else False
        self._entries.append([due, stamp_ns, delivered, payload])
        return due

    def pop_due(self, now_ns: int) -> Iterator[Delivery]:
        """Yield, oldest first, each queued return due at ``now_ns`` [ns] for some element
        (an element may receive several at one tick), and forget those fully delivered."""
        for entry in list(self._entries):
            due, stamp, delivered, payload = entry
            if not self.batch_shape:
                if due > now_ns:
                    break                       # in order: nothing later is due either
                entry[2] = True
                yield Delivery(True, stamp, payload)
                continue
            is_due = due <= now_ns
            present = is_due & ~delivered
            if np.any(present):
                entry[2] = delivered | present
                yield Delivery(present, stamp, payload)
            elif not np.any(is_due):
                break                           # every element waits for this one
        while self._entries and np.all(self._entries[0][2]):
            self._entries.pop(0)
