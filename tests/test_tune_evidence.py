"""Evidence for ``auv-servo tune`` (marker ``evidence``: ``make test-evidence``), with the
smallest ensembles that show it honestly (held out: >= 64 runs of 120 s on draws and seeds the
search never used):

* ``paper_tau`` with ``plant.tau`` uniform in [0.5, 1.5] s and ``plant.current`` within
  +-50 % of the paper's: the pick is stable on every held-out run, the defaults are not, and
  the pick runs through the node graph;
* the nominal ``paper_step``: the pick is no worse than the defaults in IAE and in late
  propeller std on the held-out seeds.
"""

from __future__ import annotations

import math

import pytest

from auv_plant_sim.tune.search import TuneSpec
from auv_plant_sim.tune.study import run_tune

pytestmark = pytest.mark.evidence

GAINS = (('controller.eta', 0.05, 2.0, True), ('controller.phi', 0.05, 2.0, True),
         ('controller.lambda1', 0.1, 3.0, True), ('controller.lambda2', 0.0, 3.0, False))


@pytest.mark.graph          # the pick's run through the node graph
def test_paper_tau_pick_is_stable_on_every_held_out_plant(tmp_path):
    spec = TuneSpec(scenario='paper_tau', tune=GAINS,
                    uncertain=(('plant.tau', 0.5, 1.5), ('plant.current', -1.8288, -0.6096)),
                    objective='iae', trials=48, seeds=2, samples=8, duration_s=120.0,
                    held_out_samples=64, held_out_seeds=2)
    report = run_tune(spec, tmp_path / 'tau', graph=True, plots=True)
    assert report['held_out']['runs'] == 128 and report['held_out']['duration_s'] == 120.0
    assert report['tuned']['fraction_stable'] == 1.0, report['tuned']
    assert report['tuned']['min_standoff_m'] >= 1.0
    assert report['baseline']['fraction_stable'] < 1.0, report['baseline']
    graph = report['graph_check']
    assert graph['duration_s'] == pytest.approx(30.0, abs=0.05)
    assert math.isfinite(graph['iae_m_s']) and abs(graph['final_error_m']) < 0.5, graph
    for name in ('params/sliding_mode_controller.yaml', 'params/range_estimator.yaml',
                 'pareto.png', 'robustness.png', 'report.json'):
        assert (tmp_path / 'tau' / name).is_file(), name


@pytest.mark.pure
def test_paper_step_pick_no_worse_than_defaults(tmp_path):
    spec = TuneSpec(scenario='paper_step', tune=GAINS, objective='iae+0.1*chatter',
                    trials=48, seeds=4, samples=1, duration_s=120.0, held_out_samples=1,
                    held_out_seeds=64)
    report = run_tune(spec, tmp_path / 'step', graph=False, plots=False)
    base, tuned = report['baseline'], report['tuned']
    assert report['held_out']['runs'] == 64
    assert tuned['fraction_stable'] == 1.0
    assert tuned['iae_m_s'] <= base['iae_m_s'], (tuned, base)
    assert tuned['late_propeller_std_rad_s'] <= base['late_propeller_std_rad_s'], (tuned, base)
