"""The closed loop compiled per vehicle with numba: the engine of sweeps (same results as
:func:`auv_plant_sim.sim.engine.simulate`'s numpy path, several times faster).

The numpy path steps a whole batch one plant tick at a time, a few dozen array operations per
tick, each a pass over memory. This engine runs a group of :data:`LANES` vehicles' whole runs
in one compiled loop, their state in a few small arrays that stay in the processor's cache,
each stage of a tick a loop over the group (the estimator pipeline of a sonar tick and the
controller, :mod:`~auv_plant_sim.sim.lane_steps`, and the usual plant step are loops without
branches that LLVM vectorises). It does not restate any rule: it compiles the cores' own
scalar functions, the ones the nodes run on Python floats, by loading each function's code
with its callees replaced by their compiled versions (:func:`jit_rule`):

========================================  ================================================
rule                                      function (module)
========================================  ================================================
sonar no-return codes (REP-117)           ``no_return_codes`` (:mod:`.sonar`)
screening, frozen detection, validity     ``screen`` (:mod:`auv_sonar_servo.estimator_pipeline`)
Kalman predict, covariance bound          ``predict_parts``, ``bound_covariance``
                                          (:mod:`~auv_sonar_servo.range_estimator`)
stale filter dropped after a gap          ``stale_filter`` (the pipeline module, as ``screen``)
gate, re-acquisition, Kalman update       ``filter_update``, ``update_parts`` (same)
confirm and coast (publish or withhold)   ``coast`` (:mod:`~auv_sonar_servo.estimator_pipeline`)
controller step length, failsafe          ``control_interval``, ``estimate_ok``
                                          (:mod:`~auv_sonar_servo.controller_pipeline`)
sliding-mode law, anti-windup integrator  ``law_step`` (:mod:`~auv_sonar_servo.sliding_mode`)
setpoint rate limit                       ``reference_step`` (:mod:`~auv_sonar_servo.standoff`)
command timeout, RK4 sub-steps, plant     ``command_stale``, ``substeps_for_speed``,
                                          ``rk4``, ``thruster_rk4`` (:mod:`.dynamics`)
========================================  ================================================

What the loop itself decides is only the order of a tick, which is
:func:`~auv_plant_sim.sim.engine.simulate`'s: events (those changing the setpoint, the
current or the target position, :func:`~auv_plant_sim.sim.support.event_schedule`), sonar
return, estimator, controller, record, plant step. The sonar noise is drawn before the run
from the same seeded generators, in the same order, with the spikes' and random dropouts'
draws (:func:`~auv_plant_sim.sim.draws.draw_noise`).

Scope: what :func:`~auv_plant_sim.sim.support.unsupported` does not name. Bad sonar values,
stamp disorder, spikes or random dropouts with Gaussian noise, other events, the
beyond-the-paper controller features and full histories (``record=True``) take the numpy
path; ``simulate`` chooses (its ``engine`` argument). Spikes and random dropouts (with uniform
or no noise), dropout and frozen windows, thruster lag, the setpoint rate limit, perfect-state
runs and per-vehicle parameters (a sweep point per column) are compiled. One difference by
design: the numpy path takes the RK4 sub-step count of the fastest vehicle of the batch,
this one each vehicle's own (a run does not depend on its chunk); both give 1 sub-step
except for a diverged vehicle or a far larger step than the shipped scenarios.
"""

from __future__ import annotations

import math
import types
from typing import Any, Callable, cast, Collection, Sequence

import numba
import numpy as np

from auv_plant_sim.plant import dynamics, thruster as thruster_module
from auv_plant_sim.plant import sonar as sonar_module
from auv_plant_sim.sim import lane_steps, tick
from auv_plant_sim.sim.cache import cache_dir
from auv_plant_sim.sim.draws import draw_noise
from auv_plant_sim.sim.support import HISTORIES, event_schedule, unsupported
from auv_sonar_servo import (batch_ops, controller_pipeline, estimator_pipeline,
                             range_estimator, screening, sliding_mode, standoff)
