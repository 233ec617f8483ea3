"""Delayed-measurement update of the range filter: a late return fused at its stamp, the
estimate handed on predicted to its arrival (pure numpy, batch-shaped).

A sonar return acquired at ``t_s`` (its header stamp) arrives at ``t_a = t_s + d``. The
filter predicts by stamp differences (:mod:`auv_sonar_servo.estimator_pipeline`), so after
the return its state is the posterior at the stamp, ``x(t_s | t_s)``: the return is fused at
the time it was taken, with no buffer to roll back, because between two returns the
filter has no other input (no command, no second sensor) whose fusion would have to be re-run.
A filter that keeps ``(stamp, x, P)`` at every predict, rolls back to ``t_s``, updates and
re-runs its predictions to ``t_a`` reaches the same estimate, since the constant-acceleration
prediction composes, ``F(a) F(b) = F(a + b)`` and ``F(b) Q(a) F(b)^T + Q(b) = Q(a + b)``
(equal to rounding; ``tests/test_sonar_latency.py`` checks it).

The estimate handed on (``/range_estimate``, the controller's input) is that posterior,
stamped ``t_s``: the controller knows its age, and its latency predictor
(:mod:`auv_sonar_servo.latency_predictor`) carries it to now through the commands sent since.
With ``predict_to_arrival`` (off by default) the estimator instead predicts the posterior over
the delay ``h = max(0, t_a - t_s)`` with its own, command-blind, constant-acceleration model::

    x(t_a | t_s) = F(h) x(t_s | t_s),   P(t_a | t_s) = F(h) P(t_s | t_s) F(h)^T + Q(h)

(the covariance capped as every prediction is) and stamps it ``t_s + h``; the filter's own state
stays at ``t_s`` for the next return. ``h = 0`` (a return that arrives at its stamp, or a
receiver whose clock lags the stamp) leaves the estimate bit for bit the posterior.
docs/sonar_latency.md compares the two.

:class:`DelayStats` keeps what ``/diagnostics`` reports: the delivery delay ``t_a - t_s`` of
the received returns (mean and max) and the count of delayed updates (returns the filter took
at a stamp older than their arrival).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from auv_sonar_servo.batch_ops import logical_not, where
from auv_sonar_servo.range_estimator import RangeEstimator


def horizon_s(now_ns: Any, filter_ns: Any, compensate: Any) -> Any:
    """Prediction horizon [s] of the estimate handed on at ``now_ns`` from a filter at
    ``filter_ns`` [ns]: ``max(0, now - filter)`` with ``compensate`` (``predict_to_arrival``),
    else 0 (elementwise)."""
    late = compensate & (now_ns > filter_ns)
    return where(late, (now_ns - filter_ns) * 1e-9, 0.0)


def estimate_stamp_ns(now_ns: Any, filter_ns: Any, compensate: Any) -> Any:
    """Stamp [ns] of the estimate handed on: ``now_ns`` where it was predicted to it, else the
    filter's own time ``filter_ns`` (elementwise)."""
    return where(compensate & (now_ns > filter_ns), now_ns, filter_ns)


def delayed_estimate(estimator: RangeEstimator, filter_ns: Any,
                     now_ns: Any) -> tuple[np.ndarray, np.ndarray, Any]:
    """The estimate handed on at ``now_ns`` [ns]: ``(x, P, stamp_ns)``, the filter's state
    (at ``filter_ns``, the stamp of its last return) predicted over :func:`horizon_s` by the
    filter's own rule, the filter unchanged."""
    compensate = bool(estimator.params.predict_to_arrival)
    h = horizon_s(now_ns, filter_ns, compensate)
    if not np.any(np.asarray(h) > 0.0):
        return estimator.x, estimator.P, filter_ns
    x, P = estimator.predicted(h)
    return x, P, estimate_stamp_ns(now_ns, filter_ns, compensate)


class DelayStats:
    """Delivery delay of the received returns and the delayed updates, batch-shaped.

    Attributes
    ----------
    count : int or ndarray of int
        Returns whose delay was measured.
    sum_s, max_s : float or ndarray
        Sum and largest delivery delay ``arrival - stamp`` [s] (max NaN before any).
    delayed_updates : int or ndarray of int
        Returns the filter took at a stamp older than their arrival.
    """

    def __init__(self, batch_shape: tuple[int, ...] = ()) -> None:
        shape = tuple(batch_shape)
        self.count: Any = np.zeros(shape, dtype=np.int64) if shape else 0
        self.sum_s: Any = np.zeros(shape) if shape else 0.0
        self.max_s: Any = np.full(shape, np.nan) if shape else float('nan')
        self.delayed_updates: Any = np.zeros(shape, dtype=np.int64) if shape else 0

    def add(self, received: Any, used: Any, stamp_ns: Any, now_ns: Any) -> None:
        """Account one return per element: ``received`` (its delay is measured), ``used``
        (it reached the filter) with header ``stamp_ns`` at arrival ``now_ns`` [ns]."""
        delay = (now_ns - stamp_ns) * 1e-9
        self.count = self.count + received
        self.sum_s = self.sum_s + where(received, delay, 0.0)
        self.max_s = where(received & logical_not(self.max_s >= delay), delay, self.max_s)
        self.delayed_updates = self.delayed_updates + (used & (delay > 0.0))

    @property
    def mean_s(self) -> Any:
        """Mean delivery delay [s] (NaN before any return)."""
        return where(self.count > 0, self.sum_s / np.maximum(self.count, 1), np.nan)
