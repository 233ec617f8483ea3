"""Step metrics per setpoint segment, and one settling rule for run, analyze, sweeps and the
paper tools."""

import math

import numpy as np
import pytest

from auv_plant_sim.metrics.step import (SETTLING_RULE, segment_metrics, setpoint_changes,
                                        step_response_metrics)
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.metrics.run import scenario_metrics
from auv_plant_sim.sim.engine import simulate

#: paper_step with the setpoint moved from -2 m to -3 m at 30 s (a 1 m step toward the target)
EVENT = {'t': 30.0, 'setpoint_m': -3.0}


def _two_step_trace():
    """A piecewise-linear position on 0.5 s samples, every kink and zero crossing of the error
    on a sample (so the trapezoid IAE is the exact integral), and every settling-band crossing
    between two samples. Setpoint 1.0 m from 0 s (start at 0 m), 0.5 m from 10 s."""
    t = np.arange(41) * 0.5
    knots_t = [0.0, 3.0, 5.5, 10.0, 12.0, 13.0, 17.0, 20.0]
    knots_x = [0.0, 1.2, 1.0, 1.0, 0.5, 0.35, 0.5, 0.5]
    return t, np.interp(t, knots_t, knots_x), [(0.0, 1.0), (10.0, 0.5)]


@pytest.mark.pure
def test_two_setpoints_give_the_hand_worked_segment_metrics():
    t, x, setpoints = _two_step_trace()
    # noise 0.05 m: band = max(2 % of the step, 2 sigma) = 0.1 m in both segments
    first, second = segment_metrics(t, x, setpoints, 0.0, noise_std=0.05)
    # segment 1, 0 -> 1 m: peak 1.2 m at 3 s; back inside +-0.1 m (err 0.2 - 0.08 (t - 3))
    # from 4.25 s, first sample inside 4.5 s; |err| triangles 1 x 2.5/2 + 0.2 x 0.5/2 +
    # 0.2 x 2.5/2 = 1.25 + 0.05 + 0.25 = 1.55 m s
    assert first['t_start_s'] == 0.0 and first['setpoint_m'] == 1.0
    assert first['overshoot_m'] == pytest.approx(0.2)
    assert first['settling_time_s'] == pytest.approx(4.5)
    assert first['iae_m_s'] == pytest.approx(1.55)
    assert first['settling_band_m'] == pytest.approx(0.1)
    assert first['settling_band_rule'].startswith('noise floor')
    # segment 2, 1 -> 0.5 m (downward): lowest 0.35 m at 13 s, overshoot 0.15 m; err -0.15 +
    # 0.0375 (t - 13) inside 0.1 m from 14.33 s, first sample 14.5 s = 4.5 s after its start;
    # IAE 0.5 x 2/2 + 0.15 x 1/2 + 0.15 x 4/2 = 0.5 + 0.075 + 0.3 = 0.875 m s
    assert second['t_start_s'] == 10.0 and second['setpoint_m'] == 0.5
    assert second['initial_m'] == 1.0
    assert second['overshoot_m'] == pytest.approx(0.15)
    assert second['settling_time_s'] == pytest.approx(4.5)
    assert second['iae_m_s'] == pytest.approx(0.875)
    # the summary: the largest overshoot, the summed IAE, the last segment's settling time
    m = step_response_metrics(t, x, 0.5, 0.0, setpoints=setpoints, noise_std=0.05)
    assert m['overshoot'] == pytest.approx(0.2)
    assert m['iae'] == pytest.approx(1.55 + 0.875)
    assert m['settling_time_s'] == pytest.approx(4.5)
    assert m['final_error'] == pytest.approx(0.0)
    assert [s['setpoint_m'] for s in m['segments']] == [1.0, 0.5]


@pytest.mark.pure
def test_a_batch_of_segmented_runs_equals_the_runs_one_at_a_time_bitwise():
    t, x, setpoints = _two_step_trace()
    rng = np.random.default_rng(3)
    runs = x + rng.normal(0.0, 0.03, (2, 3, t.size))
    batch = step_response_metrics(t, runs, 0.5, 0.0, setpoints=setpoints, noise_std=0.05,
                                  command=runs * 10)
    for i in range(2):
        for j in range(3):
            one = step_response_metrics(t, runs[i, j], 0.5, 0.0, setpoints=setpoints,
                                        noise_std=0.05, command=runs[i, j] * 10)
            for key in ('overshoot', 'iae', 'settling_time_s', 'final_error', 'late_p2p'):
                b, s = batch[key][i, j], one[key]
                assert (math.isnan(b) and s is None) or b == s, key
            for seg_b, seg_s in zip(batch['segments'], one['segments']):
                for key in ('overshoot_m', 'iae_m_s', 'initial_m'):
                    assert np.broadcast_to(seg_b[key], (2, 3))[i, j] == seg_s[key], key


