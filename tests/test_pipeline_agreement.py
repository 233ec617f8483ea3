"""One implementation of each rule: the node graph on sim time, the batch simulation and
``auv-servo reestimate`` of the graph's own bag agree on every shipped scenario.

All three run the same pure pipelines (``estimator_pipeline``, ``controller_pipeline``,
``auv_plant_sim.plant.dynamics.plant_step``), so the counts are identical and the estimates equal to
1e-9 m. Stamp disorder is included: the simulated sonar stamps its returns with the plant
node's own rule (``SonarModel.stamp_ns``). Foreign frames / radiation types and floods come
from other publishers, not from a sonar model, so no scenario (and no simulation) has them;
``tests/test_misconfiguration.py`` and ``tests/test_hostile.py`` cover them on the node.
"""

from __future__ import annotations

import numpy as np
import pytest

from auv_msgs_util.cdr import decode_odometry
from auv_msgs_util.rosbag2_mcap import iter_messages
from auv_plant_sim.plant.sonar_latency import has_latency
from auv_plant_sim.scenario.files import available_scenarios
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.analysis.reestimate import reestimate
from auv_plant_sim.graph.run import run_scenario
from auv_sonar_servo.range_estimator import FAULT_COUNT_NAMES
from scenario_helpers import estimator_node_values

KEYS = ('accepted', 'rejected', 'invalid', 'reacquired', 'out_of_order', 'published')


def _estimates(bag) -> dict[int, tuple[float, float]]:
    """/range_estimate of a bag by stamp [ns]: (x [m], vx [m/s])."""
    out = {}
    for m in iter_messages(bag, ('/range_estimate',)):
        t, x, vx, _pc, _tc = decode_odometry(m.data)
        out[int(round(t * 1e9))] = (x, vx)
    return out


@pytest.mark.pure
def test_every_shipped_scenario_is_covered():
    assert len(available_scenarios()) >= 10 and 'stamp_disorder' in available_scenarios()


@pytest.mark.graph
@pytest.mark.parametrize('name', available_scenarios())
def test_graph_simulation_and_reestimate_agree(context, tmp_path, name):
    sc = load_scenario(name)
    graph = run_scenario(sc, context=context, record_dir=tmp_path / 'bag')
    core = simulate(sc)
    re = reestimate(str(tmp_path / 'bag'), str(tmp_path / 're'), estimator_node_values(sc))

    recorded, again = _estimates(tmp_path / 'bag'), _estimates(tmp_path / 're')
    graph_counts = {k: graph.metrics['estimator_counts'][k] for k in KEYS}
    assert graph_counts['published'] == len(recorded)  # every estimate the node published
    core_counts = {k: int(core.counts[k]) for k in KEYS}
    core_counts['accepted'] += int(core.counts['initialized'])
    re_counts = {k: re[k] for k in KEYS}
    assert graph_counts == core_counts == re_counts
    if name == 'stamp_disorder':
        assert core_counts['out_of_order'] > 50          # the fault really is exercised
    if name == 'bad_ranges':
        assert core_counts['invalid'] > 50
    # the signal-quality and multipath rules' counts in metrics.json (0 while they are off)
    faults = {k: int(core.counts.get(k, 0)) for k in FAULT_COUNT_NAMES}
    assert graph.metrics['estimator_faults'] == faults
    if name == 'sonar_multipath':
        assert faults['multipath_suspected'] > 0
    if name == 'sonar_quality':
        assert faults['low_quality'] > 0

    # estimates: the graph's recording, its re-estimation and the simulation, by stamp
    assert len(again) == re_counts['published']
    assert recorded.keys() == again.keys()
    rec = np.array([recorded[s] for s in sorted(recorded)])
    assert np.max(np.abs(rec - np.array([again[s] for s in sorted(recorded)]))) <= 1e-9
    if not has_latency(sc.sonar):   # a late estimate enters the history at its arrival
        rows = np.array([int(round(s * sc.plant_rate_hz * 1e-9)) for s in sorted(recorded)])
        sim = np.stack([core.x_est[rows], core.xdot_est[rows]], axis=-1)
        assert np.max(np.abs(rec - sim)) <= 1e-9
    # and so the closed loops themselves
    assert graph.x.shape == core.x.shape
    assert np.max(np.abs(graph.x - core.x)) <= 1e-9
