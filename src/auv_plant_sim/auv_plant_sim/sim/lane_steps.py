"""The stages of a tick that run over a whole group of vehicles at once, for the compiled
closed loop (:mod:`auv_plant_sim.sim.compiled` compiles them with their names bound to the
cores' compiled rules: they restate no rule): the range estimator's pipeline of a sonar tick
(:func:`sonar_lanes`) and the controller of a control tick (:func:`control_lanes`).

A vehicle's operations and their order are those of the per-vehicle pipeline
(:mod:`auv_sonar_servo.estimator_pipeline`: screening, the stale filter dropped, predict and
bound when initialised and the interval is not zero, the gated update, coast) and controller
(:mod:`auv_sonar_servo.controller_pipeline`: the failsafe check, the sliding-mode law and its
integrator). Every lane computes them and keeps the results only where they apply (a used
return, a usable estimate: ``select``), so each loop over the lanes has no branches and LLVM
runs it four lanes per vector instruction (as the plant step); the kept values are those of
the lane alone, bit for bit. Their data are in flat arrays, one row of :data:`STRIDE` lanes
per quantity (:data:`FLOAT_ROWS`, :data:`INT_ROWS`, :data:`CONTROL_ROWS`): rows a constant
stride apart cannot overlap, so the loops need no run-time alias checks, which numba's
separate array arguments would (too many for LLVM to vectorise).
"""

from __future__ import annotations

import math
import types
from typing import Any, Callable

import numpy as np

#: Lanes per row (the compiled loop's ``LANES``; bound when compiled).
STRIDE = 128
#: The float rows: the filter state x (3) and covariance P (9, row-major); the return's range
#: (in) [m]; process noise q, measurement noise r [m^2] and gate threshold; the return's NIS
#: (out); the screening's last value [m].
FLOAT_ROWS = ('x0', 'x1', 'x2', 'p00', 'p01', 'p02', 'p10', 'p11', 'p12', 'p20', 'p21',
              'p22', 'value', 'q', 'r', 'gate', 'nis', 'last_value')
#: The integer rows: the filter initialised (0 / 1) and its consecutive rejections; the
#: stamps [ns] of the last valid, last used (``last_stamp``), last in-order and last accepted
#: return; the screening's identical-return run; the coast's confirmed count; and out, per
#: return: its status, whether it was used, out of order, a flood, and the estimate published.
INT_ROWS = ('initialized', 'rejects', 'last_valid', 'last_stamp', 'prev_in_order',
            'last_accepted', 'identical_run', 'confirmed', 'status', 'used', 'out_of_order',
            'flood', 'publish')
#: Row indices (:data:`FLOAT_ROWS`, then :data:`INT_ROWS`).
X0, P00, VALUE, Q, R, GATE, NIS, LAST_VALUE = 0, 3, 12, 13, 14, 15, 16, 17
(INIT, REJECTS, LAST_VALID, LAST_STAMP, PREV_IN_ORDER, LAST_ACCEPTED, IDENTICAL_RUN,
 CONFIRMED, STATUS, USED, OUT_OF_ORDER, FLOOD, PUBLISH) = range(len(INT_ROWS))

#: The controller's float rows: its input estimate [m, m/s] and error integral [m s]; the
#: law's parameters (the rows of ``compiled.VEHICLE_PARAMS`` from ``lambda1`` to ``z_limit``);
#: out, the command [rad/s] and the law's terms the histories record; the setpoint rate limit
#: [m/s] and the rate-limited commanded position [m] (NaN: none yet, or no limit).
CONTROL_ROWS = ('x_in', 'xdot_in', 'z_int', 'lambda1', 'lambda2', 'eta', 'phi', 'alpha_hat',
                'beta_hat', 'current_hat', 'max_propeller_speed', 'z_limit', 'n', 'sigma',
                'lambda1_x_err', 'lambda2_z', 'z', 'switching', 'rate_limit', 'x_ref')
#: Row indices of :data:`CONTROL_ROWS`: the input, the integral, the first parameter, the
#: command, the first recorded term (``sigma``; the others follow in order), the rate limit
#: and the commanded position.
X_IN, XDOT_IN, Z_INT, LAMBDA1, N_CMD, SIGMA, RATE_LIMIT, X_REF = 0, 1, 2, 3, 12, 13, 18, 19
LAW_PARAMS = 9