from auv_sonar_servo.range_estimator import STATUS_NAMES

_JIT: dict[str, Any] = dict(nogil=True, cache=False, error_model='numpy')


def jit_rule(func: Callable[..., Any], **callees: Any) -> Any:
    """Compile ``func`` (a core's pure scalar rule) with numba, its global names ``callees``
    bound to compiled functions instead of the module's own (the text is the core's)."""
    scope = dict(func.__globals__)
    scope.update(callees)
    clone = types.FunctionType(func.__code__, scope, func.__name__, func.__defaults__,
                               func.__closure__)
    return numba.njit(inline='always', **_JIT)(clone)


# batch_ops' scalar ops compiled (the builtins and math functions among them numba types
# itself): the meaning batch_ops gives them for one element
_INLINE: dict[str, Any] = dict(inline='always', **_JIT)
_ops = {name: numba.njit(**_INLINE)(op) if isinstance(op, types.FunctionType) else op
        for name, op in batch_ops.SCALAR_OPS.items()}
_ns = jit_rule(estimator_pipeline.ns_to_s)
no_return_codes = jit_rule(sonar_module.no_return_codes, where=_ops['where'])
screen = jit_rule(estimator_pipeline.screen, where=_ops['where'],
                  logical_not=_ops['logical_not'], too_fast=jit_rule(screening.too_fast),
                  ns_to_s=_ns, frozen_run=jit_rule(estimator_pipeline.frozen_run))
coast = jit_rule(estimator_pipeline.coast, where=_ops['where'], ns_to_s=_ns)
measurement_valid = jit_rule(range_estimator.measurement_valid, isfinite=_ops['isfinite'])
stale_filter = jit_rule(estimator_pipeline.stale_filter, ns_to_s=_ns,
                        measurement_valid=measurement_valid)
predict_parts = jit_rule(range_estimator.predict_parts)
bound_covariance = jit_rule(range_estimator.bound_covariance, **_ops)
filter_update = jit_rule(range_estimator.filter_update,
                         update_parts=jit_rule(range_estimator.update_parts),
                         measurement_valid=measurement_valid, **_ops)
control_interval = jit_rule(controller_pipeline.control_interval)
estimate_ok = jit_rule(controller_pipeline.estimate_ok, isfinite=_ops['isfinite'])
law_step = jit_rule(sliding_mode.law_step,
                    integrate_error=jit_rule(sliding_mode.integrate_error, **_ops), **_ops)
command_stale = jit_rule(dynamics.command_stale)
substeps_for_speed = jit_rule(dynamics.substeps_for_speed,
                              substeps_from_need=jit_rule(dynamics.substeps_from_need), **_ops)
sonar_due = jit_rule(tick.sonar_due)
control_due = jit_rule(tick.control_due)
plant_due = jit_rule(tick.plant_due)
on_period = jit_rule(tick.on_period)
_plant: dict[str, Any] = dict(_ops)     # the thruster's and plant's rules, callees first
for _rule in thruster_module.RULES + dynamics.PLANT_RULES:
    _plant[_rule.__name__] = jit_rule(_rule, **_plant)
rk4, thruster_rk4, state_thrust = _plant['rk4'], _plant['thruster_rk4'], _plant['state_thrust']

#: Per-vehicle parameters, the rows of the loop's ``pv`` argument.
VEHICLE_PARAMS = ('alpha', 'beta', 'current', 'tau', 'plant_max_speed', 'speed_floor',
                  'decay_half', 'decay_full', 'process_noise', 'measurement_noise',
                  'gate_threshold', 'lambda1', 'lambda2', 'eta', 'phi', 'alpha_hat',
                  'beta_hat', 'current_hat', 'max_propeller_speed', 'z_limit'
                  ) + dynamics.THRUSTER_ROWS + (    # _TM: the first (th[0] .. th[7], special)
                  'setpoint_rate_limit',)
