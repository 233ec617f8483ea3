"""The sweep's faster paths give the numbers of the plain ones bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest


def _bits(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


@pytest.mark.pure
def test_estimate_errors_of_a_batch_estimated_from_one_sample_on_equal_single_runs():
    # every row's estimate from sample 45 on (a sweep chunk's usual case: no row is copied
    # out of the batch), a 2-D batch, against each run alone
    from auv_plant_sim.metrics.step import estimate_errors
    rng = np.random.default_rng(5)
    x = np.cumsum(rng.normal(0.0, 0.05, (3, 4, 300)), axis=-1) - 2.0
    est = x + rng.normal(0.0, 0.1, x.shape)
    est[..., :45] = np.nan
    rmse, worst = estimate_errors(x, est)
    assert rmse.shape == worst.shape == (3, 4)
    for i in np.ndindex(3, 4):
        one = estimate_errors(x[i], est[i])
        assert _bits(rmse[i], one[0]) and _bits(worst[i], one[1]), i
    # by hand on one row: the error is the noise added from sample 45 on
    d = est[1, 2, 45:] - x[1, 2, 45:]
    assert rmse[1, 2] == pytest.approx(math.sqrt(np.mean(d ** 2)), rel=1e-12)
    assert worst[1, 2] == np.max(np.abs(d))


@pytest.mark.pure
def test_compiled_filter_step_keeps_the_state_where_a_return_is_flooded():
    # a 250 Hz sonar screened at 200 Hz (the pipeline's max_rate_hz): every other return is
    # a flood, not used, and the filter step of that tick keeps every lane's state as it
    # was; the compiled loop against the numpy path, every history and count bit for bit
    from auv_plant_sim.scenario.model import load_scenario
    from auv_plant_sim.sim import compiled
    from auv_plant_sim.sim.engine import simulate
    sc = load_scenario('paper_step').replace(duration_s=1.0, plant_rate_hz=500.0,
                                             sonar_rate_hz=250.0, control_rate_hz=50.0)
    names = compiled.HISTORIES
    fast = simulate(sc, (3, 2), seed=[4, 5, 6], record=names, engine='compiled')
    slow = simulate(sc, (3, 2), seed=[4, 5, 6], record=names, engine='numpy')
    assert fast.counts['flood'].min() > 0 and fast.counts['processed'].min() > 0
    for name in names:
        assert np.array_equal(getattr(fast, name), getattr(slow, name), equal_nan=True), name
    for key in slow.counts:
        assert np.array_equal(fast.counts[key], slow.counts[key]), key
