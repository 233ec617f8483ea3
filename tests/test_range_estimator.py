"""Tests of the gated constant-acceleration range filter :mod:`auv_sonar_servo.range_estimator`.

With the gate open it must be the textbook Kalman filter (checked step by step against
filterpy); the gate must reject spikes visibly (status, counts, NIS), re-acquire a genuine
jump after ``reacquire_count`` consecutive gate failures, reset the counter on every accepted
update; invalid returns must not touch the state; the covariance must stay bounded, symmetric
and positive definite during a long dropout; a batch must equal scalar filters.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from auv_sonar_servo.range_estimator import (
    ACCEPTED, INITIALIZED, INVALID, REACQUIRED, REJECTED, UNINITIALIZED, RangeEstimator,
    RangeEstimatorParams, STATUS_NAMES, process_covariance, transition_matrix)

pytestmark = pytest.mark.pure

DT = 0.05


def _true_range(steps, r0=10.0, v=-0.4, a=0.01):
    t = np.arange(steps) * DT
    return r0 + v * t + 0.5 * a * t * t


def _measurements(steps, std=0.1, seed=0, **kw):
    return _true_range(steps, **kw) + np.random.default_rng(seed).normal(0.0, std, steps)


def test_process_covariance_equals_filterpy():
    for dt, q in [(0.05, 1.0), (0.2, 0.01), (1.0, 3.0)]:
        np.testing.assert_allclose(process_covariance(dt, q),
                                   Q_continuous_white_noise(3, dt, q), rtol=1e-15)
    np.testing.assert_array_equal(transition_matrix(0.5),
                                  [[1.0, 0.5, 0.125], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize('q, R', [(1.0, 0.01), (0.01, 0.25), (50.0, 0.04)])
def test_open_gate_matches_filterpy_step_by_step(q, R):
    x0 = np.array([9.0, 0.0, 0.0])
    P0 = np.diag([2.0, 1.0, 0.5])
    zs = _measurements(400, std=math.sqrt(R), seed=1)
    kf = KalmanFilter(dim_x=3, dim_z=1)
    kf.F = transition_matrix(DT)
    kf.H = np.array([[1.0, 0.0, 0.0]])
    kf.Q = Q_continuous_white_noise(3, DT, q)
    kf.R = np.array([[R]])
    kf.x = x0.reshape(3, 1).copy()
    kf.P = P0.copy()
    est = RangeEstimator(RangeEstimatorParams(process_noise=q, measurement_noise=R,
                                              gate_threshold=math.inf,
                                              max_variance=(math.inf,) * 3),
                         x0=x0, P0=P0)
    for z in zs:
        kf.predict()
        est.predict(DT)
        np.testing.assert_allclose(est.x, kf.x[:, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(est.P, kf.P, rtol=0, atol=1e-9)
        res = est.update(z)
        kf.update(z)
        assert int(res.status) == ACCEPTED
        np.testing.assert_allclose(est.x, kf.x[:, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(est.P, kf.P, rtol=0, atol=1e-9)
        assert float(res.nis) == pytest.approx(float(kf.y[0, 0] ** 2 / kf.S[0, 0]), rel=1e-9)
    assert int(est.counts['accepted']) == len(zs)
    # The filter actually tracks: final range error well below the measurement noise.
    assert abs(float(est.range) - _true_range(400)[-1]) < math.sqrt(R)


def _run(params, zs, x0=(10.0, -0.4, 0.0)):
    est = RangeEstimator(params, x0=np.array(x0))
    xs, status, nis = [], [], []
    for z in zs:
        res = est.step(z, DT)
        xs.append(est.x.copy())
        status.append(int(res.status))
        nis.append(float(res.nis))
    return est, np.array(xs), np.array(status), np.array(nis)


def test_gate_rejects_spikes_visibly_and_estimate_unaffected():
    params = RangeEstimatorParams(process_noise=0.5, measurement_noise=0.01,
                                  gate_threshold=10.83, reacquire_count=5)
    clean = _measurements(400, std=0.1, seed=2)
    spiked = clean.copy()
    spike_at = np.arange(40, 400, 37)
    spiked[spike_at] += 2.5
    _, x_clean, st_clean, _ = _run(params, clean)
    est, x_spk, st_spk, nis = _run(params, spiked)
    assert np.all(st_spk[spike_at] == REJECTED)
    assert np.all(nis[spike_at] > params.gate_threshold)
    assert int(est.counts['rejected']) == len(spike_at) + int(np.sum(st_clean == REJECTED))
    assert int(est.counts['reacquired']) == 0
    # Rejected returns are skipped: identical to marking them invalid.
    holes = clean.copy()
    holes[spike_at] = np.nan
    _, x_holes, _, _ = _run(params, holes)
    np.testing.assert_allclose(x_spk, x_holes, rtol=0, atol=1e-12)
    # And close to the spike-free run (within the 0.1 m noise std: only the skipped good
    # return is missing), while an ungated filter is pulled away by a large part of the spike.
    assert np.max(np.abs(x_spk[:, 0] - x_clean[:, 0])) < 0.1
    assert np.mean(np.abs(x_spk[:, 0] - x_clean[:, 0])) < 0.01
    _, x_open, _, _ = _run(params.replace(gate_threshold=math.inf), spiked)
    assert np.max(np.abs(x_open[:, 0] - x_clean[:, 0])) > 0.5


@pytest.mark.parametrize('reacquire_count', [1, 3, 8])
def test_genuine_jump_reacquired_after_reacquire_count(reacquire_count):
    params = RangeEstimatorParams(process_noise=0.5, measurement_noise=0.01,
                                  reacquire_count=reacquire_count)
    zs = _measurements(300, std=0.05, seed=3)
    k0 = 150
    zs[k0:] += 3.0                       # the target moved: a genuine, lasting jump
    est, xs, status, _ = _run(params, zs)
    # Gate failures k0 .. k0+N-2 are rejections, the N-th re-acquires on the newest return.
    n = reacquire_count
    assert np.all(status[k0:k0 + n - 1] == REJECTED)
    assert status[k0 + n - 1] == REACQUIRED
    assert xs[k0 + n - 1, 0] == zs[k0 + n - 1]
    assert int(est.counts['reacquired']) == 1
    assert int(est.counts['rejected']) == n - 1
    # Afterwards the filter follows the new range.
    assert np.all(status[k0 + n:] == ACCEPTED)
    assert abs(xs[-1, 0] - (_true_range(300)[-1] + 3.0)) < 0.1
    assert int(est.consecutive_rejects) == 0


def test_counter_resets_on_every_accepted_update():
    """Alternating spike/good returns never re-acquire, even with reacquire_count = 2."""
    params = RangeEstimatorParams(process_noise=0.5, measurement_noise=0.01, reacquire_count=2)
    zs = _measurements(400, std=0.05, seed=4)
    zs[1::2] += 4.0
    est, xs, status, _ = _run(params, zs)
    assert np.all(status[1::2] == REJECTED)
    assert np.all(status[0::2] == ACCEPTED)
    assert int(est.counts['reacquired']) == 0
    assert abs(xs[-1, 0] - _true_range(400)[-1]) < 0.1
    # Positive control: two spikes in a row do re-acquire.
    zs2 = _measurements(100, std=0.05, seed=4)
    zs2[50:52] += 4.0
    _, _, status2, _ = _run(params, zs2)
    assert status2[50] == REJECTED and status2[51] == REACQUIRED


def test_invalid_returns_leave_state_to_prediction():
    params = RangeEstimatorParams(min_range=0.5, max_range=30.0, reacquire_count=3)
    est = RangeEstimator(params, x0=np.array([10.0, -0.4, 0.0]))
    est.step(9.98, DT)
    est.step(20.0, DT)                   # one rejection, counter = 1
    assert int(est.consecutive_rejects) == 1
    bad = [math.nan, math.inf, -math.inf, 0.2, 31.0, -1.0]
    for i, z in enumerate(bad):
        est.predict(DT)
        x_pred, P_pred = est.x.copy(), est.P.copy()
        res = est.update(z)
        assert int(res.status) == INVALID
        assert math.isnan(float(res.nis))
        np.testing.assert_array_equal(est.x, x_pred)
        np.testing.assert_array_equal(est.P, P_pred)
        assert int(est.counts['invalid']) == i + 1
        assert int(est.consecutive_rejects) == 1   # invalid returns neither count nor reset
    # Boundary values are valid.
    assert int(est.step(est.range, DT).status) == ACCEPTED


def test_initialises_on_first_valid_return():
    est = RangeEstimator(RangeEstimatorParams(initial_variance=(0.5, 2.0, 3.0)))
    assert int(est.update(math.inf).status) == INVALID
    est.predict(1.0)
    np.testing.assert_array_equal(est.x, 0.0)          # uninitialised filters do not move
    res = est.step(7.5, DT)
    assert int(res.status) == INITIALIZED
    np.testing.assert_array_equal(est.x, [7.5, 0.0, 0.0])
    np.testing.assert_array_equal(est.P, np.diag([0.5, 2.0, 3.0]))
    assert int(est.step(7.49, DT).status) == ACCEPTED
    assert UNINITIALIZED not in (ACCEPTED, INVALID)


def test_covariance_bounded_symmetric_pd_during_long_dropout():
    vmax = (4.0, 2.0, 1.0)
    params = RangeEstimatorParams(process_noise=1.0, max_variance=vmax)
    est = RangeEstimator(params, x0=np.array([10.0, 0.0, 0.0]))
    for k in range(20_000):                                  # 1000 s without a return
        est.step(math.inf, DT)
        P = est.P
        if k % 100 == 0 or k > 19_990:
            assert np.all(np.diag(P) <= np.array(vmax) * (1 + 1e-12))
            np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12)
            np.linalg.cholesky(P)                             # raises if not PD
            assert np.all(np.linalg.eigvalsh(P) > 0.0)
    assert int(est.counts['invalid']) == 20_000
    # The cap was reached (the test exercises it) and the range std reports it.
    assert float(est.range_std) == pytest.approx(2.0, rel=1e-9)
    # The filter is still usable: a return re-centres it.
    assert int(est.step(10.3, DT).status) == ACCEPTED
    assert abs(float(est.range) - 10.3) < 0.01


def _sequence_for(i, steps=300):
    rng = np.random.default_rng(100 + i)
    zs = _true_range(steps, r0=8.0 + i) + rng.normal(0, 0.1, steps)
    zs[rng.random(steps) < 0.05] += 3.0                     # spikes
    zs[rng.random(steps) < 0.05] = math.inf                 # dropouts
    zs[rng.random(steps) < 0.02] = math.nan
    zs[200 + 5 * i:] -= 2.0                                 # a jump to re-acquire
    zs[:i] = math.inf                                       # late initialisation
    return zs


def test_batch_equals_scalar():
    params = RangeEstimatorParams(process_noise=0.5, measurement_noise=0.01, reacquire_count=4,
                                  max_variance=(2.0, 2.0, 2.0))
    n = 5
    zs = np.stack([_sequence_for(i) for i in range(n)], axis=1)
    batch = RangeEstimator(params, batch_shape=(n,))
    singles = [RangeEstimator(params) for _ in range(n)]
    for row in zs:
        res = batch.step(row, DT)
        for i, est in enumerate(singles):
            r = est.step(row[i], DT)
            assert int(res.status[i]) == int(r.status)
            np.testing.assert_allclose(batch.x[i], est.x, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(batch.P[i], est.P, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(res.nis[i], r.nis, rtol=1e-12, atol=1e-12)
    for name in batch.counts:
        np.testing.assert_array_equal(batch.counts[name],
                                      [int(est.counts[name]) for est in singles], err_msg=name)
    # Every kind of outcome occurred in the comparison.
    for name in ('accepted', 'rejected', 'invalid', 'reacquired', 'initialized'):
        assert batch.counts[name].sum() > 0, name


@pytest.mark.parametrize('changes, prefix', [
    (dict(process_noise=0.0), 'process_noise = 0.0 is not allowed: must be > 0.0'),
    (dict(process_noise=-1.0), 'process_noise = -1.0 is not allowed'),
    (dict(measurement_noise=0.0), 'measurement_noise = 0.0 is not allowed: must be > 0.0'),
    (dict(measurement_noise=float('nan')), 'measurement_noise = nan is not allowed'),
    (dict(process_noise=float('nan')), 'process_noise = nan is not allowed'),
    (dict(gate_threshold=0.0), 'gate_threshold = 0.0 is not allowed: must be > 0.0'),
    (dict(reacquire_count=0), 'reacquire_count = 0 is not allowed: must be an integer >= 1'),
    (dict(reacquire_count=2.5), 'reacquire_count = 2.5 is not allowed: must be an integer'),
    (dict(initial_variance=(1.0, 1.0)), 'initial_variance = (1.0, 1.0) is not allowed'),
    (dict(initial_variance=(1.0, 0.0, 1.0)), 'initial_variance[1] = 0.0 is not allowed'),
    (dict(max_variance=(100.0, 0.5, 100.0)),
     'max_variance[1] = 0.5 is not allowed: must be >= initial_variance[1]'),
    (dict(min_range=-0.1), 'min_range = -0.1 is not allowed'),
    (dict(min_range=2.0, max_range=1.0), 'max_range = 1.0 is not allowed: must be > 2.0'),
])
def test_validation_names_field_value_and_range(changes, prefix):
    with pytest.raises(ValueError) as info:
        RangeEstimatorParams(**changes)
    assert str(info.value).startswith(prefix), str(info.value)


@pytest.mark.parametrize('dt', [-0.1, math.nan, math.inf])
def test_bad_predict_interval_raises(dt):
    with pytest.raises(ValueError, match=r'^dt = '):
        RangeEstimator(RangeEstimatorParams()).predict(dt)


def test_batch_of_per_element_q_r_gate_equals_single_filters():
    # issue 9c: q, R and the gate batch-shaped (one per column, broadcast over rows) give each
    # filter what a single filter with its scalar values gives
    rng = np.random.default_rng(7)
    qs = np.array([0.01, 1.0, 10.0, 1000.0])
    Rs = np.array([0.001, 0.00774, 0.05, 0.2])
    gates = np.array([9.0, 10.83, np.inf, 4.0])
    batch = RangeEstimator(RangeEstimatorParams(process_noise=qs, measurement_noise=Rs,
                                                gate_threshold=gates), (2, 4))
    singles = [[RangeEstimator(RangeEstimatorParams(process_noise=float(qs[p]),
                                                    measurement_noise=float(Rs[p]),
                                                    gate_threshold=float(gates[p])))
                for p in range(4)] for _ in range(2)]
    truth = 5.0 + 0.3 * np.arange(400) * 0.05
    for k in range(400):
        z = truth[k] + rng.normal(0.0, 0.1, (2, 4))
        if k % 37 == 5:
            z[0, :] += 3.0            # outliers: gated differently per column
        if k % 53 == 7:
            z[1, 1] = np.nan
        dt = 0.05 if k % 11 else 0.1
        res = batch.step(z, dt)
        for j in range(2):
            for p in range(4):
                r = singles[j][p].step(z[j, p], dt)
                assert int(res.status[j, p]) == int(r.status)
                s = singles[j][p]
                assert np.allclose(batch.x[j, p], s.x, rtol=0, atol=1e-12)
                assert np.allclose(batch.P[j, p], s.P, rtol=0, atol=1e-12)
    for name in STATUS_NAMES:
        assert [[int(s.counts[name]) for s in row] for row in singles] \
            == batch.counts[name].tolist()
    assert batch.counts['rejected'].sum() > 0


def test_batch_params_validated_element_wise_and_shape_checked():
    with pytest.raises(ValueError, match=r'process_noise\[2\]'):
        RangeEstimatorParams(process_noise=[1.0, 2.0, -1.0])
    with pytest.raises(ValueError, match=r'measurement_noise\[0\]'):
        RangeEstimatorParams(measurement_noise=[0.0])
    p = RangeEstimatorParams(process_noise=[1.0, 2.0, 3.0], gate_threshold=[9.0, np.inf, 4.0])
    assert p.process_noise.shape == (3,) and not p.process_noise.flags.writeable
    with pytest.raises(ValueError, match='batch shape'):
        RangeEstimator(p, (2, 4))
    with pytest.raises(ValueError, match='batch shape'):
        RangeEstimator(p)
    assert RangeEstimatorParams(process_noise=2).process_noise == 2   # scalars as given
    Q = process_covariance(0.05, np.array([1.0, 10.0]))
    assert Q.shape == (2, 3, 3)
    assert np.array_equal(Q[1], process_covariance(0.05, 10.0))
