"""Signal quality and multipath: the sonar's per-return variance and false echoes, the
estimator's quality threshold, return-variance R and the re-acquire that refuses to lock on.

Fast tests work their cases out by hand (a tracking filter fed constant or linear ranges, so
the rule's decision is known in advance); the evidence tests run ``sonar_multipath``,
``target_moved`` and ``sonar_quality`` over 32 seeds each.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from auv_msgs_util.errors import UserError
from auv_plant_sim.plant.sonar import SonarModel, SonarParams
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.sim import compiled
from auv_plant_sim.sim.engine import simulate
from auv_sonar_servo.estimator_pipeline import (WARN, EstimatorPipeline, SonarReturn,
                                                diagnostic_report)
from auv_sonar_servo.multipath import candidate_add, candidate_rate, looks_double, motion_fit
from auv_sonar_servo.range_estimator import (ACCEPTED, INITIALIZED, INVALID, REACQUIRED,
                                             REJECTED, RangeEstimator, RangeEstimatorParams,
                                             transition_matrix)
from tools_loader import load_tool

evidence_tool = load_tool('quality_evidence')

DT = 0.05                  # a 20 Hz sonar
SEEDS = 32
FILTER = dict(process_noise=10.0, measurement_noise=0.00774, gate_threshold=10.83,
              reacquire_count=10)


def _feed(params, zs, variances=None):
    """Step one filter through ``zs`` [m] every DT; its statuses."""
    est = RangeEstimator(params)
    statuses = []
    for i, z in enumerate(zs):
        v = None if variances is None else variances[i]
        statuses.append(int(est.step(z, DT if i else 0.0, v).status))
    return est, statuses


# -- the sonar model ---------------------------------------------------------------------
@pytest.mark.pure
def test_quality_model_off_reports_the_noise_variance_and_draws_as_before():
    base = SonarParams(noise_model='uniform', noise_amplitude=0.15, spike_probability=0.1)
    with_quality = base.replace(quality_model='range', variance_per_m=0.01)
    a, b = SonarModel(base, seed=7), SonarModel(with_quality, seed=7)
    for k in range(200):
        ra, rb = float(a.measure(1.0, k * DT)), float(b.measure(1.0, k * DT))
        assert ra == rb                               # the quality draws: their own stream
        assert a.variance == 0.15 ** 2 / 3.0          # uniform +-A: A^2 / 3
        # noise variance + 0.01 m^2/m * range (no low-quality returns at probability 0)
        assert b.variance == pytest.approx(0.15 ** 2 / 3.0 + 0.01 * abs(rb), rel=1e-12)


@pytest.mark.pure
def test_low_quality_returns_are_noisier_and_report_it():
    p = SonarParams(target_position=5.0, quality_model='range', low_quality_probability=0.25,
                    low_quality_noise=0.5)
    sonar = SonarModel(p, seed=3)
    r = np.array([float(sonar.measure(1.0, k * DT)) or 0.0 for k in range(4000)])
    v = []
    sonar = SonarModel(p, seed=3)
    for k in range(4000):
        sonar.measure(1.0, k * DT)
        v.append(sonar.variance)
    low = np.array(v) > 0.0
    assert 0.2 < low.mean() < 0.3                               # 25 % of the returns
    assert np.all(r[~low] == 4.0)                               # noise-free good returns
    assert np.std(r[low] - 4.0) == pytest.approx(0.5, rel=0.1)  # their extra noise
    assert np.all(np.array(v)[low] == 0.25)                     # 0.5^2 reported


@pytest.mark.pure
@pytest.mark.parametrize('mode, expected', [('double', 2 * 4.0), ('reflector', 3.3)])
def test_multipath_window_returns_the_false_echo(mode, expected):
    p = SonarParams(target_position=5.0, multipath_windows=((1.0, 2.0),), multipath_mode=mode,
                    multipath_range=3.3)
    sonar = SonarModel(p, seed=0)
    assert float(sonar.measure(1.0, 0.95)) == 4.0
    assert float(sonar.measure(1.0, 1.0)) == expected
    assert float(sonar.measure(1.0, 1.95)) == expected
    assert float(sonar.measure(1.0, 2.0)) == 4.0


@pytest.mark.pure
@pytest.mark.parametrize('changes, field', [
    (dict(multipath_mode='triple'), 'multipath_mode'),
    (dict(quality_model='snr'), 'quality_model'),
    (dict(low_quality_probability=1.5), 'low_quality_probability'),
    (dict(multipath_windows=((2.0, 1.0),)), 'multipath_windows[0][1]'),
])
def test_sonar_quality_fields_are_validated(changes, field):
    with pytest.raises(UserError, match=r'^' + re_escape(field)):
        SonarParams(**changes)


def re_escape(text):
    import re
    return re.escape(text)


@pytest.mark.pure
@pytest.mark.parametrize('changes, field', [
    (dict(max_return_variance=0.0), 'max_return_variance'),
    (dict(multipath_rate_tolerance=-1.0), 'multipath_rate_tolerance'),
    (dict(multipath_hold_s=0.0), 'multipath_hold_s'),
    (dict(multipath_check='yes'), 'multipath_check'),
])
def test_estimator_quality_fields_are_validated(changes, field):
    with pytest.raises(UserError, match=r'^' + re_escape(field)):
        RangeEstimatorParams(**changes)


# -- the quality threshold and R -----------------------------------------------------------
@pytest.mark.pure
def test_returns_above_the_variance_threshold_are_dropped_and_counted():
    p = RangeEstimatorParams(**FILTER, max_return_variance=0.1)
    zs = [2.0, 2.0, 2.0, 2.0, 2.0, 2.0]
    variances = [0.01, 0.2, 0.1, 0.0, 0.5, math.nan]   # 0 and NaN: unknown, kept
    est, statuses = _feed(p, zs, variances)
    assert statuses == [INITIALIZED, INVALID, ACCEPTED, ACCEPTED, INVALID, ACCEPTED]
    assert int(est.fault_counts['low_quality']) == 2
    pipe = EstimatorPipeline(p)
    for i, (z, v) in enumerate(zip(zs, variances)):
        pipe.step(SonarReturn(i * 50_000_000, z, 0.1, 50.0, variance=v))
    _, _, values = diagnostic_report(pipe, age_s=0.0, stale_timeout_s=1.0)
    assert values['low_quality'] == '2' and values['invalid'] == '2'


@pytest.mark.pure
@pytest.mark.parametrize('use, R_expected', [(True, 0.04), (False, 0.00774)])
def test_update_takes_the_return_variance_as_R_when_asked(use, R_expected):
    x0, P0 = np.array([3.0, -0.2, 0.0]), np.diag([0.5, 0.3, 0.2])
    est = RangeEstimator(RangeEstimatorParams(**{**FILTER, 'gate_threshold': math.inf},
                                              use_return_variance=use), x0=x0, P0=P0)
    kf = KalmanFilter(dim_x=3, dim_z=1)
    kf.F, kf.H = transition_matrix(DT), np.array([[1.0, 0.0, 0.0]])
    kf.Q = Q_continuous_white_noise(3, DT, FILTER['process_noise'])
    kf.x, kf.P = x0.reshape(3, 1).copy(), P0.copy()
    for z in (2.9, 3.1, 2.7, 3.05):
        kf.predict()
        kf.update(z, R=np.array([[R_expected]]))
        assert int(est.step(z, DT, 0.04).status) == ACCEPTED
        np.testing.assert_allclose(est.x, kf.x[:, 0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(est.P, kf.P, rtol=0, atol=1e-12)


# -- the multipath rule ----------------------------------------------------------------------
@pytest.mark.pure
def test_rule_pieces_by_hand():
    assert looks_double(4.0, 2.0) and not looks_double(2.9, 2.0)      # boundary 1.5 r = 3
    assert not looks_double(math.nan, 2.0)
    sums = (0.0,) * 5
    for i, z in enumerate((1.0, 1.5, 2.0)):                            # 5 m/s, exactly
        sums = candidate_add(sums, 0.1 * i, z, True)
    assert candidate_rate(sums) == pytest.approx(5.0, rel=1e-12)
    assert math.isnan(candidate_rate(candidate_add((0.0,) * 5, 0.0, 1.0, True)))
    # no accepted return yet: the filter's prediction is the motion reference
    assert motion_fit((0.0,) * 5, 2.5, -0.1) == (2.5, -0.1)


def _hover_then(false_z, n_false, after=None, **changes):
    """A filter tracking 2.0 m at rest for 2 s, then ``n_false`` returns of ``false_z``."""
    zs = [2.0] * 40 + [false_z] * n_false + (after or [])
    return _feed(RangeEstimatorParams(**FILTER, **changes), zs)


@pytest.mark.pure
def test_second_bounce_at_hover_is_refused_and_named():
    # without the check: 9 rejections, then the 10th locks on to 4 m
    est, st = _hover_then(4.0, 40)
    assert st[40:50] == [REJECTED] * 9 + [REACQUIRED] and float(est.range) == 4.0
    # with it: every return of the window rejected, re-acquires refused from the 10th on;
    # the true range back at the motion reference is re-acquired once MIN_CANDIDATE = 5
    # returns show it at the reference's rate (0 m/s): a fresh filter on 2.0 m
    est, st = _hover_then(4.0, 40, after=[2.0] * 6, multipath_check=True)
    assert st[40:80] == [REJECTED] * 40
    assert float(est.mp_candidate) == 2.0            # the last refused one: a true return
    assert st[80:] == [REJECTED] * 4 + [REACQUIRED, ACCEPTED] and float(est.range) == 2.0
    assert int(est.fault_counts['multipath_suspected']) == 31 + 4
    pipe = EstimatorPipeline(RangeEstimatorParams(**FILTER, multipath_check=True))
    for i, z in enumerate([2.0] * 40 + [4.0] * 20):
        pipe.step(SonarReturn(i * 50_000_000, z, 0.1, 50.0))
    level, message, values = diagnostic_report(pipe, age_s=0.0, stale_timeout_s=1.0)
    assert level >= WARN and 'multipath suspected' in message and '4.00 m' in message
    assert values['multipath_suspected'] == '11' and values['multipath_candidate_m'] == '4.0000'


@pytest.mark.pure
@pytest.mark.parametrize('new_range', [2.6, 2.9])
def test_a_real_move_at_hover_is_followed_as_without_the_check(new_range):
    # 2.0 -> 2.6 or 2.9 m: below 1.5 x 2.0 m, and at rest: the widening gate takes the new
    # range after a few rejections, return for return as without the check
    plain_est, plain = _hover_then(new_range, 30)
    est, checked = _hover_then(new_range, 30, multipath_check=True)
    assert checked == plain and REJECTED in plain[40:] and plain[-1] == ACCEPTED
    assert np.array_equal(est.x, plain_est.x) and abs(float(est.range) - new_range) < 0.05
    assert int(est.fault_counts['multipath_suspected']) == 0


def _approach(false_track, n=30, v=-0.5, **changes):
    """Accepted returns approaching at ``v`` m/s from 6 m, then ``false_track(r_true)``."""
    r = [6.0 + v * DT * i for i in range(60 + n)]
    zs = r[:60] + [false_track(x) for x in r[60:]]
    return _feed(RangeEstimatorParams(**FILTER, **changes), zs)


@pytest.mark.pure
@pytest.mark.parametrize('name, track, refused', [
    ('target moved 1 m away', lambda r: r + 1.0, False),     # keeps the vehicle's rate
    ('second bounce', lambda r: 2.0 * r, True),              # twice the rate and range
    ('reflector at 5.5 m', lambda r: 5.5, True),             # rate 0, the vehicle -0.5 m/s
])
def test_while_moving_only_a_track_at_the_vehicles_rate_is_taken(name, track, refused):
    # accepted returns at 4.5 m and -0.5 m/s, then the false (or moved) track from i = 60
    plain_est, plain = _approach(track)
    taken = [s for s in plain[61:] if s in (ACCEPTED, REACQUIRED)]
    assert plain[60] == REJECTED and taken                   # without the check: followed
    est, st = _approach(track, multipath_check=True)
    if refused:
        assert st[60:] == [REJECTED] * 30, name              # coasting throughout
        assert int(est.fault_counts['multipath_suspected']) == 30 - 9
    else:
        assert st == plain and np.array_equal(est.x, plain_est.x)


@pytest.mark.pure
def test_limitation_a_fixed_range_echo_nearer_than_the_target_at_rest_is_taken():
    # at rest, a constant false range below 1.5 x the range has the vehicle's range rate (0)
    # and is what a target that moved looks like: the rule cannot tell them apart
    est, st = _hover_then(1.4, 30, multipath_check=True)
    assert st[40] == REJECTED and st[-1] == ACCEPTED and abs(float(est.range) - 1.4) < 0.05
    assert int(est.fault_counts['multipath_suspected']) == 0


@pytest.mark.pure
def test_a_refused_candidate_persisting_for_the_hold_is_taken_as_real():
    est, st = _hover_then(4.0, 60, multipath_check=True, multipath_hold_s=0.98)
    first = st.index(REACQUIRED)
    # first refusal at the 10th false return (index 49); 0.98 s later is 20 returns on
    assert first == 40 + 9 + 20 and float(est.range) == 4.0
    assert st[first + 1:] == [ACCEPTED] * (len(st) - first - 1)


@pytest.mark.pure
def test_batch_equals_one_filter_each():
    params = RangeEstimatorParams(**FILTER, multipath_check=True, max_return_variance=0.1,
                                  use_return_variance=True)
    rng = np.random.default_rng(4)
    zs = np.concatenate([2.0 + 0.05 * rng.standard_normal((40, 3)),
                         4.0 + 0.05 * rng.standard_normal((30, 3)),
                         2.0 + 0.05 * rng.standard_normal((20, 3))])
    var = np.where(rng.random(zs.shape) < 0.1, 0.3, 0.003)
    batch = RangeEstimator(params, (3,))
    singles = [RangeEstimator(params) for _ in range(3)]
    for i in range(len(zs)):
        res = batch.step(zs[i], DT if i else 0.0, var[i])
        for j, s in enumerate(singles):
            r = s.step(zs[i, j], DT if i else 0.0, var[i, j])
            assert int(res.status[j]) == int(r.status)
    for j, s in enumerate(singles):
        assert np.array_equal(batch.x[j], s.x) and np.array_equal(batch.P[j], s.P)
        for k in batch.fault_counts:
            assert int(batch.fault_counts[k][j]) == int(s.fault_counts[k])


@pytest.mark.pure
def test_compiled_engine_names_the_new_features():
    for name, why in (('sonar_multipath', 'sonar multipath windows'),
                      ('sonar_quality', 'the sonar quality model')):
        reason = compiled.unsupported(load_scenario(name), record=('x',))
        assert reason is not None and why in reason and 'multipath rules' in reason


@pytest.mark.pure
def test_shipped_multipath_scenario_fails_safe_in_a_short_seeded_run():
    sc = load_scenario('sonar_multipath').replace(duration_s=26.0)
    run = simulate(sc, batch_shape=(4,), seed=[0, 1, 2, 3])
    assert np.all(run.counts['multipath_suspected'] > 0)
    assert np.min(-run.x) >= float(sc.controller.min_standoff)
    assert np.max(evidence_tool.published_error(run)) <= 0.5


# -- evidence: tools/quality_evidence.py runs the ensembles and renders the two blocks of
# docs/sonar_quality.md from docs/sonar_quality.json; the fast gate checks the page, the
# evidence test the JSON and the claims
@pytest.mark.pure
@pytest.mark.evidence
def test_quality_evidence_reproduces_and_its_claims_hold():
    """Seeds 0-31 of sonar_quality (window 20-60 s), sonar_multipath with and without the
    check and with a reflector (0-60 s) and target_moved with the check (window 50-60 s)
    (``tools/quality_evidence.py``): the committed summary is this run's, and, with margins,
    the claims of docs/sonar_quality.md, each a count of the 32 seeds or a mean over them."""
    fresh = evidence_tool.run()
    committed = json.loads((evidence_tool.REPO / evidence_tool.SUMMARY).read_text())
    assert load_tool('evidence_block').same_summary(fresh, committed), \
        'docs/sonar_quality.json is stale: run tools/quality_evidence.py'
    n = fresh['seeds']
    assert n >= SEEDS
    q = fresh['quality']
    # the threshold and the return variance as R: a smaller RMS error in every seed, by far
    # on the mean; about 10 % of the 1200 returns dropped in every seed
    assert q['better'] == n
    assert q['rms_rules_mean_m'] < 0.75 * q['rms_neither_mean_m']
    assert q['received_min'] == q['received_max'] == 1200
    assert q['dropped_min'] > 60 and 0.05 * 1200 < q['dropped_mean'] < 0.15 * 1200
    m = fresh['multipath']
    check, plain, refl, moved = m['check'], m['plain'], m['reflector'], m['moved']
    # with the check: never locks on (every published estimate within 0.5 m, with margin on
    # the mean), never closer than min_standoff, the fault counted in every seed
    assert check['error_ok'] == n and check['closest_ok'] == n and check['suspected_in'] == n
    assert check['error_mean_m'] < 0.6 * m['error_limit_m']
    assert check['closest_mean_m'] > 1.2 * m['min_standoff_m']
    # without it the same sonar locks on in every seed: re-acquired on the echo, the error
    # about the echo's extra range, the vehicle driven through the target (range < 0)
    assert plain['error_ok'] == 0 and plain['reacquired_in'] == n
    assert plain['error_mean_m'] > 4.0 * m['error_limit_m'] and plain['closest_mean_m'] < 0.0
    # a reflector: never closer than min_standoff; most seeds keep the error (the documented
    # limitation takes the echo in the others)
    assert refl['closest_ok'] == n and refl['error_ok'] >= 0.9 * n
    # target_moved with the check: re-acquired once in every seed, settled in the late window
    assert moved['reacquired_once'] == n and moved['reacquired_in'] == n
    assert moved['error_ok'] == n and moved['error_mean_m'] < 0.3 * m['error_limit_m']
