"""The compiled loop's lane groups (:data:`~auv_plant_sim.sim.compiled.LANES` vehicles per
group, :data:`~auv_plant_sim.sim.compiled.BLOCK` per call): a vehicle's run does not depend
on the lanes it shares a group with, whether the group takes the vectorised plant step (one
RK4 sub-step everywhere, the lag in every lane or in none) or the per-lane one."""

from __future__ import annotations

import numpy as np
import pytest

from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.scenario.overrides import apply_overrides
from auv_plant_sim.sim import compiled
from auv_plant_sim.sim.result import SimulationResult

pytestmark = pytest.mark.pure

RECORD = ('x', 'xdot', 'thrust', 'n', 'x_est', 'nis', 'z')


def _bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def _vehicle(res: SimulationResult, j: int, p: int) -> dict[str, np.ndarray]:
    return {k: np.ascontiguousarray(getattr(res, k)[:, j, p]) for k in RECORD} | {
        f'count {k}': np.array([v[j, p]]) for k, v in res.counts.items()}


@pytest.mark.parametrize('tau', [
    [0.0, 0.0, 0.5, 0.0, 0.9],   # groups with and without the lag: the per-lane plant step
    [0.4] * 5,                   # the lag in every lane: the vectorised step with the lag
])
def test_a_vehicle_runs_the_same_in_any_lane_group(tau):
    base = load_scenario('paper_step').replace(duration_s=4.0)
    # a fast-drag point (several RK4 sub-steps) in the first variant only
    alpha = [0.3] * 4 + ([400.0] if tau[0] == 0.0 else [0.3])
    sc = apply_overrides(base, {'plant.tau': np.array(tau), 'plant.alpha': np.array(alpha),
                                'controller.phi': np.linspace(0.2, 0.6, 5)}, where='test')
    seeds = list(range(100, 100 + 2 * compiled.BLOCK // 5 + 3))   # 2 blocks and a part
    shape = (len(seeds), 5)
    assert shape[0] * shape[1] > 2 * compiled.BLOCK and compiled.LANES < compiled.BLOCK
    batch = compiled.simulate(sc, shape, record=RECORD, seed=seeds)
    assert compiled.dynamics.substeps_for_speed(400.0, 1.2192, 0.01) > 1
    # vehicles in the first and last groups and across a block boundary, alone in a batch
    for j, p in [(0, 0), (0, 4), (25, 2), (51, 1), (51, 4), (len(seeds) - 1, 3)]:
        point = apply_overrides(base, {'plant.tau': tau[p], 'plant.alpha': alpha[p],
                                       'controller.phi': float(np.linspace(0.2, 0.6, 5)[p])},
                                where='test')
        alone = compiled.simulate(point, (1, 1), record=RECORD, seed=[seeds[j]])
        a, b = _vehicle(batch, j, p), _vehicle(alone, 0, 0)
        assert a.keys() == b.keys()
        for key in a:
            assert _bits(a[key].astype(float), b[key].astype(float)), (j, p, key)
    # the seeds' runs differ (the noise draws): the comparisons saw distinct runs
    assert len({batch.x_est[:, j, 0].tobytes() for j in range(4)}) == 4
