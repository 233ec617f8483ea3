"""Re-acquisition that refuses to lock on to multipath (pure, no rclpy).

The gated filter (:mod:`auv_sonar_servo.range_estimator`) re-acquires on the newest return
after ``reacquire_count`` rejections in a row, so that a target that really moved is
followed. A sonar locked on to a false echo for longer -- a second bounce at twice the range,
a reflector at a fixed range -- would be followed too. With ``multipath_check`` the run of
rejected returns is a *candidate track* (time ``t`` from the run's first rejection, range
``z``), and a re-acquire must agree with the motion the accepted returns explained: the
*motion reference*, a straight line ``r_ref(t) = a + b t`` fitted to the accepted returns by
least squares with weights ``exp(-age / MOTION_WINDOW_S)`` and carried on through the run
(the filter's own rate is too noisy with a fast filter, and its prediction extrapolates the
acceleration too, drifting within a second); a second bounce in a long run of rejections
joins it at half its range, the true range it carries, so that the reference follows the
vehicle through the echo:

* the return is not closer to twice the reference range than to it
  (``|z - 2 r_ref| < |z - r_ref|``, i.e. ``z > 1.5 r_ref``: the second-bounce signature);
  such returns do not join the candidate track;
* the candidate track holds at least :data:`MIN_CANDIDATE` returns, and its range rate,
  the least-squares slope of ``z`` over ``t``, is within
  ``multipath_rate_tolerance`` [m/s] of ``b`` (a target that moved keeps the vehicle's
  range rate; a second bounce changes at twice it, a fixed-range reflector not at all).

Otherwise the re-acquire is refused (``multipath_suspected`` counted, the candidate's range
kept for /diagnostics), the filter keeps coasting and the estimate stays withheld, so the
controller's estimate timeout holds the vehicle in its failsafe. The covariance grows while
the filter coasts, and the gate widens with it: during a run of rejections a second-bounce
return is not accepted through the gate either, and after :data:`LONG_RUN` rejections or
while suspected a return passes the gate only if a re-acquire on it would be allowed; once a
re-acquire is due, an allowed return re-acquires (a fresh filter, confirmed by
``confirm_count`` returns before it is published) rather than updating the coasted state. A
candidate that persists for ``multipath_hold_s`` [s] after the first refusal is taken as a
real change and re-acquired (the filter re-initialises on it, as after any re-acquire).

Every function is elementwise on Python floats and batch arrays alike.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from auv_sonar_servo.batch_ops import logical_not, maximum, where

__all__ = ['MOTION_WINDOW_S', 'NEVER_REACQUIRE', 'looks_double', 'candidate_rate',
           'candidate_add', 'motion_shift', 'motion_fit', 'multipath_gate', 'multipath_after']

MOTION_WINDOW_S = 1.0
"""Time constant of the motion reference's weights [s]."""
LONG_RUN = 3
"""Rejections in a row after which the gate, widened by the coasting filter's covariance,
takes a return only as a re-acquire would (agreeing with the motion reference)."""
MIN_CANDIDATE = 5
"""Returns the candidate track needs before its rate is trusted."""
NEVER_REACQUIRE = 2 ** 62
"""A re-acquire count no run of rejections reaches (a refused re-acquire)."""


def looks_double(z: Any, r_pred: Any) -> Any:
    """The return ``z`` [m] is closer to twice the predicted range ``r_pred`` [m] than to it
    (False for NaN)."""
    return abs(z - 2.0 * r_pred) < abs(z - r_pred)


def candidate_add(sums: tuple, t: Any, z: Any, take: Any) -> tuple:
    """The least-squares sums ``(n, sum t, sum z, sum t^2, sum t z)`` of the candidate track
    with the return ``(t [s], z [m])`` added where ``take``."""
    n, st, sz, stt, stz = sums
    zz = where(take, z, 0.0)
    tt = where(take, t, 0.0)
    return (n + where(take, 1.0, 0.0), st + tt, sz + zz, stt + tt * tt, stz + tt * zz)


def candidate_rate(sums: tuple) -> Any:
    """Least-squares slope [m/s] of the candidate track's ranges over time (NaN for fewer
    than two distinct times)."""
    n, st, sz, stt, stz = sums
    den = n * stt - st * st
    return where(den > 0.0, (n * stz - st * sz) / where(den > 0.0, den, 1.0), math.nan)


def motion_shift(sums: tuple, dt: Any) -> tuple:
    """The weighted sums ``(w, sum w t, sum w z, sum w t^2, sum w t z)`` of the motion
    reference, ``t`` the age (negative) of each return [s], moved on by ``dt`` [s] and their
    weights decayed by ``exp(-dt / MOTION_WINDOW_S)``."""
    n, st, sz, stt, stz = sums
    k = (math.exp(-dt / MOTION_WINDOW_S) if isinstance(dt, (int, float))
         else np.exp(-np.asarray(dt) / MOTION_WINDOW_S))
    return (k * n, k * (st - n * dt), k * sz, k * (stt - 2.0 * dt * st + n * dt * dt),
            k * (stz - dt * sz))


