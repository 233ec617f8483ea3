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