(_ALPHA, _BETA, _CURRENT, _TAU, _PLANT_NMAX, _FLOOR, _DECAY_HALF, _DECAY_FULL, _Q, _R, _GATE,
 _L1, _L2, _ETA, _PHI, _AHAT, _BHAT, _CHAT, _NMAX, _ZLIM, _TM) = range(
    len(VEHICLE_PARAMS) - len(dynamics.THRUSTER_ROWS))
_RATE = VEHICLE_PARAMS.index('setpoint_rate_limit')
_NEVER = int(estimator_pipeline.NEVER_NS)
_NO_ESTIMATE = int(controller_pipeline.NO_ESTIMATE_NS)
_NO_COMMAND = int(dynamics.NO_COMMAND_NS)
_OUT_OF_ORDER, _FLOOD = estimator_pipeline.OUT_OF_ORDER, estimator_pipeline.FLOOD
_LF = lane_steps
#: Rows of the loop's ``counts``: the filter statuses, then the pipeline's own counts.
COUNT_NAMES = STATUS_NAMES + ('received', 'processed', 'published', 'foreign',
                              'out_of_order', 'flood')
# (a simulated sonar has no foreign returns: the 'foreign' row stays 0)
_RECEIVED, _PROCESSED, _PUBLISHED = range(6, 9)
_C_OUT_OF_ORDER, _C_FLOOD = range(10, 12)


def _plant_usual_py(x, u, f_c, n_cmd, stale, alpha, floor, nmax, beta, neg_alpha, h_current,
                    decay_half, decay_full, lag, dt, lanes):
    # The plant step of the usual tick for every lane, when each takes one RK4 sub-step
    # (else False, nothing done): with the lag in every lane (``lag``) or in none. A function
    # of its own (not inlined), so that LLVM vectorises its loops over the lanes (the same
    # IEEE operations per lane, several lanes per instruction).
    for j in range(lanes):
        if substeps_for_speed(alpha[j], max(abs(u[j]), floor[j]), dt) != 1:
            return False
    if lag:
        for j in range(lanes):
            n = min(max(0.0 if stale else n_cmd[j], -nmax[j]), nmax[j])
            xj, uj, fj = rk4(x[j], u[j], f_c[j], beta[j] * n * abs(n),
                             (True, decay_half[j], decay_full[j]), neg_alpha[j], h_current[j],
                             dt, 1, None)
            x[j], u[j], f_c[j] = xj, uj, fj
    else:
        for j in range(lanes):
            n = min(max(0.0 if stale else n_cmd[j], -nmax[j]), nmax[j])
            xj, uj, fj = rk4(x[j], u[j], f_c[j], beta[j] * n * abs(n), None, neg_alpha[j],
                             h_current[j], dt, 1, None)
            x[j], u[j], f_c[j] = xj, uj, fj
    return True


_plant_usual = numba.njit(**_JIT)(_plant_usual_py)


#: Vehicles advanced together, tick by tick: their dependency chains (a plant step is a
#: chain of about 20 dependent floating-point operations) overlap in the processor, their
#: plant steps run several lanes per vector instruction (:func:`_plant_usual_py`), and the
#: tick's own work is shared by more lanes. The paper_step sweep chunk: 1.4x the vehicle-steps
#: per CPU second of 8 lanes, the same as 256 (``benchmarks/bench_fast_default.py``); a
#: group's per-tick working set (a history row and a dozen states per lane) stays in L1.
LANES = 128
# the estimator pipeline of a sonar tick over the lanes (not inlined: vectorised)
_lane_state = lane_steps.compile_lanes(numba.njit(**_INLINE), lane_steps.lane_state, LANES,
                                        NEVER_NS=_NEVER)
_sonar_lanes = lane_steps.compile_lanes(
    numba.njit(**_JIT), lane_steps.sonar_lanes, LANES, screen=screen, coast=coast,
    stale_filter=stale_filter, predict_parts=predict_parts, bound_covariance=bound_covariance,
    filter_update=filter_update, select=_ops['select'], FLOOD_STATUS=_FLOOD,
    OUT_OF_ORDER_STATUS=_OUT_OF_ORDER)
