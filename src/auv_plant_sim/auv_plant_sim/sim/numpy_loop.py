"""Closed-loop scenario simulation from the pure cores: plant, sonar, range estimator and
sliding-mode controller at their own rates, vectorised over a batch of scenarios.

Frames: the plant integrates the ground position ``x`` [m] in ``odom``; the sonar target is at
``sonar.target_position``; the estimator and controller work in the target-fixed frame, where
the vehicle sits at ``x - target_position = -range`` and the setpoint ``setpoint_m`` is a
(negative) stand-off position. The paper's 10 ft step is ``initial 0, target 5.048 m,
setpoint -2.0 m``.

At every plant tick ``t_k = k / plant_rate_hz`` the loop follows the tick order of
:mod:`auv_plant_sim.sim.tick`: timed events apply; the sonar returns (on its ticks) feed the
estimator; the controller (on its ticks) computes the propeller command from the newest
estimate; the sample is recorded; the plant advances to ``t_{k+1}`` with the held command.

The nodes' own code decides every step, composed over the batch axis: the sonar stamps and
measures (:class:`~auv_plant_sim.plant.sonar.SonarModel`, stamp disorder included), the return goes
through the estimator pipeline (:mod:`auv_sonar_servo.estimator_pipeline`: screening, validity
against the sonar's ``[min_range, max_range]``, gate, filter, coast) with the range, min_range
and max_range rounded to float32 as sensor_msgs/Range carries them, the controller pipeline
(:mod:`auv_sonar_servo.controller_pipeline`: failsafe, law, integrator hold) commands, and the
plant holds the command (zero after ``command_timeout_s``) over its RK4 sub-steps
(:func:`~auv_plant_sim.plant.dynamics.plant_step`). Times are integer nanoseconds, as in the nodes,
so the graph on sim time and this simulation agree sample for sample. Foreign publishers and
floods (returns from another frame, type or sender) do not exist in a simulated sonar.

Sonar latency (``sonar.latency``, ``sonar.latency_jitter``): each return is queued at its
ping (:class:`~auv_plant_sim.plant.sonar_latency.DeliveryQueue`) and reaches the estimator at
the first tick on or after its due time, per vehicle, stamped at acquisition; the estimate
the controller gets is then the pipeline's :meth:`~auv_sonar_servo.estimator_pipeline.
EstimatorPipeline.estimate` at that tick (predicted to it with ``predict_to_arrival``).
"""

from __future__ import annotations

from typing import Any, Callable, Collection, Mapping, Sequence

import numpy as np

from auv_plant_sim.plant.dynamics import (NO_COMMAND_NS, SurgeParams, held_command, initial_state,
                                          plant_step, thrust_of_state)
from auv_plant_sim.plant.sonar import SonarModel
from auv_plant_sim.plant.sonar_latency import DeliveryQueue, has_latency
from auv_sonar_servo.controller_pipeline import (NO_ESTIMATE_NS,
                                                 ControllerPipeline)
from auv_sonar_servo.estimator_pipeline import EstimatorPipeline, SonarReturn
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim.tick import control_due, event_due, plant_due, sonar_due
from auv_plant_sim.sim.result import CONTROL_RATE, PROGRESS_CALLS, SONAR_RATE, SimulationResult


def _apply_event(event: Mapping[str, Any], plant: SurgeParams, sonar: SonarModel,
                 estimator: EstimatorPipeline | None,
                 controller: ControllerPipeline) -> SurgeParams:
    if 'plant' in event:
        plant = plant.replace(**event['plant'])
    if 'sonar' in event:
        sonar.params = sonar.params.replace(**event['sonar'])
    if 'estimator' in event and estimator is not None:
        est = estimator.estimator
        est.params = est.params.replace(**event['estimator'])
    if 'controller' in event:
        controller.controller.params = controller.controller.params.replace(
            **event['controller'])
    return plant


def _f32(value: Any) -> np.ndarray:
    # sensor_msgs/Range carries range, min_range and max_range as float32
    return np.asarray(value, dtype=np.float32).astype(float)


