"""Tests of the sonar model :mod:`auv_plant_sim.plant.sonar`: seeding, noise statistics, faults,
range limits (REP-117 codes) and parameter validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_plant_sim.plant.sonar import (SonarModel, SonarParams,
                                       uniform_noise_amplitude_for_variance, window_list)

pytestmark = pytest.mark.pure

TARGET = 20.0
BIG = 200_000


def _faulty_params(**changes):
    base = dict(target_position=TARGET, noise_model='uniform', noise_amplitude=0.2,
                spike_probability=0.05, dropout_probability=0.02, dropout_duration=0.5,
                dropout_windows=((2.0, 2.5),))
    base.update(changes)
    return SonarParams(**base)


def _sequence(model, steps=200, rate=20.0, x=0.0):
    return np.array([model.measure(x, k / rate) for k in range(steps)])


def test_same_seed_same_returns_different_seed_different():
    p = _faulty_params()
    a = _sequence(SonarModel(p, seed=7, batch_shape=(3,)))
    b = _sequence(SonarModel(p, seed=7, batch_shape=(3,)))
    c = _sequence(SonarModel(p, seed=8, batch_shape=(3,)))
    np.testing.assert_array_equal(a, b)
    finite = np.isfinite(a) & np.isfinite(c)
    assert finite.sum() > 400
    assert np.mean(a[finite] != c[finite]) > 0.99
    # All faults occur in this sequence, so the comparison covers them.
    assert np.isinf(a).any() and (a > TARGET + 0.5).any()


def test_scalar_model_returns_zero_dim_float():
    r = SonarModel(SonarParams(target_position=TARGET), seed=0).measure(1.5, 0.0)
    assert isinstance(r, np.ndarray) and r.shape == () and float(r) == TARGET - 1.5


def test_noise_none_is_exact_range():
    model = SonarModel(SonarParams(target_position=TARGET), seed=0, batch_shape=(4,))
    x = np.array([0.0, 1.0, 5.0, 19.0])
    np.testing.assert_array_equal(model.measure(x, 0.0), TARGET - x)


def test_uniform_noise_bounded_with_variance_a2_over_3():
    amp = 0.5
    p = SonarParams(target_position=TARGET, noise_model='uniform', noise_amplitude=amp)
    err = SonarModel(p, seed=3, batch_shape=(BIG,)).measure(0.0, 0.0) - TARGET
    assert np.all(np.abs(err) <= amp)
    assert abs(err.mean()) < 0.005
    assert math.isclose(err.var(), amp ** 2 / 3.0, rel_tol=0.02)
    assert math.isclose(p.noise_variance, amp ** 2 / 3.0)
    # It fills the interval (uniform, not e.g. triangular).
    assert err.max() > 0.99 * amp and err.min() < -0.99 * amp
    hist, _ = np.histogram(err, bins=10, range=(-amp, amp))
    assert hist.min() > 0.9 * BIG / 10
    assert math.isclose(uniform_noise_amplitude_for_variance(amp ** 2 / 3.0), amp)


def test_gaussian_noise_std():
    std = 0.3
    p = SonarParams(target_position=TARGET, noise_model='gaussian', noise_amplitude=std)
    err = SonarModel(p, seed=4, batch_shape=(BIG,)).measure(0.0, 0.0) - TARGET
    assert math.isclose(err.std(), std, rel_tol=0.01)
    assert abs(err.mean()) < 0.005
    assert np.abs(err).max() > 3.5 * std      # unbounded tails, unlike uniform
    assert math.isclose(p.noise_variance, std ** 2)


def test_spike_rate_and_offsets():
    p = SonarParams(target_position=TARGET, spike_probability=0.1, spike_min=1.0, spike_max=3.0)
    err = SonarModel(p, seed=5, batch_shape=(BIG,)).measure(0.0, 0.0) - TARGET
    spikes = err != 0.0
    assert abs(spikes.mean() - 0.1) < 0.005
    assert np.all((err[spikes] >= 1.0) & (err[spikes] <= 3.0))
    assert abs(err[spikes].mean() - 2.0) < 0.02
    # Probability 0 draws no spikes at all.
    p0 = p.replace(spike_probability=0.0)
    np.testing.assert_array_equal(
        SonarModel(p0, seed=5, batch_shape=(1000,)).measure(0.0, 0.0), TARGET)


def test_random_dropouts_last_dropout_duration():
    rate = 16.0                  # exact binary times: k / 16 s
    duration = 0.5               # 8 returns
    p = SonarParams(target_position=TARGET, dropout_probability=0.05, dropout_duration=duration)
    seq = _sequence(SonarModel(p, seed=11), steps=4000, rate=rate)
    dropped = np.isposinf(seq)
    np.testing.assert_array_equal(seq[~dropped], TARGET)
    # Lengths of the runs of +inf.
    edges = np.diff(np.concatenate([[0], dropped.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    lengths = ends - starts
    if ends[-1] == len(seq):          # a run cut off by the end of the sequence
        lengths = lengths[:-1]
    assert len(lengths) > 50
    assert np.all(lengths == round(duration * rate))


def test_dropout_window():
    p = SonarParams(target_position=TARGET, dropout_windows=window_list([[1.0, 2.0], [3, 3.5]]))
    model = SonarModel(p, seed=0, batch_shape=(2,))
    for t, expect_drop in [(0.95, False), (1.0, True), (1.5, True), (1.999, True), (2.0, False),
                           (3.2, True), (3.5, False)]:
        r = model.measure(0.0, t)
        assert r.shape == (2,)
        assert np.all(np.isposinf(r) == expect_drop), t


def test_out_of_range_codes():
    p = SonarParams(target_position=TARGET, min_range=0.5, max_range=10.0,
                    noise_model='uniform', noise_amplitude=0.01)
    model = SonarModel(p, seed=0, batch_shape=(5,))
    # ranges: 25 (too far), 19.9 (too far), 5 (ok), 0.2 (too close), -1 (behind: too close)
    x = np.array([-5.0, 0.1, 15.0, 19.8, 21.0])
    r = model.measure(x, 0.0)
    assert np.isposinf(r[0]) and np.isposinf(r[1])
    assert abs(r[2] - 5.0) <= 0.01
    assert np.isneginf(r[3]) and np.isneginf(r[4])


@pytest.mark.parametrize('changes, prefix', [
    (dict(noise_model='laplace'), "noise_model = 'laplace' is not allowed: must be one of"),
    (dict(noise_amplitude=-0.1), 'noise_amplitude = -0.1 is not allowed: must be >= 0.0'),
    (dict(noise_amplitude=float('nan')), 'noise_amplitude = nan is not allowed'),
    (dict(spike_probability=1.5),
     'spike_probability = 1.5 is not allowed: must be >= 0.0 and <= 1.0'),
    (dict(dropout_probability=-0.1), 'dropout_probability = -0.1 is not allowed'),
    (dict(spike_min=3.0, spike_max=1.0), 'spike_max = 1.0 is not allowed: must be >= 3.0'),
    (dict(dropout_duration=-1.0), 'dropout_duration = -1.0 is not allowed: must be >= 0.0'),
    (dict(min_range=-1.0), 'min_range = -1.0 is not allowed: must be >= 0.0'),
    (dict(min_range=5.0, max_range=5.0), 'max_range = 5.0 is not allowed: must be > 5.0'),
    (dict(field_of_view=0.0), 'field_of_view = 0.0 is not allowed: must be > 0.0'),
    (dict(target_position=float('inf')), 'target_position = inf is not allowed'),
    (dict(dropout_windows=((2.0, 1.0),)),
     'dropout_windows[0][1] = 1.0 is not allowed: must be >= 2.0'),
    (dict(dropout_windows=((1.0,),)), 'dropout_windows[0] = (1.0,) is not allowed'),
])
def test_validation_names_field_value_and_range(changes, prefix):
    with pytest.raises(ValueError) as info:
        SonarParams(**changes)
    assert str(info.value).startswith(prefix), str(info.value)


def test_seed_validation():
    with pytest.raises(ValueError, match=r'^seed = -1 is not allowed'):
        SonarModel(SonarParams(), seed=-1)
    with pytest.raises(ValueError, match=r'^seed = 1.5 is not allowed: must be an integer'):
        SonarModel(SonarParams(), seed=1.5)