_control_state = lane_steps.compile_lanes(numba.njit(**_INLINE), lane_steps.control_state,
                                           LANES)
_control_lanes = lane_steps.compile_lanes(
    numba.njit(**_JIT), lane_steps.control_lanes, LANES, estimate_ok=estimate_ok,
    law_step=law_step, select=_ops['select'],
    reference_step=jit_rule(standoff.reference_step, **_ops))


def _run_py(b0, b1, pv, noise, noise_row, spike_p, spike_u, spike_off, drop_p, drop_u,
            drop_s, t_ns, dropped, frozen, steps, sonar_div, control_div,
         dt, control_period, x0, setpoint0, target0, ev_k, ev_setpoint, ev_current, ev_floor,
         ev_target, min_range, max_range, min_range32,
         max_range32, has_estimator, est_min_range, est_max_range, reacquire_count,
         initial_variance, max_variance, max_rate_hz, frozen_count, frozen_is_invalid,
         coast_timeout, confirm_count, estimate_timeout, command_timeout, tanh_layer, plant_ids,
         sonar_ids, control_ids, hist_plant, hist_sonar, hist_control, final, counts):
    # A tick runs its stages as phases, each a loop over the lanes (sonar and estimator,
    # controller, record, plant step): a vehicle's operations, and their order, are those of
    # one vehicle's tick; vehicles share only the clock (the tick's times, the held command's
    # send time, the ping index). The plant phase of the usual tick (one RK4 sub-step for every
    # lane, the lag on in all lanes or in none) is a loop without branches over the lanes.
    nan = math.nan
    # the row of hist_plant of x, xdot, thrust and setpoint (-1: not kept)
    plant_row = np.full(4, -1, dtype=np.int64)
    for i in range(plant_ids.size):
        plant_row[plant_ids[i]] = i
    row_x, row_xdot, row_f, row_sp = plant_row[0], plant_row[1], plant_row[2], plant_row[3]
    for g0 in range(b0, b1, LANES):
        lanes = min(LANES, b1 - g0)
        setpoint, target, ev = setpoint0, target0, 0     # (events change them)
        # the lanes' plant constants, out of the tick loop (the same values as per tick)
        current = np.empty(lanes)
        alpha = np.empty(lanes)
        neg_alpha = np.empty(lanes)
        beta = np.empty(lanes)
        tau = np.empty(lanes)
        nmax = np.empty(lanes)
        floor = np.empty(lanes)
        h_current = np.empty(lanes)
        decay_half = np.empty(lanes)
        decay_full = np.empty(lanes)
        lagged = special = 0
        for j in range(lanes):
            b = g0 + j
            current[j], alpha[j], beta[j] = pv[_CURRENT, b], pv[_ALPHA, b], pv[_BETA, b]
            neg_alpha[j], h_current[j] = -alpha[j], dt * current[j]
            tau[j], nmax[j], floor[j] = pv[_TAU, b], pv[_PLANT_NMAX, b], pv[_FLOOR, b]
            decay_half[j], decay_full[j] = pv[_DECAY_HALF, b], pv[_DECAY_FULL, b]
            lagged, special = lagged + int(tau[j] > 0.0), special + int(pv[_TM + 8, b] > 0.0)
        # plant and held command
        x = np.full(lanes, x0)
        u = np.zeros(lanes)
        f_c = np.zeros(lanes)
        n_cmd = np.zeros(lanes)
        cmd_ns = _NO_COMMAND
        # sonar, estimator pipeline and filter
        last_return = np.full(lanes, nan)
        dropout_until = np.full(lanes, -math.inf)       # random dropouts
        fs, ints = _lane_state(lanes, pv[_Q, g0:g0 + lanes], pv[_R, g0:g0 + lanes],
                               pv[_GATE, g0:g0 + lanes], initial_variance)
        estimate_ns = np.full(lanes, _NO_ESTIMATE)
        # controller
        cs = _control_state(lanes, pv[_L1:_ZLIM + 1, g0:g0 + lanes], pv[_RATE, g0:g0 + lanes])
        stamps = np.empty(lanes, dtype=np.int64)
        last_control = _NEVER
        # the held values a history records: x_est, xdot_est, x_est_std, range_measured,
        # nis, n, sigma, lambda1_x_err, lambda2_z, z, switching
        held = np.full((lanes, 11), nan)
        held[:, 5:] = 0.0
        ping = 0
        for k in range(steps + 1):
            now = t_ns[k]
            while ev < ev_k.size and ev_k[ev] == k:      # the events due at this tick, first
                if not math.isnan(ev_setpoint[ev]):
                    setpoint = ev_setpoint[ev]
                if not math.isnan(ev_target[ev]):
                    target = ev_target[ev]
                if not math.isnan(ev_current[ev]):     # and the sub-step rule's floor
                    for j in range(lanes):
                        current[j] = ev_current[ev]
                        h_current[j] = dt * current[j]
                        floor[j] = ev_floor[ev, g0 + j]
                ev += 1
            sonar_tick = sonar_due(k, steps, sonar_div)
            control_tick = control_due(k, steps, control_div)
            at_sonar, at_control = on_period(k, sonar_div), on_period(k, control_div)
            row_sonar, row_control = k // sonar_div, k // control_div
            step_dt = 0.0
            if control_tick:
                step_dt = (control_period if last_control == _NEVER else
                           control_interval(now, last_control, control_period))
                last_control = now
            if sonar_tick:
                for j in range(lanes):
                    b = g0 + j
                    row = noise_row[b]
                    r = target - x[j] + noise[row, ping]
                    if spike_p > 0.0 and spike_u[row, ping] < spike_p:
                        r = r + spike_off[row, ping]
                    t_ping = k * dt
                    if drop_p > 0.0 and drop_u[row, ping] < drop_p and \
                            dropout_until[j] < t_ping:
                        dropout_until[j] = t_ping + drop_s
                    r = no_return_codes(r, min_range, max_range,
                                        dropped[ping] or dropout_until[j] > t_ping)
                    if ping > 0 and frozen[ping]:
                        r = last_return[j]
                    last_return[j] = r
                    held[j, 3] = r
                    fs[_LF.VALUE * LANES + j] = float(np.float32(r))
                if has_estimator:     # every lane's pipeline, then each one's counts
                    _sonar_lanes(fs, ints, now, min_range32, max_range32, max_rate_hz,
                                 frozen_count, frozen_is_invalid, est_min_range, est_max_range,
                                 coast_timeout, confirm_count, max_variance, reacquire_count,
                                 initial_variance, lanes)
                    for j in range(lanes):
                        b = g0 + j
                        counts[_RECEIVED, b] += 1
                        counts[_C_OUT_OF_ORDER, b] += ints[_LF.OUT_OF_ORDER * LANES + j]
                        counts[_C_FLOOD, b] += ints[_LF.FLOOD * LANES + j]
                        if ints[_LF.USED * LANES + j]:
                            counts[ints[_LF.STATUS * LANES + j], b] += 1
                            counts[_PROCESSED, b] += 1
                        held[j, 4] = fs[_LF.NIS * LANES + j]
                        if ints[_LF.PUBLISH * LANES + j]:
                            counts[_PUBLISHED, b] += 1
                            estimate_ns[j] = now
                            held[j, 0] = -fs[_LF.X0 * LANES + j]
                            held[j, 1] = -fs[(_LF.X0 + 1) * LANES + j]
                            held[j, 2] = math.sqrt(fs[_LF.P00 * LANES + j])
            if control_tick:     # every lane's controller at once (lane_steps)
                for j in range(lanes):
                    if has_estimator:
                        x_in, xdot_in, stamps[j] = held[j, 0], held[j, 1], estimate_ns[j]
                    else:
                        x_in, xdot_in, stamps[j] = x[j] - target, u[j] + current[j], now
                    cs[_LF.X_IN * LANES + j], cs[_LF.XDOT_IN * LANES + j] = x_in, xdot_in
                _control_lanes(cs, stamps, now, step_dt, setpoint, estimate_timeout, tanh_layer,
                               lanes)
                for j in range(lanes):
                    n_cmd[j] = held[j, 5] = cs[_LF.N_CMD * LANES + j]
                    for i in range(5):
                        held[j, 6 + i] = cs[(_LF.SIGMA + i) * LANES + j]
            for j in range(lanes):
                b = g0 + j
                if row_x >= 0:
                    hist_plant[row_x, b, k] = x[j] - target
                if row_xdot >= 0:
                    hist_plant[row_xdot, b, k] = u[j] + current[j]
                if row_f >= 0:
                    hist_plant[row_f, b, k] = state_thrust(f_c[j], pv[_TM:_TM + 8, b])
                if row_sp >= 0:
                    hist_plant[row_sp, b, k] = setpoint
                if at_sonar:
                    for i in range(sonar_ids.size):
                        hist_sonar[i, b, row_sonar] = held[j, sonar_ids[i] - 4]
                if at_control:
                    for i in range(control_ids.size):
                        hist_control[i, b, row_control] = held[j, control_ids[i] - 4]
            if not plant_due(k, steps):
                for j in range(lanes):
                    b = g0 + j
                    final[0, b], final[1, b], final[2, b], final[3, b] = (
                        x[j] - target, u[j] + current[j],
                        state_thrust(f_c[j], pv[_TM:_TM + 8, b]), setpoint)
                    final[4:, b] = held[j]
                continue
            # the command is sent at once to every lane (cmd_ns after the plant phase)
            sent = now if control_tick else cmd_ns
            stale = command_stale(sent, now, command_timeout)
            if special == 0 and (lagged == 0 or lagged == lanes) and _plant_usual(
                    x, u, f_c, n_cmd, stale, alpha, floor, nmax, beta, neg_alpha, h_current,
                    decay_half, decay_full, lagged > 0, dt, lanes):
                pass
            else:
                for j in range(lanes):
                    n = min(max(0.0 if stale else n_cmd[j], -nmax[j]), nmax[j])
                    f_inf = beta[j] * n * abs(n)
                    substeps = substeps_for_speed(alpha[j], max(abs(u[j]), floor[j]), dt)
                    h = dt / substeps
                    if pv[_TM + 8, g0 + j] > 0.0:     # a thruster other than the paper's
                        x[j], u[j], f_c[j] = thruster_rk4(x[j], u[j], f_c[j], n, pv[
                            _TM:_TM + 8, g0 + j], neg_alpha[j], h * current[j], h, substeps)
                    elif substeps == 1 and tau[j] > 0.0:
                        x[j], u[j], f_c[j] = rk4(x[j], u[j], f_c[j], f_inf,
                                                 (True, decay_half[j], decay_full[j]),
                                                 neg_alpha[j], h_current[j], dt, 1, None)
                    elif substeps == 1:
                        x[j], u[j], f_c[j] = rk4(x[j], u[j], f_c[j], f_inf, None,
                                                 neg_alpha[j], h_current[j], dt, 1, None)
                    elif tau[j] > 0.0:
                        lag = (True, math.exp(-0.5 * h / tau[j]), math.exp(-h / tau[j]))
                        x[j], u[j], f_c[j] = rk4(x[j], u[j], f_c[j], f_inf, lag, neg_alpha[j],
                                                 h * current[j], h, substeps, None)
                    else:
                        x[j], u[j], f_c[j] = rk4(x[j], u[j], f_c[j], f_inf, None,
                                                 neg_alpha[j], h * current[j], h, substeps,
                                                 None)
            if control_tick:
                cmd_ns = now
            if sonar_tick:
                ping += 1