def _feed_late(estimator: EstimatorPipeline, item: Any, now_ns: int, shape: tuple[int, ...],
               last: dict[str, np.ndarray], estimate_ns: np.ndarray,
               screening: Any) -> np.ndarray:
    # one late return per present vehicle, arriving at now_ns; returns the estimate stamps
    r, lo, hi, variance = item.payload
    present = item.present if shape else None
    res = estimator.step(SonarReturn(item.stamp_ns, r, lo, hi, screening.expected_frame_id,
                                     screening.expected_radiation_type, variance),
                         now_ns=now_ns, present=present)
    x, P, stamp = estimator.estimate(now_ns)
    publish = res.publish
    last['nis'] = res.nis if present is None else np.where(present, res.nis, last['nis'])
    last['x_est'] = np.where(publish, -x[..., 0], last['x_est'])
    last['xdot_est'] = np.where(publish, -x[..., 1], last['xdot_est'])
    last['x_est_std'] = np.where(publish, np.sqrt(P[..., 0, 0]), last['x_est_std'])
    return np.where(publish, stamp, estimate_ns)


def simulate(scenario: Scenario, batch_shape: tuple[int, ...] = (), *,
             record: bool | Collection[str] = True,
             seed: int | Sequence[int] | None = None,
             progress: Callable[[float], None] | None = None) -> SimulationResult:
    """The numpy engine of :func:`auv_plant_sim.sim.engine.simulate`: the same parameters
    (without ``engine``) and the same result, the batch stepped with the cores' array code."""
    sc = scenario
    plant = sc.plant
    dt = 1.0 / sc.plant_rate_hz
    steps = int(round(sc.duration_s * sc.plant_rate_hz))
    sonar_div, control_div = sc.sonar_div, sc.control_div
    sonar_period_ns = int(round(dt * sonar_div * 1e9))
    shape = tuple(batch_shape)
    sonar = SonarModel(sc.sonar, seed=sc.seed if seed is None else seed, batch_shape=shape)
    screening = sc.screening
    estimator = (EstimatorPipeline(sc.estimator, screening, shape)
                 if sc.estimator is not None else None)
    controller = ControllerPipeline(sc.controller, 1.0 / sc.control_rate_hz,
                                    sc.estimate_timeout_s, shape)
    state = initial_state(shape, x0=sc.initial_position_m)
    n_cmd = np.zeros(shape)
    cmd_ns = NO_COMMAND_NS          # when the command was sent (at once to every vehicle)
    pending = sorted(sc.events, key=lambda e: e['t'])
    queue = DeliveryQueue(sc.seed if seed is None else seed, shape)   # late sonar returns

    names = ('x', 'xdot', 'n', 'thrust', 'x_est', 'xdot_est', 'x_est_std', 'sigma',
             'lambda1_x_err', 'lambda2_z', 'z', 'switching', 'range_measured', 'nis',
             'setpoint', 'd_hat', 'tau_estimate')
    full = record is True
    rows = steps + 1 if full else 1
    every = {k: 1 for k in names}
    if not isinstance(record, bool):
        unknown = sorted(set(record) - set(names))
        if unknown:
            raise ValueError(f'record: {unknown[0]!r} is not a history: allowed are '
                             + ', '.join(names))
        every = {k: (sonar_div if k in SONAR_RATE else control_div if k in CONTROL_RATE
                     else 1) if k in record else 0 for k in names}
    hist = {k: np.full((rows if isinstance(record, bool) else
                        steps // every[k] + 1 if every[k] else 1,) + shape, np.nan)
            for k in names}
    last = {k: np.full(shape, np.nan) for k in names}
    no_tau = np.full(shape, np.nan)     # tau_estimate while the lag is not estimated online
    last['n'] = np.zeros(shape)
    for k in ('sigma', 'lambda1_x_err', 'lambda2_z', 'z', 'switching'):
        last[k] = np.zeros(shape)
    setpoint = sc.setpoint_m
    estimate_ns = np.full(shape, NO_ESTIMATE_NS, dtype=np.int64)   # stamp of the estimate
    # the true state in the target frame, where something reads it (always on the last tick)
    subset = not isinstance(record, bool)
    want_x = record is True or estimator is None or (subset and bool(every['x']))
    want_xdot = record is True or estimator is None or (subset and bool(every['xdot']))
    t = 0.0
    report_every = max(1, steps // PROGRESS_CALLS)
    for k in range(steps + 1):
        t = k * dt
        if progress is not None and k % report_every == 0 and k:
            progress(k / steps)
        t_ns = int(round(k * dt * 1e9))
        while pending and event_due(pending[0]['t'], t):
            event = pending.pop(0)
            plant = _apply_event(event, plant, sonar, estimator, controller)
            setpoint = float(event.get('setpoint_m', setpoint))
        target = sonar.params.target_position
        x_t = state[..., 0] - target if want_x or k == steps else None
        xdot_t = state[..., 1] + plant.current if want_xdot or k == steps else None
        if sonar_due(k, steps, sonar_div):
            stamp = sonar.stamp_ns(t_ns, sonar_period_ns)
            r = sonar.measure(state[..., 0], t)
            last['range_measured'] = r
            p = sonar.params
            variance = (_f32(sonar.variance) if estimator is not None and
                        estimator.estimator.params.uses_variance
                        else 0.0)                  # the Range message's variance, float32
            if estimator is not None and (has_latency(p) or len(queue)):
                queue.push(t_ns, stamp, p.latency, p.latency_jitter, _f32(r),
                           _f32(p.min_range), _f32(p.max_range), variance)
            elif estimator is not None:
                res = estimator.step(SonarReturn(stamp, _f32(r), _f32(p.min_range),
                                                 _f32(p.max_range), screening.expected_frame_id,
                                                 screening.expected_radiation_type, variance))
                est = estimator.estimator
                publish = res.publish
                estimate_ns = np.where(publish, stamp, estimate_ns)
                last['nis'] = res.nis
                last['x_est'] = np.where(publish, -est.range, last['x_est'])
                last['xdot_est'] = np.where(publish, -est.range_rate, last['xdot_est'])
                last['x_est_std'] = np.where(publish, est.range_std, last['x_est_std'])
        if len(queue) and estimator is not None:
            for item in queue.pop_due(t_ns):
                estimate_ns = _feed_late(estimator, item, t_ns, shape, last, estimate_ns,
                                         screening)
        if control_due(k, steps, control_div):
            if estimator is None:
                x_in, xdot_in, stamp_in = x_t, xdot_t, np.full(shape, t_ns, dtype=np.int64)
            else:
                x_in, xdot_in, stamp_in = last['x_est'], last['xdot_est'], estimate_ns
            step = controller.step(t_ns, stamp_in, x_in, xdot_in, setpoint)
            n_cmd = step.n
            cmd_ns = t_ns
            last['n'] = n_cmd
            out = step.output
            if out is not None:
                for name in ('sigma', 'lambda1_x_err', 'lambda2_z', 'z', 'switching'):
                    last[name] = np.where(step.ok, getattr(out, name), last[name])
            last['d_hat'] = controller.controller.d_hat
            ctl = controller.controller
            last['tau_estimate'] = ctl.tau_online[0] if ctl.params.lag_adaptive else no_tau
        if isinstance(record, bool):
            if record or k == steps:   # record=False keeps only the final sample
                last.update(x=x_t, xdot=xdot_t, thrust=thrust_of_state(state, plant),
                            setpoint=np.full(shape, setpoint))
                row = k if record else 0
                for name in names:
                    hist[name][row] = last[name]
        else:                          # some histories, each at its update rate
            last.update(x=x_t, xdot=xdot_t, thrust=thrust_of_state(state, plant))
            if every['setpoint'] or k == steps:
                last['setpoint'] = np.full(shape, setpoint)
            for name in names:
                d = every[name]
                if d and k % d == 0:
                    hist[name][k // d] = last[name]
                elif not d and k == steps:
                    hist[name][0] = last[name]
        if plant_due(k, steps):
            applied = held_command(n_cmd if shape else float(n_cmd), cmd_ns, t_ns,
                                   sc.command_timeout_s)
            state = plant_step(state, applied, plant, dt)
    t_axis = np.arange(steps + 1) * dt if record is not False else np.array([t])
    counts: dict[str, np.ndarray] = {}
    if estimator is not None:
        counts = {**estimator.estimator.counts,
                  **{k: v for k, v in estimator.counts.items()},
                  **(estimator.estimator.fault_counts if estimator.estimator.fault_counting
                     else {})}
    return SimulationResult(t=t_axis, counts=counts, scenario=sc,
                            every={k: d for k, d in every.items() if d > 1}, **hist)