# bound to the compiled rules and constants by :func:`compile_lanes` (plain names here)
estimate_ok: Any = None
law_step: Any = None
reference_step: Any = None
screen: Any = None
stale_filter: Any = None
predict_parts: Any = None
bound_covariance: Any = None
filter_update: Any = None
coast: Any = None
select: Any = None
NEVER_NS = 0
FLOOD_STATUS = OUT_OF_ORDER_STATUS = 0


def lane_state(lanes: int, q: Any, r: Any, gate: Any, initial_variance: Any) -> tuple[Any, Any]:
    """The flat float and integer arrays of a group of ``lanes`` pipelines before the first
    return: filter state 0, covariance ``diag(initial_variance)``, not initialised, no return
    seen (``NEVER_NS`` stamps, NaN last value); ``q``, ``r``, ``gate`` the lanes' values
    (arrays of ``lanes``)."""
    S = STRIDE
    fs = np.zeros(len(FLOAT_ROWS) * S)
    ints = np.zeros(len(INT_ROWS) * S, dtype=np.int64)
    for j in range(lanes):
        fs[3 * S + j], fs[7 * S + j], fs[11 * S + j] = initial_variance
        fs[Q * S + j], fs[R * S + j], fs[GATE * S + j] = q[j], r[j], gate[j]
        fs[LAST_VALUE * S + j] = math.nan
        for row in (LAST_VALID, LAST_STAMP, PREV_IN_ORDER, LAST_ACCEPTED):
            ints[row * S + j] = NEVER_NS
    return fs, ints


def sonar_lanes(fs: Any, ints: Any, now: int, min_range32: float, max_range32: float,
                max_rate_hz: float, frozen_count: int, frozen_is_invalid: bool,
                min_range: float, max_range: float, coast_timeout: float, confirm_count: int,
                max_variance: Any, reacquire_count: int, initial_variance: Any,
                lanes: int) -> None:
    """One sonar tick's pipeline for lanes ``0..lanes-1`` of ``fs``, ``ints`` (see
    :func:`lane_state`; each lane's return in the ``value`` row), in place: the screening and
    coast state after it; where the return is used, the filter's state, covariance, flag and
    rejections after it, its status and NIS [1] (elsewhere the filter as it was, the status
    flood or out of order, NaN NIS); the return's flags and whether it publishes."""
    S = STRIDE
    for j in range(lanes):
        (out_of_order, flood, use, _, dt, z, ints[LAST_STAMP * S + j],
         ints[PREV_IN_ORDER * S + j], ints[IDENTICAL_RUN * S + j],
         fs[LAST_VALUE * S + j]) = screen(
            now, fs[VALUE * S + j], min_range32, max_range32, False, ints[LAST_STAMP * S + j],
            ints[PREV_IN_ORDER * S + j], ints[IDENTICAL_RUN * S + j], fs[LAST_VALUE * S + j],
            max_rate_hz, frozen_count, frozen_is_invalid)
        x = (fs[j], fs[S + j], fs[2 * S + j])
        P = ((fs[3 * S + j], fs[4 * S + j], fs[5 * S + j]),
             (fs[6 * S + j], fs[7 * S + j], fs[8 * S + j]),
             (fs[9 * S + j], fs[10 * S + j], fs[11 * S + j]))
        initialized, rejects = ints[INIT * S + j] != 0, ints[REJECTS * S + j]
        last_valid = ints[LAST_VALID * S + j]
        stale = stale_filter(use, z, min_range, max_range, now, last_valid, coast_timeout)
        init = initialized & (not stale)
        x_p, P_p = predict_parts(x, P, dt, fs[Q * S + j])
        x_p, P_p = select(init & (dt != 0.0), (x_p, bound_covariance(P_p, max_variance)),
                          (x, P))
        st, nis, x_u, P_u, init_u, rej_u = filter_update(
            x_p, P_p, init, rejects, z, min_range, max_range, fs[R * S + j],
            fs[GATE * S + j], reacquire_count, initial_variance)
        x_u, P_u, init_u, rej_u, st, nis = select(
            use, (x_u, P_u, init_u, rej_u, st, nis),
            (x, P, initialized, rejects, FLOOD_STATUS if flood else OUT_OF_ORDER_STATUS,
             math.nan))
        fs[j], fs[S + j], fs[2 * S + j] = x_u
        (fs[3 * S + j], fs[4 * S + j], fs[5 * S + j]), \
            (fs[6 * S + j], fs[7 * S + j], fs[8 * S + j]), \
            (fs[9 * S + j], fs[10 * S + j], fs[11 * S + j]) = P_u
        fs[NIS * S + j] = nis
        ints[INIT * S + j], ints[REJECTS * S + j], ints[STATUS * S + j] = init_u, rej_u, st
        (ints[PUBLISH * S + j], ints[LAST_ACCEPTED * S + j], ints[LAST_VALID * S + j],
         ints[CONFIRMED * S + j]) = coast(
            use, st, now, ints[LAST_ACCEPTED * S + j], last_valid, ints[CONFIRMED * S + j],
            coast_timeout, confirm_count)
        ints[USED * S + j], ints[OUT_OF_ORDER * S + j], ints[FLOOD * S + j] = (
            use, out_of_order, flood)