@pytest.mark.pure
def test_setpoint_history_rules():
    # a sampled setpoint: one entry per change, NaN (unknown) samples skipped
    t = np.arange(6.0)
    assert setpoint_changes(t, [np.nan, -2, -2, -3, -3, -2]) == [(1.0, -2.0), (3.0, -3.0),
                                                                   (5.0, -2.0)]
    x = np.linspace(-5.0, -2.0, t.size)
    # a change to the value in force and one after the last sample start no segment; the
    # first setpoint holds from the first sample even when it is known only later
    segs = segment_metrics(t, x, [(2.0, -2.0), (3.0, -2.0), (9.0, -3.0)], -5.0)
    assert [(s['t_start_s'], s['setpoint_m']) for s in segs] == [(0.0, -2.0)]
    sc = load_scenario('paper_step').replace(events=(EVENT, {'t': 40.0, 'plant': {'tau': 0.0}}))
    assert sc.setpoint_history == [(0.0, -2.0), (30.0, -3.0)]


@pytest.fixture(scope='module')
def event_run():
    """paper_step with the setpoint event, through the batch simulation."""
    sc = load_scenario('paper_step').replace(events=(EVENT,))
    res = simulate(sc)
    return sc, res, scenario_metrics(sc, res.t, res.x, command=res.n)


@pytest.mark.pure
def test_a_setpoint_event_gives_one_segment_per_setpoint_in_the_simulation(event_run):
    sc, res, m = event_run
    first, second = m['segments']
    assert (first['t_start_s'], first['setpoint_m']) == (0.0, -2.0)
    assert second['t_start_s'] == pytest.approx(30.0) and second['setpoint_m'] == -3.0
    # each overshoot against its own setpoint (the final setpoint alone made it 1.64 m)
    assert 0.0 < first['overshoot_m'] < 1.0 and 0.0 < second['overshoot_m'] < 1.0
    assert m['overshoot'] == max(first['overshoot_m'], second['overshoot_m'])
    assert m['iae'] == pytest.approx(first['iae_m_s'] + second['iae_m_s'])
    assert m['settling_time_s'] == second['settling_time_s'] < 15.0
    # the summed IAE is the integral of |x - the setpoint in force| (the simulation's own)
    direct = np.trapezoid(np.abs(res.x - res.setpoint), res.t)
    assert m['iae'] == pytest.approx(direct, rel=1e-3)
    assert res.setpoint[-1] == -3.0 and m['final_error'] == pytest.approx(res.x[-1] + 3.0)


@pytest.mark.pure
def test_the_sweep_settles_by_the_rule_of_run(tmp_path):
    import pyarrow.parquet as pq

    from auv_plant_sim.sweep.runner import SweepSpec, sweep
    spec = SweepSpec(scenario='paper_step', grid=(('plant.tau', (0.0,)),), seeds=2,
                     duration_s=20.0, window_s=2.0)
    summary = sweep(spec, tmp_path, plots=False)
    row = next(r for r in pq.read_table(tmp_path / 'runs.parquet').to_pylist()
               if r['seed'] == 2)
    sc = load_scenario('paper_step').replace(duration_s=20.0)
    res = simulate(sc, seed=2)
    m = scenario_metrics(sc, res.t, res.x, command=res.n, late_window=2.0)
    assert m['settling_band_rule'].startswith('noise floor')
    assert row['settling_time_s'] == pytest.approx(m['settling_time_s'], abs=1e-9)
    assert row['settling_time_s'] < 10.0      # the 2 % band inside the noise: > 45 s
    assert SETTLING_RULE in summary['verdict'] and 'noise floor' in summary['verdict']


@pytest.mark.graph
def test_run_and_analyze_give_the_same_segments(tmp_path):
    from auv_plant_sim.analysis.cli import analyze_bag
    from scenario_helpers import run_graph
    sc = load_scenario('paper_step').replace(duration_s=45.0, events=(EVENT,))
    result = run_graph(sc, tmp_path / 'bag')
    run = result.metrics
    ana = analyze_bag(tmp_path / 'bag', out_dir=tmp_path / 'ana')
    assert ana['setpoint_source'] == '/controller/state'
    assert len(run['segments']) == len(ana['segments']) == 2
    assert run['overshoot_m'] == max(s['overshoot_m'] for s in run['segments']) < 1.0
    for r, a in zip(run['segments'], ana['segments']):
        assert a['setpoint_m'] == r['setpoint_m']
        # the bag places a change at the stamp of the estimate its control cycle used
        assert a['t_start_s'] - ana['segments'][0]['t_start_s'] == pytest.approx(
            r['t_start_s'], abs=0.11)
        assert a['overshoot_m'] == pytest.approx(r['overshoot_m'], abs=0.01)
        assert a['iae_m_s'] == pytest.approx(r['iae_m_s'], rel=0.03)
        assert a['settling_time_s'] == pytest.approx(r['settling_time_s'], abs=0.2)
    assert ana['overshoot_m'] == pytest.approx(run['overshoot_m'], abs=0.01)
    assert ana['settling_time_s'] == pytest.approx(run['settling_time_s'], abs=0.2)
