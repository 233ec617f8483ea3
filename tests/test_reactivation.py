"""A gap in the estimator's returns (sonar dropout, node inactive for a while) never leaves a
stale filter behind: the first valid return after the gap initialises it afresh, the estimate
is withheld until ``confirm_count`` returns confirm it (the controller stays in its failsafe),
a re-acquire resets the rate it would otherwise carry into the next gate, and the vehicle never
comes closer to the target than ``min_standoff``.

Before these rules a prediction across the gap (its covariance capped at ``max_variance``)
turned the drift into a rate of 10-18 m/s, a re-acquire kept that rate, and every later return
was gated out again: a re-acquire every ~0.55 s without end, the vehicle driven through its
target or out to 25 m.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import rclpy
from rclpy.context import Context

from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.graph.graph import Graph
from auv_sonar_servo.estimator_pipeline import (INITIALIZED, REACQUIRED, REJECTED, ERROR,
                                                EstimatorPipeline, ScreeningParams, SonarReturn,
                                                diagnostic_report)
from auv_sonar_servo.range_estimator import (RangeEstimator, RangeEstimatorParams,
                                             filter_update)

PERIOD_S = 0.05                      # 20 Hz sonar
DRIFT = 1.2192                       # m/s: paper_step's current carries the vehicle away
GAPS = (2.0, 5.0, 10.0, 20.0)


# -- the rules, worked by hand ----------------------------------------------------------------
@pytest.mark.pure
def test_reacquire_resets_rate_acceleration_and_covariance_on_both_paths():
    p = RangeEstimatorParams(reacquire_count=3, initial_variance=(1.0, 2.0, 3.0))
    x, P = (2.0, -15.0, 4.0), ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))
    # a return 5 m off, the third rejection in a row: re-acquire on it, as on a first return
    status, nis, x1, P1, initialized, rejects = filter_update(
        x, P, True, 2, 7.0, 0.0, math.inf, p.measurement_noise, p.gate_threshold, 3,
        p.initial_variance)
    assert status == REACQUIRED and nis == pytest.approx(25.0 / (0.01 + 0.01))
    assert x1 == (7.0, 0.0, 0.0) and rejects == 0 and initialized
    assert P1 == ((1.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 3.0))
    # the batch path: the same
    est = RangeEstimator(p, (2,), x0=np.array([x, x]), P0=np.array([P, P]))
    est.consecutive_rejects[:] = 2
    res = est.update(np.array([7.0, 2.0]))
    assert res.status.tolist() == [REACQUIRED, 0]
    assert est.x[0].tolist() == [7.0, 0.0, 0.0]
    assert est.P[0].tolist() == [list(r) for r in P1]


def _pipeline(**screening: object) -> EstimatorPipeline:
    sc = load_scenario('paper_step')
    return EstimatorPipeline(sc.estimator, ScreeningParams(**screening))


def _feed(pipe: EstimatorPipeline, t: float, r: float) -> object:
    return pipe.step(SonarReturn(int(round(t * 1e9)), r, 0.1, 50.0))


@pytest.mark.pure
def test_confirm_count_withholds_the_first_returns_after_initialisation():
    pipe = _pipeline(confirm_count=4)
    published = [bool(_feed(pipe, (k + 1) * PERIOD_S, 3.0).publish) for k in range(6)]
    # returns 1-3 are taken but withheld, the fourth confirms the filter
    assert published == [False, False, False, True, True, True]
    one = _pipeline(confirm_count=4)
    _feed(one, PERIOD_S, 3.0)
    level, message, values = diagnostic_report(one, age_s=0.0, stale_timeout_s=1.0)
    assert 'withheld until confirmed' in message and values['confirmed'] == '1/4'


@pytest.mark.pure
def test_a_rejection_run_is_the_reacquire_rules_not_a_stale_filter():
    # returns 3 m off for reacquire_count returns: rejected, then re-acquired on the last,
    # even though they span more than coast_timeout_s (no valid-return gap)
    pipe = _pipeline(coast_timeout_s=0.2, confirm_count=1)
    for k in range(20):
        _feed(pipe, (k + 1) * PERIOD_S, 3.0)
    statuses = [int(_feed(pipe, (21 + k) * PERIOD_S, 6.0).status) for k in range(10)]
    assert statuses == [REJECTED] * 9 + [REACQUIRED]


@pytest.mark.pure
@pytest.mark.parametrize('gap_s', GAPS)
def test_after_a_gap_the_filter_starts_afresh_and_is_consistent_within_two_seconds(gap_s):
    """Steady at 2 m, no return for ``gap_s`` (an inactive node: no message at all), the
    vehicle drifting away at the current's speed; then returns again (seeded +-0.1524 m
    uniform noise)."""
    rng = np.random.default_rng(7)
    pipe = _pipeline()
    gate = float(pipe.estimator.params.gate_threshold)
    confirm = pipe.screening.confirm_count
    t0 = 30.0
    for k in range(int(t0 / PERIOD_S)):
        _feed(pipe, (k + 1) * PERIOD_S, 2.0 + rng.uniform(-0.1524, 0.1524))
    reacquired = int(pipe.estimator.counts['reacquired'])
    initialized = int(pipe.estimator.counts['initialized'])
    start = t0 + gap_s
    out = []
    for k in range(int(4.0 / PERIOD_S)):
        t = start + k * PERIOD_S
        truth = 2.0 + DRIFT * (t - t0)
        step = _feed(pipe, t, truth + rng.uniform(-0.1524, 0.1524))
        out.append((t, truth, int(step.status), float(step.nis), bool(step.publish),
                    float(pipe.estimator.range), float(pipe.estimator.range_rate)))
    # the first return initialises a fresh filter; the estimate is withheld until confirmed
    assert out[0][2] == INITIALIZED
    assert int(pipe.estimator.counts['initialized']) == initialized + 1
    assert [o[4] for o in out[:confirm]] == [False] * (confirm - 1) + [True]
    # no re-acquire loop: every later return passes the gate, none re-acquires
    assert int(pipe.estimator.counts['reacquired']) == reacquired
    assert all(o[3] <= gate for o in out[1:])
    # within 2 s of the first return: published and within 0.2 m of the truth
    late = [o for o in out if o[0] >= start + 2.0]
    assert all(o[4] for o in late)
    assert max(abs(o[5] - o[1]) for o in late) <= 0.2
    assert abs(np.mean([o[6] for o in late]) - DRIFT) < 0.1


@pytest.mark.pure
def test_target_out_of_range_after_a_gap_keeps_the_estimate_withheld_and_says_why():
    pipe = _pipeline()
    for k in range(40):
        _feed(pipe, (k + 1) * PERIOD_S, 2.0)
    for k in range(40):                  # beyond the sonar's 50 m: no return (+inf)
        step = _feed(pipe, 30.0 + k * PERIOD_S, math.inf)
        assert not bool(step.publish)
    level, message, _ = diagnostic_report(pipe, age_s=0.0, stale_timeout_s=1.0)
    assert level == ERROR
    assert 'estimate withheld' in message and 'no return (+inf' in message


# -- the closed loop, over seeds ------------------------------------------------------------
SEEDS = 16


def _dropout(gap_s: float, duration_s: float | None = None):
    base = load_scenario('paper_step')
    return base.replace(duration_s=duration_s or 30.0 + gap_s + 25.0, sonar=dataclasses.replace(
        base.sonar, dropout_windows=((30.0, 30.0 + gap_s),)))


@pytest.mark.pure
@pytest.mark.parametrize('gap_s', GAPS)
def test_sonar_gaps_never_bring_the_vehicle_inside_min_standoff(gap_s):
    """16 seeds of paper_step with a sonar dropout of ``gap_s`` from t = 30 s, 25 s after it:
    in every seed the true range stays >= min_standoff; from 2 s after the first return the
    estimate is as close to the truth as in the nominal loop (95 % of samples within 0.2 m;
    while the vehicle closes a gap of up to 24 m at up to 3.9 m/s the filter's lag reaches
    0.3 m, the nominal loop's noise alone 0.2 m) and its returns pass the gate, and the
    vehicle settles at the setpoint."""
    sc = _dropout(gap_s)
    record = ('x', 'x_est', 'nis')
    r = simulate(sc, (SEEDS,), seed=list(range(1, SEEDS + 1)), engine='compiled', record=record)
    t, x, x_est = r.t, r.history('x'), r.history('x_est')
    min_standoff = float(sc.controller.min_standoff)
    true_range = -x[t >= 29.0]
    assert np.all(true_range.min(axis=0) >= min_standoff), true_range.min(axis=0)
    back = 30.0 + gap_s
    after = t >= back + 2.0
    error = np.abs(x_est[after] - x[after])
    assert np.quantile(error, 0.95) <= 0.2 and np.max(error) <= 0.35, np.quantile(error, 0.95)
    nis = r.history('nis')[after]
    assert np.mean(nis <= float(sc.estimator.gate_threshold)) >= 0.995
    assert np.max(np.abs(x[-1] - sc.setpoint_m)) <= 0.1
    assert np.all(r.counts['reacquired'] == 0)
    # the numpy engine, the cores' array code, gives the same run
    if gap_s == GAPS[1]:
        ref = simulate(sc, (SEEDS,), seed=list(range(1, SEEDS + 1)), engine='numpy',
                       record=record)
        assert np.array_equal(ref.history('x'), x)
        assert np.array_equal(ref.history('x_est'), x_est, equal_nan=True)


@pytest.mark.pure
def test_a_gap_that_carries_the_target_out_of_range_keeps_the_controller_safe():
    sc = _dropout(60.0, duration_s=100.0)    # 60 s at 1.22 m/s: past the sonar's 50 m
    r = simulate(sc, (4,), seed=[1, 2, 3, 4], engine='numpy')
    t = r.t
    gone = t >= 30.0 + 60.0
    assert np.all(-r.x[gone] > 50.0)         # out of range for the rest of the run
    assert np.all(r.history('n')[t >= 30.5] == 0.0)   # failsafe: zero propeller speed
    # no estimate is published once the coasting after the dropout's start ends
    x_est = r.history('x_est')
    held = x_est[t >= 30.0 + sc.coast_timeout_s + 0.06]
    assert np.all(held == held[0]) and np.all(np.abs(held[0] + 2.0) < 0.3)


# -- the nodes: lifecycle deactivate / activate on sim time ---------------------------------
@pytest.mark.graph
@pytest.mark.parametrize('gap_s', (5.0, 13.0))
def test_estimator_reactivated_after_a_gap_recovers_safely(gap_s):
    """The graph on sim time; the estimator deactivated at 30 s for ``gap_s`` (what ``ros2
    lifecycle set /range_estimator deactivate`` runs), then activated."""
    sc = load_scenario('paper_step').replace(duration_s=30.0 + gap_s + 20.0)
    ctx = Context()
    rclpy.init(context=ctx)
    graph = Graph(sc, context=ctx)
    plant, est, ctl = graph.plant, graph.estimator, graph.controller
    rows = []
    try:
        plant.publish_clock_now()
        for _ in range(int(round(sc.duration_s * sc.plant_rate_hz))):
            t = plant.sim_time_s
            if abs(t - 30.0) < 1e-9:
                est.trigger_deactivate()
                assert not est.active
            if abs(t - (30.0 + gap_s)) < 1e-9:
                est.trigger_activate()
                assert est.active
            tick = plant.step_count % plant.sonar_div == 0
            truth = plant.position - plant.sonar.params.target_position
            graph.step_sim()
            if tick:
                rows.append((t, truth, -float(est.estimator.range), est.published,
                             ctl.failsafe_reason))
    finally:
        graph.close()
        rclpy.try_shutdown(context=ctx)
    t = np.array([r[0] for r in rows])
    truth = np.array([r[1] for r in rows])
    est_x = np.array([r[2] for r in rows])
    published = np.array([r[3] for r in rows])
    failsafe = np.array([r[4] is not None for r in rows])
    back = 30.0 + gap_s
    assert -truth[t >= 29.0].max() >= sc.controller.min_standoff
    # the controller is in failsafe from the estimate timeout until the first confirmed
    # estimate after re-activation (confirm_count returns), and only then
    first = int(np.flatnonzero((t >= back) & (np.diff(published, prepend=0) > 0))[0])
    confirm = est.pipeline.screening.confirm_count
    assert t[first] == pytest.approx(back + (confirm - 1) * 0.05, abs=1e-6)
    assert failsafe[(t > 30.0 + sc.estimate_timeout_s + 0.06) & (t < t[first])].all()
    assert not failsafe[t > t[first] + 0.06].any()
    late = t >= back + 2.0
    assert np.max(np.abs(est_x[late] - truth[late])) <= 0.25
    assert abs(truth[-1] - sc.setpoint_m) <= 0.1
    assert int(est.estimator.counts['reacquired']) == 0


@pytest.mark.pure
def test_withheld_why_names_the_statuses_of_the_unpublished_returns():
    from auv_sonar_servo.estimator_pipeline import ACCEPTED, INVALID
    from auv_sonar_servo.return_counts import WithheldRun, withheld_why
    run = WithheldRun()
    assert withheld_why(run, 0, 0.25) == ''                     # no status seen: nothing
    run.add(ACCEPTED, 1.0, 1_000_000_000)
    assert withheld_why(run, 1_050_000_000, 0.25) == ''          # published: nothing to say
    for k in range(3):
        run.add(float(INVALID), 0.0, 1_050_000_000 + k * 50_000_000)
    why = withheld_why(run, 1_200_000_000, 0.25)
    assert why.startswith('the estimator withholds it: its last 3 returns were invalid (no '
                          "target within the sonar's range")
    # no status for longer than the timeout: nothing reaches the estimator
    assert withheld_why(run, 1_500_000_000, 0.25) == (
        'the estimator took in no sonar return for 0.35 s (sonar silent, or the estimator '
        'inactive)')
    run.add(INITIALIZED, 0.0, 2_000_000_000)
    assert 'confirming a fresh filter (its last 4 returns were taken' in withheld_why(
        run, 2_000_000_000, 0.25)


@pytest.mark.graph
def test_controller_says_why_while_the_target_is_out_of_range():
    """The graph on sim time: a 60 s dropout carries the target past the sonar's 50 m; the
    controller's failsafe reason says the estimator's returns are invalid, for the rest of
    the run, and never publishes a command other than zero."""
    sc = _dropout(60.0, duration_s=95.0)
    ctx = Context()
    rclpy.init(context=ctx)
    graph = Graph(sc, context=ctx)
    plant, ctl = graph.plant, graph.controller
    reasons = []
    try:
        plant.publish_clock_now()
        for _ in range(int(round(sc.duration_s * sc.plant_rate_hz))):
            graph.step_sim()
            if plant.sim_time_s >= 91.0 and plant.step_count % plant.sonar_div == 0:
                reasons.append(ctl.failsafe_reason)
    finally:
        graph.close()
        rclpy.try_shutdown(context=ctx)
    assert reasons and all(r is not None and 'estimate is' in r and
                           "returns were invalid (no target within the sonar's range" in r
                           for r in reasons), reasons[-1]
    assert plant.position - plant.sonar.params.target_position < -50.0