def control_state(lanes: int, params: Any, rate_limit: Any) -> Any:
    """The controller rows of a group of ``lanes`` (:data:`CONTROL_ROWS`) before the first
    control tick: zero integral and terms, no commanded position yet; ``params`` the law's
    parameters, shape (:data:`LAW_PARAMS`, ``lanes``), ``rate_limit`` the setpoint rate limit
    [m/s] per lane."""
    S = STRIDE
    cs = np.zeros(len(CONTROL_ROWS) * S)
    for i in range(LAW_PARAMS):
        for j in range(lanes):
            cs[(LAMBDA1 + i) * S + j] = params[i, j]
    for j in range(lanes):
        cs[RATE_LIMIT * S + j] = rate_limit[j]
        cs[X_REF * S + j] = math.nan
    return cs


def control_lanes(cs: Any, stamps: Any, now: int, step_dt: float, setpoint: float,
                  estimate_timeout: float, tanh_layer: bool, lanes: int) -> None:
    """One control tick for lanes ``0..lanes-1`` of ``cs`` (:func:`control_state`; each
    lane's input estimate in its rows, its stamp [ns] in ``stamps``), in place: where the
    estimate is usable (:func:`~auv_sonar_servo.controller_pipeline.estimate_ok`) the law's
    command, terms and integral after the step ``step_dt`` [s], toward the commanded position
    the setpoint rate limit leaves (:func:`~auv_sonar_servo.standoff.reference_step`, from the
    estimate at a lane's first step; ``setpoint`` itself where the limit is 0, as
    ``SlidingModeController`` has it); elsewhere the failsafe's zero command, the terms,
    integral and commanded position as they were."""
    S = STRIDE
    for j in range(lanes):
        x_in, xdot_in, z_int = cs[X_IN * S + j], cs[XDOT_IN * S + j], cs[Z_INT * S + j]
        ok = estimate_ok(now, stamps[j], x_in, xdot_in, estimate_timeout)
        rate, x_ref = cs[RATE_LIMIT * S + j], cs[X_REF * S + j]
        on = rate > 0.0
        x_com, xdot_com = reference_step(select(math.isnan(x_ref), x_in, x_ref), setpoint,
                                         rate, step_dt)
        xdot_com = select(on, xdot_com, 0.0)
        p = LAMBDA1 * S + j
        n, _, _, sigma, l1x, l2z, z, sw, _, _, z_next = law_step(
            z_int, x_in, xdot_in, step_dt, x_com, xdot_com, 0.0, cs[p], cs[p + S],
            cs[p + 2 * S], cs[p + 3 * S], tanh_layer, cs[p + 4 * S], cs[p + 5 * S],
            cs[p + 6 * S], cs[p + 7 * S], cs[p + 8 * S])
        t = SIGMA * S + j
        (cs[N_CMD * S + j], cs[t], cs[t + S], cs[t + 2 * S], cs[t + 3 * S], cs[t + 4 * S],
         cs[Z_INT * S + j], cs[X_REF * S + j]) = select(
            ok, (n, sigma, l1x, l2z, z, sw, z_next, select(on, x_com, math.nan)),
            (0.0, cs[t], cs[t + S], cs[t + 2 * S], cs[t + 3 * S], cs[t + 4 * S], z_int, x_ref))


def compile_lanes(jit: Callable[[Any], Any], func: Any, stride: int, **names: Any) -> Any:
    """``jit`` of ``func`` (of this module) with :data:`STRIDE` bound to ``stride`` and its
    rule and constant names to ``names`` (the compiled rules)."""
    scope = {**func.__globals__, 'STRIDE': stride, **names}
    return jit(types.FunctionType(func.__code__, scope, func.__name__, func.__defaults__))
