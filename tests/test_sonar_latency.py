"""Sonar latency: late delivery stamped at acquisition, the delayed-measurement update, the
controller's latency predictor, and the evidence of docs/sonar_latency.md.

The fast checks are worked out by hand (delays, Kalman predictions, constant-acceleration
kinematics); the ensembles (>= 32 seeds) are marked ``evidence``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from auv_plant_sim.plant.sonar import SonarModel, SonarParams
from auv_plant_sim.plant.sonar_latency import DeliveryQueue
from auv_plant_sim.scenario.model import load_scenario
from auv_sonar_servo.controller_pipeline import ControllerPipeline
from auv_sonar_servo.delayed_update import DelayStats
from auv_sonar_servo.estimator_pipeline import (EstimatorPipeline, ScreeningParams, SonarReturn,
                                                diagnostic_report)
from auv_sonar_servo.latency_predictor import CommandHistory, predict_through_commands
from auv_sonar_servo.range_estimator import (RangeEstimator, RangeEstimatorParams,
                                             process_covariance, transition_matrix)
from auv_sonar_servo.sliding_mode import SlidingModeParams
from tools_loader import load_tool

MS = 1_000_000
PING_NS = 50 * MS                       # 20 Hz sonar


# -- delivery: fixed delay plus jitter, in order, stamped at acquisition ---------------------
@pytest.mark.pure
def test_fixed_latency_delivers_each_return_exactly_that_late():
    q = DeliveryQueue(seed=1)
    dues = [q.push(k * PING_NS, k * PING_NS, 0.8, 0.0, float(k)) for k in range(5)]
    assert dues == [k * PING_NS + 800 * MS for k in range(5)]
    assert list(q.pop_due(800 * MS - 1)) == []                 # nothing before 0.8 s
    got = list(q.pop_due(800 * MS + PING_NS))                  # 0.85 s: the first two
    assert [(d.stamp_ns, d.payload) for d in got] == [(0, (0.0,)), (PING_NS, (1.0,))]
    assert len(q) == 3


@pytest.mark.pure
def test_jitter_stays_in_its_bounds_and_delivery_keeps_the_order():
    q = DeliveryQueue(seed=7)
    acquired = [k * PING_NS for k in range(2000)]
    due = np.array([q.push(t, t, 0.8, 0.1) for t in acquired])
    delay = (due - np.array(acquired)) * 1e-9
    # each return waits latency + J, J in [0, 0.1]; waiting for an earlier one adds at most
    # (0.8 + 0.1) - (0.8 + one ping) < 0.1, so the delay stays within [0.8, 0.9]
    assert delay.min() >= 0.8 and delay.max() <= 0.9 + 1e-9
    assert np.all(np.diff(due) >= 0)                             # in order
    assert np.ptp(delay) > 0.09                                  # the jitter is drawn
    waited = np.diff(due) == 0
    assert waited.any()                  # some later return waited for an earlier one


@pytest.mark.pure
def test_jitter_has_its_own_stream_and_leaves_the_sonar_draws_unchanged():
    p = SonarParams(noise_model='uniform', noise_amplitude=0.1, spike_probability=0.2)
    plain = SonarModel(p, seed=5)
    late = SonarModel(p.replace(latency=0.8, latency_jitter=0.1), seed=5)
    queue = DeliveryQueue(seed=5)
    a = [float(plain.measure(0.0, k * 0.05)) for k in range(200)]
    b = []
    for k in range(200):
        b.append(float(late.measure(0.0, k * 0.05)))
        queue.push(k * PING_NS, k * PING_NS, 0.8, 0.1)
    assert a == b


@pytest.mark.pure
def test_a_batch_row_delivers_as_the_single_sonar_with_its_seed():
    seeds = [3, 11]
    batch = DeliveryQueue(seeds, (2, 3))
    singles = [DeliveryQueue(s) for s in seeds]
    for k in range(50):
        due = batch.push(k * PING_NS, k * PING_NS, 0.5, 0.2)
        for row, q in enumerate(singles):
            assert np.all(due[row] == q.push(k * PING_NS, k * PING_NS, 0.5, 0.2))


@pytest.mark.pure
@pytest.mark.parametrize('field, value', [('latency', -0.1), ('latency_jitter', math.nan),
                                          ('latency', 61.0)])
def test_bad_latency_names_the_field(field, value):
    with pytest.raises(Exception, match=field):
        SonarParams(**{field: value})


# -- the delayed-measurement update ----------------------------------------------------------
def _returns(n: int, seed: int = 2) -> list[tuple[int, float]]:
    rng = np.random.default_rng(seed)
    # a vehicle closing at 0.3 m/s from 5 m, +-0.1 m uniform noise
    return [(k * PING_NS, 5.0 - 0.3 * k * 0.05 + float(rng.uniform(-0.1, 0.1)))
            for k in range(n)]


PARAMS = RangeEstimatorParams(process_noise=3.0, measurement_noise=0.0034)
FREE = ScreeningParams(confirm_count=1)


@pytest.mark.pure
def test_a_late_return_fused_at_its_stamp_equals_the_filter_that_got_it_on_time():
    late = EstimatorPipeline(PARAMS.replace(predict_to_arrival=True), FREE)
    on_time = RangeEstimator(PARAMS)
    prev = None
    for stamp, r in _returns(60):
        arrival = stamp + 800 * MS
        late.step(SonarReturn(stamp, r), now_ns=arrival)
        on_time.step(r, 0.0 if prev is None else (stamp - prev) * 1e-9)
        prev = stamp
        x, P, est_stamp = late.estimate(arrival)
        # by hand: the on-time posterior at the stamp predicted 0.8 s, F x and F P F^T + Q
        F, Q = transition_matrix(0.8), process_covariance(0.8, PARAMS.process_noise)
        assert est_stamp == arrival
        np.testing.assert_allclose(x, F @ on_time.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(P, F @ on_time.P @ F.T + Q, rtol=1e-11, atol=1e-12)
        # and a filter that buffered its state at the stamp and re-ran its 16 control-tick
        # predictions (0.05 s each) to the arrival: the same estimate to rounding
        rerun = RangeEstimator(PARAMS, x0=on_time.x, P0=on_time.P)
        for _ in range(16):
            rerun.predict(0.05)
        np.testing.assert_allclose(x, rerun.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(P, rerun.P, rtol=1e-9, atol=1e-9)
    # the filter itself stays at the last stamp (it is what the next return predicts from)
    np.testing.assert_array_equal(late.estimator.x, on_time.x)


@pytest.mark.pure
def test_without_prediction_a_late_return_is_todays_filter_fed_late():
    late = EstimatorPipeline(PARAMS, FREE)        # predict_to_arrival off (default)
    today = EstimatorPipeline(PARAMS, FREE)
    for stamp, r in _returns(40):
        a = late.step(SonarReturn(stamp, r), now_ns=stamp + 850 * MS)
        b = today.step(SonarReturn(stamp, r))
        assert (int(a.status), bool(a.publish)) == (int(b.status), bool(b.publish))
        x, P, est_stamp = late.estimate(stamp + 850 * MS)
        assert est_stamp == stamp                     # the posterior, stamped at acquisition
        assert np.array_equal(x, today.estimator.x) and np.array_equal(P, today.estimator.P)


@pytest.mark.pure
def test_on_time_returns_leave_the_estimate_bit_for_bit_the_posterior():
    pipe = EstimatorPipeline(PARAMS.replace(predict_to_arrival=True), FREE)
    for stamp, r in _returns(20):
        pipe.step(SonarReturn(stamp, r), now_ns=stamp)
        x, P, est_stamp = pipe.estimate(stamp)
        assert est_stamp == stamp and x is pipe.estimator.x and P is pipe.estimator.P
        # a receiver whose clock lags the stamp does not predict backwards either
        assert pipe.estimate(stamp - 10 * MS)[0] is pipe.estimator.x


@pytest.mark.pure
def test_delay_statistics_and_delayed_updates_on_diagnostics():
    pipe = EstimatorPipeline(PARAMS, FREE)
    delays_ms = [800, 850, 900, 820]
    for k, d in enumerate(delays_ms):
        pipe.step(SonarReturn(k * PING_NS, 5.0), now_ns=k * PING_NS + d * MS)
    pipe.step(SonarReturn(4 * PING_NS, 5.0), now_ns=4 * PING_NS)       # one on time
    _, _, values = diagnostic_report(pipe, age_s=0.0, stale_timeout_s=1.0)
    assert float(values['delivery_delay_mean_s']) == pytest.approx(
        (0.8 + 0.85 + 0.9 + 0.82 + 0.0) / 5, rel=1e-3)
    assert float(values['delivery_delay_max_s']) == pytest.approx(0.9)
    assert values['delayed_updates'] == '4'


@pytest.mark.pure
def test_absent_elements_of_a_batch_are_left_as_they_are():
    stats = DelayStats((2,))
    pipe = EstimatorPipeline(PARAMS, FREE, (2,))
    pipe.step(SonarReturn(np.array([0, 0]), np.array([5.0, 5.0])), now_ns=800 * MS,
              present=np.array([True, False]))
    assert pipe.counts['received'].tolist() == [1, 0]
    assert pipe.counts['foreign'].tolist() == [0, 0]
    assert pipe.estimator.initialized.tolist() == [True, False]
    assert pipe.delay.count.tolist() == [1, 0]
    stats.add(np.array([True, False]), np.array([True, False]), np.array([0, 0]), 500 * MS)
    assert stats.max_s[0] == pytest.approx(0.5) and math.isnan(stats.max_s[1])


# -- the controller's latency predictor --------------------------------------------------------
@pytest.mark.pure
def test_predictor_under_constant_thrust_is_constant_acceleration_kinematics():
    # alpha_hat tiny: the model acceleration is beta_hat n|n|; Heun's rule is exact for it
    beta, n = 1e-5, 200.0                       # a = 0.4 m/s^2
    hist = CommandHistory()
    for i in range(20):
        hist.add(i * PING_NS, n, keep_s=5.0)
    x, v = predict_through_commands(-2.0, 0.1, 150 * MS, 950 * MS, hist, 1e-12, beta, 0.0)
    h = 0.8
    assert float(x) == pytest.approx(-2.0 + 0.1 * h + 0.5 * 0.4 * h * h, abs=1e-9)
    assert float(v) == pytest.approx(0.1 + 0.4 * h, abs=1e-9)


@pytest.mark.pure
def test_predictor_follows_a_command_change_and_zero_before_the_first_command():
    beta = 1e-5
    hist = CommandHistory()
    hist.add(500 * MS, 200.0, keep_s=5.0)         # a = 0.4 m/s^2 from 0.5 s
    hist.add(700 * MS, -100.0, keep_s=5.0)        # a = -0.1 m/s^2 from 0.7 s
    x, v = predict_through_commands(0.0, 0.0, 0, 1000 * MS, hist, 1e-12, beta, 0.0)
    # by hand: rest 0-0.5 s; 0.2 s at 0.4: v 0.08, x 0.008; 0.3 s at -0.1
    v1, x1 = 0.08, 0.008
    assert float(v) == pytest.approx(v1 - 0.1 * 0.3, abs=1e-9)
    assert float(x) == pytest.approx(x1 + v1 * 0.3 - 0.5 * 0.1 * 0.09, abs=1e-9)


@pytest.mark.pure
def test_history_keeps_the_command_in_force_at_the_horizon():
    hist = CommandHistory()
    for i in range(100):
        hist.add(i * PING_NS, float(i), keep_s=1.0)
    assert hist.t_ns[0] <= 99 * PING_NS - 1000 * MS < hist.t_ns[1]


@pytest.mark.pure
def test_predictor_off_is_the_controller_and_on_bridges_an_old_estimate():
    law = SlidingModeParams()
    off = ControllerPipeline(law, 0.05, 0.25)
    on = ControllerPipeline(law.replace(latency_horizon_s=1.0), 0.05, 0.25)
    # a fresh estimate (stamped now): nothing to predict, the same command
    for k in range(10):
        now = k * PING_NS
        a, b = off.step(now, now, -3.0, 0.1, -2.0), on.step(now, now, -3.0, 0.1, -2.0)
        assert float(a.n) == float(b.n)
    # 0.9 s old: failsafe without the predictor, commanded with it
    now = 10 * PING_NS + 900 * MS
    assert not bool(off.step(now, now - 900 * MS, -3.0, 0.1, -2.0).ok)
    assert bool(on.step(now, now - 900 * MS, -3.0, 0.1, -2.0).ok)
    assert not bool(on.step(now + PING_NS, now - 1300 * MS, -3.0, 0.1, -2.0).ok)


# -- the node graph: late delivery with the acquisition stamp -------------------------------
@pytest.mark.graph
def test_graph_delivers_late_returns_with_their_acquisition_stamp(context):
    from auv_plant_sim.graph.graph import Graph
    sc = load_scenario('sonar_latency').replace(duration_s=3.0)
    graph = Graph(sc, context=context)
    plant, est = graph.plant, graph.estimator
    try:
        plant.publish_clock_now()
        while plant.sim_time_s < sc.duration_s:
            graph.step_sim()
        values = {kv.key: kv.value for kv in est.diagnostic_status().values}
    finally:
        graph.close()
    d = est.pipeline.delay
    # stamps are the acquisition times, delivered 0.8-0.9 s later (one plant tick, 10 ms,
    # of rounding up); the last return delivered by 3.0 s was taken at or before 2.2 s
    assert 0.8 <= float(d.mean_s) <= 0.9 and float(d.max_s) <= 0.9 + 0.01
    assert int(d.delayed_updates) == est.processed > 30
    assert est.pipeline.last_stamp_ns <= 2_200 * MS
    # taken every 0.05 s from 0, delivered by 3.0 s: those taken by 2.1 s at least (43), by
    # 2.2 s at most (45)
    assert 43 <= est.received <= 45
    assert float(values['delivery_delay_mean_s']) == pytest.approx(float(d.mean_s), rel=1e-3)
    assert values['delayed_updates'] == str(est.processed)


# -- evidence: 32 seeds, the late window [40, 60] s of the 60 s scenario ---------------------
# tools/latency_evidence.py runs the ensembles and renders docs/sonar_latency.md's block from
# docs/sonar_latency.json; the fast gate checks the page, the evidence test the JSON and claims.
evidence_tool = load_tool('latency_evidence')


@pytest.mark.pure
@pytest.mark.evidence
def test_latency_evidence_reproduces_and_its_claims_hold():
    """sonar_latency, seeds 1-32, late window 40-60 s of the 60 s run
    (``tools/latency_evidence.py``): the committed summary is this run's, and, with margins,
    the claims of docs/sonar_latency.md, each a count of the 32 seeds or a mean over them."""
    fresh = evidence_tool.run()
    committed = json.loads((evidence_tool.REPO / evidence_tool.SUMMARY).read_text())
    assert load_tool('evidence_block').same_summary(fresh, committed), \
        'docs/sonar_latency.json is stale: run tools/latency_evidence.py'
    n = fresh['seeds']
    assert n >= 32 and fresh['window_s'] == [40.0, 60.0]
    comp, zero = fresh['compensated'], fresh['zero']
    # compensated: the mean late p2p within 1.5 times the zero-latency loop's (measured
    # well inside), most seeds within 1.5 times its mean, every seed settled at the stand-off
    # (the predictor's model bias, current_hat off by 0.3 m/s, costs a few cm)
    assert comp['ratio'] <= 0.9 * 1.5
    assert comp['within'] >= 0.8 * n
    assert comp['settled'] == n
    assert 0.01 < abs(comp['position_mean_m'] - fresh['setpoint_m']) < 0.1
    # uncompensated with the timeout raised above the delay: oscillates in every seed, far
    # beyond 10 times the zero-latency p2p
    assert fresh['uncompensated']['oscillating'] == n
    assert fresh['uncompensated']['p2p_mean_m'] > 20.0 * zero['p2p_mean_m']
    # with the default 0.25 s timeout every estimate is too old: zero command throughout,
    # the current carries the vehicle away (-1.2192 m/s for 60 s from x = 0 in odom)
    assert fresh['failsafe']['carried'] == n
    assert fresh['failsafe']['final_mean_m'] < fresh['initial_position_m'] - 60.0
    # the simulated verdicts without jitter, in every seed
    by = {(v['mode'], v['latency_s']): v for v in fresh['verdicts']}
    assert by['none', 0.4]['settled'] == n and by['none', 0.8]['oscillating'] == n
    assert by['predictor', 1.2]['settled'] == n
    assert by['none', 0.8]['p2p_mean_m'] > 2.0 * fresh['verdict_oscillates_m']
    # the linear loop: the uncompensated critical latency between the settled and the
    # oscillating simulated delay; the predictor stable beyond 1.2 s at the scenario's gain
    lin = fresh['linear']
    i = lin['k_per_s'].index(fresh['k_per_s'])
    assert 0.4 < lin['none'][i] < 0.8
    assert lin['predictor'][i] is None or lin['predictor'][i] > 1.2
    # per gain: uncompensated shorter the higher the gain (one plant tick at k = 2 /s), the
    # predictor longer than it, the command-blind prediction to arrival shorter than it
    assert lin['none'] == sorted(lin['none'], reverse=True) and len(set(lin['none'])) == 3
    assert lin['none'][lin['k_per_s'].index(2.0)] == pytest.approx(fresh['plant_dt_s'])
    for k_none, k_pred, k_arr in zip(lin['none'], lin['predictor'], lin['arrival']):
        assert k_pred is None or k_pred > k_none + 0.3
        assert k_arr <= k_none
    assert lin['arrival'][i] < lin['none'][i]