def _compile_loop(func: Callable[..., Any]) -> Any:
    where = cache_dir()
    if where is None:
        return numba.njit(**_JIT)(func)
    config = cast(Any, numba.config)
    saved = config.CACHE_DIR
    config.CACHE_DIR = str(where)   # read once, when the dispatcher makes its cache
    try:
        return numba.njit(**{**_JIT, 'cache': True})(func)
    finally:
        config.CACHE_DIR = saved


_run = _compile_loop(_run_py)


def _vehicle_params(sc: Any, shape: tuple[int, ...], dt: float) -> np.ndarray:
    p, c = sc.plant, sc.controller
    est = sc.estimator
    size = int(np.prod(shape, dtype=np.int64))

    def flat(v: Any) -> np.ndarray:
        return np.broadcast_to(np.asarray(v, dtype=float), shape).reshape(size)
    one = 1.0     # filter fields of a perfect-state run: not used
    rows = {name: flat(value) for name, value in {
        'alpha': p.alpha, 'beta': p.beta, 'current': p.current, 'tau': p.tau,
        'plant_max_speed': p.max_propeller_speed,
        'process_noise': est.process_noise if est is not None else one,
        'measurement_noise': est.measurement_noise if est is not None else one,
        'gate_threshold': est.gate_threshold if est is not None else one,
        'lambda1': c.lambda1, 'lambda2': c.lambda2, 'eta': c.eta, 'phi': c.phi,
        'alpha_hat': c.alpha_hat, 'beta_hat': c.beta_hat, 'current_hat': c.current_hat,
        'max_propeller_speed': c.max_propeller_speed, 'z_limit': c.z_limit,
        'setpoint_rate_limit': c.setpoint_rate_limit, **dynamics.thruster_rows(p)}.items()}
    tau = rows['tau']
    lag_on = tau > 0.0
    safe_tau = np.where(lag_on, tau, 1.0)
    rows['speed_floor'] = dynamics.speed_floor(rows['current'], rows['plant_max_speed'],
                                               rows['beta'], rows['alpha'])
    # as dynamics._batch_constants computes them (numpy's exp) for one sub-step
    rows['decay_half'] = np.where(lag_on, np.exp(-0.5 * dt / safe_tau), 0.0)
    rows['decay_full'] = np.where(lag_on, np.exp(-dt / safe_tau), 0.0)
    return np.ascontiguousarray(np.stack([rows[name] for name in VEHICLE_PARAMS]))


