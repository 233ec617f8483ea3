"""A batch with sonar latency and jitter is its runs one at a time, bit for bit: each row
draws its own jitter, and the numpy engine feeds each vehicle its returns at their own delivery
ticks (:meth:`~auv_plant_sim.plant.sonar_latency.DeliveryQueue.pop_due`)."""

from __future__ import annotations

import numpy as np
import pytest

from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.scenario.overrides import apply_overrides
from auv_plant_sim.sim.engine import simulate


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True))


@pytest.mark.pure
def test_a_jittered_batch_equals_its_runs_one_at_a_time():
    sc = apply_overrides(load_scenario('sonar_latency'), {'scenario.duration_s': 8.0})
    seeds = [1, 2, 3, 4]
    batch = simulate(sc, (len(seeds),), seed=seeds, engine='numpy')
    for i, s in enumerate(seeds):
        one = simulate(sc, (1,), seed=[s], engine='numpy')
        for name in ('x', 'x_est', 'xdot_est', 'n', 'nis'):
            assert _same(getattr(batch, name)[:, i], getattr(one, name)[:, 0]), (s, name)
        for key, count in batch.counts.items():
            assert int(count[i]) == int(one.counts[key][0]), (s, key)
