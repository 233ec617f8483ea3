"""The range filter's step of one sonar tick over a group of vehicles, for the compiled closed
loop (:mod:`auv_plant_sim.sim.compiled` compiles :func:`filter_lanes` with its names bound to
the cores' compiled rules: it restates no rule).

A vehicle's operations and their order are those of the per-vehicle pipeline (steps 4 and 5
of :mod:`auv_sonar_servo.estimator_pipeline`): the stale filter dropped, predict and bound
(when initialised and the interval is not zero), the gated update. Every lane computes them
and keeps the results only where its return is used (``select``), so the loop over the
lanes has no branches and LLVM runs it four lanes per vector instruction (as the plant
step); the kept values are those of the lane alone, bit for bit. Its data are in two flat
arrays, one row of :data:`STRIDE` lanes per quantity (:data:`FLOAT_ROWS`, :data:`INT_ROWS`):
rows a constant stride apart cannot overlap, so the loop needs no run-time alias checks,
which numba's separate array arguments would (too many for LLVM to vectorise).
"""

from __future__ import annotations

import types
from typing import Any, Callable

import numpy as np

#: Lanes per row (the compiled loop's ``LANES``; bound when compiled).
STRIDE = 128
#: The float rows: state x (3), covariance P (9, row-major), the return's range z [m] and
#: prediction interval dt [s], process noise q, measurement noise r, gate threshold, NIS.
FLOAT_ROWS = ('x0', 'x1', 'x2', 'p00', 'p01', 'p02', 'p10', 'p11', 'p12', 'p20', 'p21',
              'p22', 'z', 'dt', 'q', 'r', 'gate', 'nis')
#: The integer rows: the return used (0 / 1), the filter initialised (0 / 1), its consecutive
#: rejections, the stamp of the last valid return [ns], the return's status.
INT_ROWS = ('used', 'initialized', 'rejects', 'last_valid', 'status')
#: Float row indices: x0 (x1, x2 follow), p00 (the covariance rows follow), z, dt, q, r,
#: gate, nis; integer row indices: used, initialized, rejects, last_valid, status.
X0, P00, Z, DT, Q, R, GATE, NIS = 0, 3, 12, 13, 14, 15, 16, 17
USED, INIT, REJECTS, LAST_VALID, STATUS = range(5)

# bound to the compiled rules by :func:`compile_lanes` (plain names here)
stale_filter: Any = None
predict_parts: Any = None
bound_covariance: Any = None
filter_update: Any = None
select: Any = None


def lane_state(lanes: int, q: Any, r: Any, gate: Any, initial_variance: Any,
               never_ns: int) -> tuple[Any, Any]:
    """The flat float and integer arrays of a group of ``lanes`` filters before the first
    return: state 0, covariance ``diag(initial_variance)``, not initialised, no valid return
    (``never_ns``); ``q``, ``r``, ``gate`` the lanes' values (arrays of ``lanes``)."""
    fs = np.zeros(len(FLOAT_ROWS) * STRIDE)
    ints = np.zeros(len(INT_ROWS) * STRIDE, dtype=np.int64)
    for j in range(lanes):
        fs[3 * STRIDE + j], fs[7 * STRIDE + j], fs[11 * STRIDE + j] = initial_variance
        fs[Q * STRIDE + j], fs[R * STRIDE + j], fs[GATE * STRIDE + j] = q[j], r[j], gate[j]
        ints[LAST_VALID * STRIDE + j] = never_ns
    return fs, ints


def filter_lanes(fs: Any, ints: Any, now: int, min_range: float, max_range: float,
                 coast_timeout: float, max_variance: Any, reacquire_count: int,
                 initial_variance: Any, lanes: int) -> None:
    """One sonar tick's filter step for lanes ``0..lanes-1`` of ``fs``, ``ints`` (see
    :func:`lane_state`), in place: where the return is used, the state, covariance, flag,
    rejections, status and NIS [1] after it; elsewhere all as they were (the status of an
    unused return, flood or out of order, and NaN NIS set by the caller)."""
    S = STRIDE
    for j in range(lanes):
        x = (fs[j], fs[S + j], fs[2 * S + j])
        P = ((fs[3 * S + j], fs[4 * S + j], fs[5 * S + j]),
             (fs[6 * S + j], fs[7 * S + j], fs[8 * S + j]),
             (fs[9 * S + j], fs[10 * S + j], fs[11 * S + j]))
        z, dt, q = fs[Z * S + j], fs[DT * S + j], fs[Q * S + j]
        use, initialized = ints[USED * S + j] != 0, ints[INIT * S + j] != 0
        rejects, status, nis = ints[REJECTS * S + j], ints[STATUS * S + j], fs[NIS * S + j]
        stale = stale_filter(use, z, min_range, max_range, now, ints[LAST_VALID * S + j],
                             coast_timeout)
        init = initialized & (not stale)
        x_p, P_p = predict_parts(x, P, dt, q)
        x_p, P_p = select(init & (dt != 0.0), (x_p, bound_covariance(P_p, max_variance)),
                          (x, P))
        st, ni, x_u, P_u, init_u, rej_u = filter_update(
            x_p, P_p, init, rejects, z, min_range, max_range, fs[R * S + j],
            fs[GATE * S + j], reacquire_count, initial_variance)
        x_u, P_u, init_u, rej_u, st, ni = select(
            use, (x_u, P_u, init_u, rej_u, st, ni), (x, P, initialized, rejects, status, nis))
        fs[j], fs[S + j], fs[2 * S + j] = x_u
        (fs[3 * S + j], fs[4 * S + j], fs[5 * S + j]), \
            (fs[6 * S + j], fs[7 * S + j], fs[8 * S + j]), \
            (fs[9 * S + j], fs[10 * S + j], fs[11 * S + j]) = P_u
        fs[NIS * S + j] = ni
        ints[INIT * S + j], ints[REJECTS * S + j], ints[STATUS * S + j] = init_u, rej_u, st


def compile_lanes(jit: Callable[[Any], Any], func: Any, stride: int, **rules: Any) -> Any:
    """``jit`` of ``func`` (of this module) with :data:`STRIDE` bound to ``stride`` and its
    rule names to ``rules`` (the compiled ones)."""
    scope = {**func.__globals__, 'STRIDE': stride, **rules}
    return jit(types.FunctionType(func.__code__, scope, func.__name__, func.__defaults__))