def _f32(v: float) -> float:
    return float(np.float32(v))    # sensor_msgs/Range carries float32


#: Vehicles per compiled call (between progress reports).
BLOCK = 256


def simulate(scenario: Any, batch_shape: tuple[int, ...] = (), *,
             record: bool | Collection[str] = False, seed: int | Sequence[int] | None = None,
             progress: Callable[[float], None] | None = None) -> Any:
    """:func:`auv_plant_sim.sim.engine.simulate` of a scenario this engine runs
    (:func:`~auv_plant_sim.sim.support.unsupported` is None), compiled per vehicle; the same
    arguments and result."""
    from auv_plant_sim.sim.result import CONTROL_RATE, SONAR_RATE, SimulationResult

    sc = scenario
    why = unsupported(sc, record)
    if why is not None:
        raise ValueError(f'the compiled engine does not run {why}: use the numpy path')
    shape = tuple(int(n) for n in batch_shape)
    size = int(np.prod(shape, dtype=np.int64))
    dt = 1.0 / sc.plant_rate_hz
    steps = int(round(sc.duration_s * sc.plant_rate_hz))
    sonar_div, control_div = sc.sonar_div, sc.control_div
    seed = sc.seed if seed is None else seed
    if not isinstance(seed, (int, np.integer)):
        seed = [int(s) for s in seed]
        if not shape or len(seed) != shape[0]:
            raise ValueError(f'seed has {len(seed)} values, not allowed: one per row of '
                             f'batch_shape {shape} is needed')
    pings = len(range(0, steps, sonar_div))
    noise, spike_u, spike_off, drop_u, noise_row = draw_noise(sc, shape, seed, pings)
    t_ns = np.array([int(round(k * dt * 1e9)) for k in range(steps + 1)], dtype=np.int64)
    p = sc.sonar
    ping_t = [k * dt for k in range(0, steps, sonar_div)]
    dropped = np.array([any(t0 <= t < t1 for t0, t1 in p.dropout_windows) for t in ping_t],
                       dtype=np.bool_)
    frozen = np.array([any(t0 <= t < t1 for t0, t1 in p.frozen_windows) for t in ping_t],
                      dtype=np.bool_)
    wanted = set() if isinstance(record, bool) else set(record)
    ids = {rate: np.array([i for i, k in enumerate(HISTORIES) if k in wanted and k in group],
                          dtype=np.int64)
           for rate, group in (('plant', set(HISTORIES) - set(SONAR_RATE) - set(CONTROL_RATE)),
                               ('sonar', SONAR_RATE), ('control', CONTROL_RATE))}
    rows = {'plant': steps + 1, 'sonar': steps // sonar_div + 1,
            'control': steps // control_div + 1}
    # (vehicle, time) in memory, each vehicle's history contiguous as the loop writes it;
    # the result holds (time, *batch_shape) views of them
    hists = {rate: np.empty((ids[rate].size, size, rows[rate])) for rate in ids}
    final = np.empty((len(HISTORIES), size))
    counts = np.zeros((len(COUNT_NAMES), size), dtype=np.int64)
    est = sc.estimator
    screening_params = sc.screening
    pv = _vehicle_params(sc, shape, dt)
    args = (pv, noise, noise_row.astype(np.int64), float(p.spike_probability), spike_u,
            spike_off, float(p.dropout_probability), drop_u, float(p.dropout_duration), t_ns,
            dropped,
            frozen, steps, sonar_div, control_div, dt, 1.0 / sc.control_rate_hz,
            float(sc.initial_position_m), float(sc.setpoint_m), float(p.target_position),
            *event_schedule(sc.events, dt, steps, pv[_PLANT_NMAX], pv[_BETA], pv[_ALPHA]),
            float(p.min_range), float(p.max_range), _f32(p.min_range), _f32(p.max_range),
            est is not None, float(est.min_range) if est else 0.0,
            float(est.max_range) if est else math.inf, int(est.reacquire_count) if est else 1,
            tuple(float(v) for v in est.initial_variance) if est else (1.0, 1.0, 1.0),
            tuple(float(v) for v in est.max_variance) if est else (1.0, 1.0, 1.0),
            float(screening_params.max_rate_hz), int(screening_params.frozen_count),
            bool(screening_params.frozen_is_invalid), float(screening_params.coast_timeout_s),
            int(screening_params.confirm_count),
            float(sc.estimate_timeout_s), float(sc.command_timeout_s),
            sc.controller.boundary_layer == 'tanh',
            ids['plant'], ids['sonar'], ids['control'], hists['plant'], hists['sonar'],
            hists['control'], final, counts)
    for b0 in range(0, size, BLOCK):
        _run(b0, min(b0 + BLOCK, size), *args)
        if progress is not None:
            progress(min(b0 + BLOCK, size) / size)
    t_axis = np.arange(steps + 1) * dt if record is not False else np.array([steps * dt])
    out: dict[str, np.ndarray] = {}
    every: dict[str, int] = {}
    divs = {'plant': 1, 'sonar': sonar_div, 'control': control_div}
    for rate, group in ids.items():
        for j, i in enumerate(group):
            out[HISTORIES[i]] = np.moveaxis(hists[rate][j].reshape(shape + (rows[rate],)), -1, 0)
            every[HISTORIES[i]] = divs[rate]
    for i, name in enumerate(HISTORIES):
        if name not in out:
            out[name] = final[i].reshape((1,) + shape)
    for name in ('d_hat', 'tau_estimate'):
        d = control_div if name in wanted else 0
        out[name] = np.full(((steps // d + 1) if d else 1,) + shape, np.nan)
        every[name] = d
    count_dict = ({k: counts[i].reshape(shape) for i, k in enumerate(COUNT_NAMES)}
                  if est is not None else {})
    return SimulationResult(t=t_axis, counts=count_dict, scenario=sc,
                            every={k: d for k, d in every.items() if d > 1}, **out)