def motion_fit(sums: tuple, r_pred: Any, rate_pred: Any) -> tuple:
    """Range [m] and range rate [m/s] of the motion reference now (``t = 0``): the weighted
    least-squares line, a constant for one return, the filter's prediction for none."""
    n, st, sz, stt, stz = sums
    den = n * stt - st * st
    ok = den > 1e-12 * maximum(n * n, 1e-300)
    b = where(ok, (n * stz - st * sz) / where(ok, den, 1.0), 0.0)
    some = n > 0.0
    a = where(some, (sz - b * st) / where(some, n, 1.0), r_pred)
    return a, where(some, b, rate_pred)


def multipath_gate(z: Any, r_pred: Any, rate_pred: Any, rejects: Any, run_t: Any, dt: Any,
                   sums: tuple, motion: tuple, suspect_t: Any, gate_threshold: Any,
                   reacquire_count: int, rate_tolerance: float, hold_s: float) -> tuple:
    """The gate and re-acquire count in force for the return ``z`` [m], given the filter's
    predicted range ``r_pred`` [m] and rate ``rate_pred`` [m/s], the consecutive rejections
    so far, the candidate track (its time ``run_t`` [s] at the last return, the prediction
    interval ``dt`` [s], its ``sums``), the motion reference's sums at the last return and
    the time since the first refusal ``suspect_t`` [s] (NaN: none). Returns ``(gate,
    reacquire_count, t, sums, motion, second)``: the candidate track with this return, the
    motion reference moved on to it and whether the return is read as a second bounce of the
    true range (the signature after :data:`LONG_RUN` rejections), for
    :func:`multipath_after`."""
    run = rejects > 0
    t = where(run, run_t + dt, 0.0)          # (the sums are empty at no rejection)
    motion = motion_shift(motion, dt)
    r_ref, v_ref = motion_fit(motion, r_pred, rate_pred)
    double = looks_double(z, r_ref)
    with_z = candidate_add(sums, t, z, (abs(z) < math.inf) & logical_not(double))
    agrees = (with_z[0] >= MIN_CANDIDATE) & (abs(candidate_rate(with_z) - v_ref)
                                              <= rate_tolerance)
    held = suspect_t + dt >= hold_s           # the time since the first refusal, now
    allowed = (agrees & logical_not(double)) | held
    count = where(allowed, reacquire_count, NEVER_REACQUIRE)
    # (a re-acquire due: the gate takes nothing, so an allowed return re-acquires: the state
    # coasted through the run is stale, and a fresh filter is confirmed before publishing)
    gate = where((rejects + 1 >= reacquire_count) | (run & double)
                 | (((suspect_t >= 0.0) | (rejects >= LONG_RUN)) & logical_not(allowed)),
                 -1.0, gate_threshold)
    return gate, count, t, with_z, motion, (rejects >= LONG_RUN) & double


def multipath_after(status_rejected: Any, status_invalid: Any, refused: Any, fresh: Any,
                    second: Any, z: Any, t: Any, dt: Any, with_z: tuple, sums: tuple,
                    motion: tuple, run_t: Any, suspect_t: Any, candidate: Any) -> tuple:
    """The candidate track after the filter's decision: a rejected return joins it, an
    invalid one lets its time run on, any other status ends it. ``refused``: the re-acquire
    was due but refused (starts or continues the suspicion); ``fresh``: the filter
    (re-)initialised on it, which starts the motion reference afresh (an accepted return
    joins it); a rejected ``second`` bounce joins it at half its range, the true range it
    carries (so that the reference follows the vehicle through the echo, the failsafe's drift
    included). Returns ``(sums, motion, run_t, suspect_t, candidate)``, ``candidate`` the
    last refused return's range [m]."""
    keep = status_rejected | status_invalid
    zero = 0.0 * t
    sums = tuple(where(status_rejected, a, where(status_invalid, b, zero))
                 for a, b in zip(with_z, sums))
    run_t = where(keep, where(status_rejected, t, run_t + dt), zero)
    active = suspect_t >= 0.0
    suspect_t = where(keep, where(active, suspect_t + dt, where(refused, zero, suspect_t)),
                      math.nan)
    candidate = where(refused, z, candidate)
    took = (logical_not(keep) | (status_rejected & second)) & (abs(z) < math.inf)
    seen = where(status_rejected, 0.5 * z, z)
    motion = tuple(where(fresh, zero, m) + where(took, e, zero)
                   for m, e in zip(motion, (1.0, 0.0, seen, 0.0, 0.0)))
    return sums, motion, run_t, suspect_t, candidate
