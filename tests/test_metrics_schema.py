"""The run-metrics schema: every tool reports by its names, once each, and the shared function
gives hand-worked numbers of a synthetic run."""

import json
import math

import numpy as np
import pytest
import pyarrow.parquet as pq

from auv_msgs_util.errors import UserError
from auv_plant_sim.metrics.schema import (LATE_WINDOW_S, QUANTITIES, SCHEMA, STEP_NAMES, TOOLS,
                                          reported, schema_metrics)
from auv_plant_sim.metrics.step import step_response_metrics
from auv_plant_sim.paper.cases import (PAPER_CASES, PAPER_UNITS, SUMMARY_KEYS, paper_name,
                                       summarize, to_paper_units)
from auv_plant_sim.paper.units import FT_TO_M, RPM_TO_RAD_S
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.sweep.chunk import run_metrics
from auv_plant_sim.sweep.runner import SweepSpec, sweep
from auv_plant_sim.sweep.tables import BOOL_METRICS, FLOAT_METRICS, VERDICT_METRICS

#: Columns of a sweep's tables that are not run metrics: its keys and the swept fields.
SWEEP_KEYS = ('run_id', 'point_id', 'seed')


def _suffix_unit(name: str) -> str | None:
    for suffix, unit in (('_rad_s', 'rad/s'), ('_m_s', None), ('_m', 'm'), ('_s', 's')):
        if name.endswith(suffix):
            return unit
    return None


@pytest.mark.pure
def test_names_are_unique_marked_and_carry_their_unit():
    names = [q.name for q in QUANTITIES]
    assert len(names) == len(set(names)) == len(SCHEMA)
    for q in QUANTITIES:
        assert q.tools and set(q.tools) <= set(TOOLS), q.name
        assert q.dtype in ('float', 'int', 'bool', 'str', 'list', 'dict'), q.name
        assert q.description and '\n' not in q.description, q.name
        want = _suffix_unit(q.name)
        assert want is None or q.unit == want, (q.name, q.unit)
        if q.name.endswith('_m_s'):        # m s (an integral) or m/s (a rate)
            assert q.unit in ('m s', 'm/s'), q.name
    assert set(STEP_NAMES.values()) <= set(SCHEMA)
    assert all(reported(tool) for tool in TOOLS)
    # the paper's names are one per quantity too, and none is another quantity's SI name
    paper = [paper_name(n) for n in SCHEMA]
    assert len(paper) == len(set(paper))
    assert set(PAPER_UNITS) <= set(SCHEMA)


@pytest.mark.pure
def test_an_extra_outside_the_schema_or_the_tool_is_refused():
    with pytest.raises(ValueError, match='propeller_std_rad_s'):
        schema_metrics('sweep', propeller_std_rad_s=1.0)
    with pytest.raises(ValueError, match="'bag' is not marked for 'sweep'"):
        schema_metrics('sweep', bag='b')
    with pytest.raises(ValueError, match='tool'):
        reported('plot')
    # a step metric the tool does not report is left out; an extra wins over the step value
    m = {'final_error': 1.0, 'command_total_variation': 2.0, 'diverged': True}
    assert schema_metrics('run', m, final_error_m=3.0) == {'final_error_m': 3.0}


def _synthetic():
    """A ramp from -1 m onto setpoint 0 m in 10 s, then +-A about it; the command 300 rad/s
    during the ramp, then 100 +- 10 rad/s alternating (dt = 0.5 s, 20 s)."""
    dt, amp = 0.5, 0.02
    i = np.arange(41)
    t = i * dt
    x = np.where(t <= 10.0, -1.0 + 0.1 * t, amp * (-1.0) ** i)
    n = np.where(t < 10.0, 300.0, 100.0 + 10.0 * (-1.0) ** i)
    return t, x, n, dt, amp


@pytest.mark.pure
def test_hand_worked_run_through_the_shared_function():
    t, x, n, dt, amp = _synthetic()
    # by hand: the late window [10, 20] s holds samples 20..40, x(10 s) = 0 and +-A after, so
    # p2p = 2 A; the command there is 110 at the 11 even and 90 at the 10 odd samples
    late_p2p = 2 * amp
    mean = (11 * 110.0 + 10 * 90.0) / 21
    late_std = math.sqrt((11 * (110.0 - mean) ** 2 + 10 * (90.0 - mean) ** 2) / 21)
    # IAE (trapezoid on |x|): the ramp's triangle, the interval 0 -> A, 19 intervals at A
    iae = 0.5 * 10.0 * 1.0 + 0.5 * amp * dt + 19 * amp * dt
    m = step_response_metrics(t, x, 0.0, -1.0, command=n)
    run = schema_metrics('run', m)
    assert run['late_p2p_m'] == pytest.approx(late_p2p, rel=1e-12)
    assert run['late_propeller_std_rad_s'] == pytest.approx(late_std, rel=1e-12)
    assert run['iae_m_s'] == pytest.approx(iae, rel=1e-12)
    assert run['overshoot_m'] == pytest.approx(amp, rel=1e-12)
    assert run['settling_time_s'] == 10.0          # the band is 2 % of the 1 m step = A
    # the sweep names them alike and the paper converts the same numbers
    sw = run_metrics(t, x, n, x, 0.0, -1.0, LATE_WINDOW_S, 1, dt, False)
    for name in ('late_p2p_m', 'late_propeller_std_rad_s', 'iae_m_s'):
        assert sw[name] == run[name], name
    paper = to_paper_units(schema_metrics('summarize', m))
    assert paper['late_p2p_ft'] == pytest.approx(late_p2p / FT_TO_M, rel=1e-12)
    assert paper['late_rpm_std'] == pytest.approx(late_std / RPM_TO_RAD_S, rel=1e-12)
    assert paper['settling_time_s'] == 10.0


@pytest.mark.pure
def test_sweep_tables_use_the_schema_names(tmp_path):
    spec = SweepSpec(scenario='paper_step', grid=(('controller.phi', (0.2, 0.4)),), seeds=2,
                     duration_s=6.0, window_s=2.0)
    sweep(spec, tmp_path, plots=False)
    runs = pq.read_schema(tmp_path / 'runs.parquet').names
    metrics = [c for c in runs if c not in spec.fields]
    assert metrics == list(reported('sweep'))
    assert list(FLOAT_METRICS + BOOL_METRICS + VERDICT_METRICS) == [
        c for c in metrics if c not in SWEEP_KEYS]
    points = pq.read_schema(tmp_path / 'points.parquet').names
    for col in points:
        if col in spec.fields or col in ('point_id', 'n_seeds'):
            continue
        if col.startswith('fraction_'):
            assert col[len('fraction_'):] in BOOL_METRICS + ('unstable', 'undetermined'), col
        else:
            base, stat = col.rsplit('_', 1)
            assert stat in ('mean', 'sd') and base in FLOAT_METRICS, col
    assert 'late_propeller_std_rad_s_mean' in points
    for name in ('estimate_rmse_m', 'estimate_max_abs_error_m', 'min_range_m',
                 'saturation_fraction'):
        assert name in runs and f'{name}_mean' in points and f'{name}_sd' in points, name


@pytest.mark.pure
@pytest.mark.parametrize('old_name, name', [('propeller_std_rad_s', 'late_propeller_std_rad_s'),
                                            ('estimator_rmse_m', 'estimate_rmse_m')])
def test_resuming_chunks_with_old_metric_names_is_refused(tmp_path, old_name, name):
    spec = SweepSpec(scenario='paper_step', grid=(('plant.tau', (0.3, 0.5)),), seeds=1,
                     duration_s=6.0, window_s=2.0, chunk_runs=1)
    sweep(spec, tmp_path, plots=False)
    chunks = sorted((tmp_path / 'chunks').iterdir())
    old = pq.read_table(chunks[0])
    assert name in old.column_names
    pq.write_table(old.rename_columns([old_name if c == name else c
                                       for c in old.column_names]), chunks[0])
    chunks[1].unlink()
    with pytest.raises(UserError, match='older auv-servo sweep'):
        sweep(spec, tmp_path, resume=True, plots=False)


@pytest.mark.pure
def test_run_metrics_and_the_paper_tools_use_the_schema_names():
    from auv_plant_sim.paper.ensemble import run_seed_metrics
    sc = PAPER_CASES['fig5_noise_0.2'].replace(duration_s=12.0)
    res = simulate(sc)
    m = run_metrics(res.t, res.x, res.n, res.x_est, sc.setpoint_m,
                    sc.initial_position_m - sc.sonar.target_position, 2.0, sc.control_div,
                    1.0 / sc.control_rate_hz, True, noise_std=sc.position_noise_std)
    assert list(m) == [n for n in reported('sweep') if n not in SWEEP_KEYS]
    assert SUMMARY_KEYS == tuple(paper_name(n) for n in reported('summarize'))
    assert tuple(summarize(res)) == SUMMARY_KEYS
    ens = run_seed_metrics(res.t, res.x, res.n, res.x_est, float(res.sigma[-1]), sc, 2.0)
    assert list(ens) == [paper_name(n) for n in reported('ensemble')]


@pytest.mark.graph
def test_run_and_analyze_use_the_schema_names(tmp_path):
    from auv_plant_sim.analysis.cli import analyze_bag
    from auv_plant_sim.scenario.model import load_scenario
    from scenario_helpers import run_graph
    result = run_graph(load_scenario('paper_step').replace(duration_s=4.0), tmp_path / 'bag')
    run = set(reported('run'))
    assert set(result.metrics) <= run
    for vehicle in result.metrics['vehicles']:
        assert set(vehicle) <= run and 'late_propeller_std_rad_s' in vehicle
        assert {'min_range_m', 'saturation_fraction'} <= set(vehicle)
    analyze_bag(tmp_path / 'bag', out_dir=tmp_path / 'ana')
    doc = json.loads((tmp_path / 'ana' / 'metrics.json').read_text())
    for section in doc['bags']:
        assert set(section) <= set(reported('analyze'))
        assert {'late_propeller_std_rad_s', 'propeller_tv_rad_s', 'late_p2p_m', 'min_range_m',
                'saturation_fraction', 'estimate_rmse_m',
                'estimate_max_abs_error_m'} <= set(section)
        assert set(section['estimator']) == {'samples', 'velocity_rmse_m_s'}


@pytest.mark.pure
def test_saturation_fraction_of_a_hand_worked_command():
    # the synthetic command over the control ticks 1..39 of 41 samples (none at 0 and at the
    # end): 300 at ticks 1..19, then 110 at the 10 even ticks 20..38 and 90 at the 10 odd ones
    t, x, n, dt, _ = _synthetic()
    kw = dict(setpoint=0.0, initial=-1.0, window_s=LATE_WINDOW_S, control_div=1,
              control_period_s=dt, has_estimator=False)
    for limit, want in ((300.0, 19 / 39), (110.0, 29 / 39), (math.nextafter(110.0, 200.0),
                                                            19 / 39),
                        (90.0, 1.0), (math.inf, 0.0)):
        assert run_metrics(t, x, n, x, max_propeller_speed=limit, **kw)[
            'saturation_fraction'] == want, limit
        # a reverse command saturates alike (|n|)
        assert run_metrics(t, x, -n, x, max_propeller_speed=limit, **kw)[
            'saturation_fraction'] == want, limit
    assert run_metrics(t, x, n, x, **kw)['saturation_fraction'] == 0.0   # no limit given
    # every second tick a control tick: 2..38, 300 at 2..18 (9 of 19), 110 at 20..38 (10)
    kw['control_div'] = 2
    assert run_metrics(t, x, n, x, max_propeller_speed=300.0, **kw)[
        'saturation_fraction'] == 9 / 19
    assert run_metrics(t, x, n, x, max_propeller_speed=110.0, **kw)[
        'saturation_fraction'] == 1.0
    # a batch with one limit per run gives each run's value
    batch = run_metrics(t, np.stack([x] * 3), np.stack([n, -n, n]), np.stack([x] * 3),
                        max_propeller_speed=np.array([300.0, 110.0, math.inf]), **kw)
    assert batch['saturation_fraction'].tolist() == [9 / 19, 1.0, 0.0]


@pytest.mark.pure
def test_sweep_saturation_column_is_each_points_own_limit(tmp_path):
    # a swept controller limit is one per point: each run's column is the count of its
    # control ticks (sim.tick.control_due) with |n| at that point's limit, from a single run
    from auv_plant_sim.scenario.model import load_scenario
    from auv_plant_sim.scenario.overrides import apply_overrides
    from auv_plant_sim.sim.tick import control_due
    limits = (120.0, 400.0)
    spec = SweepSpec(scenario='paper_step', grid=(('controller.max_propeller_speed', limits),),
                     seeds=2, duration_s=6.0, window_s=2.0)
    sweep(spec, tmp_path, plots=False)
    rows = pq.read_table(tmp_path / 'runs.parquet').to_pylist()
    base = load_scenario('paper_step').replace(duration_s=6.0)
    seen = []
    for row in rows:
        limit = row['controller.max_propeller_speed']
        res = simulate(apply_overrides(base, {'controller.max_propeller_speed': limit}),
                       seed=row['seed'])
        steps = res.t.size - 1
        ticks = [k for k in range(res.t.size) if control_due(k, steps, base.control_div)]
        at = sum(abs(float(res.n[k])) >= limit for k in ticks)
        assert row['saturation_fraction'] == at / len(ticks), row
        seen.append(at)
    assert min(seen) < max(seen)     # the lower limit saturates more ticks


def _approach():
    """Six samples 1 s apart (target frame, the target at 0): the vehicle closes from 3 m to
    0.5 m at sample 3, backs off to 1.2 m; the estimate starts at sample 2."""
    t = np.arange(6.0)
    x = np.array([-3.0, -2.0, -1.5, -0.5, -1.0, -1.2])
    est = np.array([np.nan, np.nan, -1.4, -0.8, -1.0, -1.0])
    return t, x, est


@pytest.mark.pure
def test_estimate_errors_and_min_range_of_a_hand_worked_approach():
    """By hand: the true range -x is 3, 2, 1.5, 0.5, 1, 1.2 m, so the closest approach is
    0.5 m. The estimate exists at samples 2..5 with errors +0.1, -0.3, 0, +0.2 m: RMSE
    sqrt((0.01 + 0.09 + 0 + 0.04) / 4) = sqrt(0.035) m, largest |error| 0.3 m. With a hole
    instead (estimate -3.1, NaN, -1.5, -0.5, NaN, -1.2: errors -0.1, 0, 0, 0 at four samples)
    the RMSE is sqrt(0.01 / 4) = 0.05 m and the largest error 0.1 m; without any estimate both
    are NaN. Past the target (x = +0.25 m at its nearest) the closest range is -0.25 m."""
    from auv_plant_sim.metrics.step import estimate_errors, min_range
    t, x, est = _approach()
    assert min_range(x) == 0.5
    assert min_range(np.array([-1.0, 0.25, -0.5])) == -0.25
    rmse, worst = estimate_errors(x, est)
    assert rmse == pytest.approx(math.sqrt(0.035), rel=1e-12)
    assert worst == pytest.approx(0.3, rel=1e-12)
    hole = np.array([-3.1, np.nan, -1.5, -0.5, np.nan, -1.2])
    assert estimate_errors(x, hole) == (pytest.approx(0.05, rel=1e-12),
                                        pytest.approx(0.1, rel=1e-12))
    assert all(math.isnan(v) for v in estimate_errors(x, np.full(6, np.nan)))
    # the sweep's columns are these rules; without an estimator the estimate ones are NaN
    kw = dict(setpoint=-1.0, initial=-3.0, window_s=1.0, control_div=1, control_period_s=1.0)
    n = np.zeros(6)
    sw = run_metrics(t, x, n, est, has_estimator=True, **kw)
    assert (sw['estimate_rmse_m'], sw['estimate_max_abs_error_m'], sw['min_range_m']) == (
        rmse, worst, 0.5)
    sw = run_metrics(t, x, n, est, has_estimator=False, **kw)
    assert math.isnan(sw['estimate_rmse_m']) and math.isnan(sw['estimate_max_abs_error_m'])
    assert sw['min_range_m'] == 0.5


@pytest.mark.pure
def test_estimate_and_approach_columns_of_a_batch_equal_single_runs_bit_for_bit():
    # rows of every kind the batch path groups: estimated throughout, from sample 40 on (two
    # rows: one group), from sample 7 on, with holes, never, and a NaN true position
    from auv_plant_sim.metrics.step import estimate_errors, min_range
    rng = np.random.default_rng(3)
    size = 200
    t = np.arange(size) * 0.05
    x = np.cumsum(rng.normal(0.0, 0.05, (2, 4, size)), axis=-1) - 2.0
    est = x + rng.normal(0.0, 0.1, x.shape)
    est[0, 1, :40] = np.nan
    est[1, 2, :40] = np.nan
    est[0, 2, :7] = np.nan
    est[0, 3, 10:20] = np.nan
    est[1, 0, :] = np.nan
    x[1, 1, 50] = np.nan
    n = rng.normal(0.0, 200.0, x.shape)
    rmse, worst = estimate_errors(x, est)
    closest = min_range(x)
    kw = dict(setpoint=-1.0, initial=-2.0, window_s=2.0, control_div=2,
              control_period_s=0.1, has_estimator=True)
    batch = run_metrics(t, x, n, est, **kw)
    for i in np.ndindex(x.shape[:-1]):
        one = estimate_errors(x[i], est[i])
        row = run_metrics(t, x[i], n[i], est[i], **kw)
        for got, want in ((rmse[i], one[0]), (worst[i], one[1]), (closest[i], min_range(x[i])),
                          (batch['estimate_rmse_m'][i], row['estimate_rmse_m']),
                          (batch['estimate_max_abs_error_m'][i],
                           row['estimate_max_abs_error_m']),
                          (batch['min_range_m'][i], row['min_range_m'])):
            assert np.array_equal(got, want, equal_nan=True), (i, got, want)
    assert math.isnan(rmse[1, 0]) and math.isnan(rmse[1, 1]) and math.isnan(closest[1, 1])
    assert np.isfinite(rmse[0]).all() and (worst[0] >= rmse[0]).all()
    # a row's values are over its estimated samples only
    ok = np.isfinite(est[0, 1])
    assert rmse[0, 1] == pytest.approx(math.sqrt(np.mean((est[0, 1, ok] - x[0, 1, ok]) ** 2)))


@pytest.mark.pure
def test_run_metrics_json_agrees_with_the_sweep_on_one_run():
    # auv-servo run's per-vehicle metrics come from scenario_metrics: on the engine's run the
    # new names equal the sweep's run_metrics, and sample_delay=1 reads histories sampled
    # one tick late (the graph run's, sampled before the plant step)
    from auv_plant_sim.metrics.run import scenario_metrics
    from auv_plant_sim.scenario.model import load_scenario
    from auv_plant_sim.scenario.overrides import apply_overrides
    sc = apply_overrides(load_scenario('paper_step').replace(duration_s=8.0),
                         {'controller.max_propeller_speed': 150.0})
    res = simulate(sc, record=('x', 'n', 'x_est'))
    d = res.every
    held = {k: np.repeat(np.asarray(getattr(res, k)), d.get(k, 1))[:res.t.size]
            for k in ('n', 'x_est')}
    x = np.asarray(res.x)
    m = scenario_metrics(sc, res.t, x, command=held['n'], estimate=held['x_est'])
    run = schema_metrics('run', m)
    sw = run_metrics(res.t, x, held['n'], held['x_est'], sc.setpoint_m,
                     sc.initial_position_m - sc.sonar.target_position, 2.0, sc.control_div,
                     1.0 / sc.control_rate_hz, True, noise_std=sc.position_noise_std,
                     max_propeller_speed=150.0)
    for name in ('estimate_rmse_m', 'estimate_max_abs_error_m', 'min_range_m',
                 'saturation_fraction'):
        assert run[name] == sw[name], name
    assert 0.0 < run['saturation_fraction'] < 1.0 and run['estimate_rmse_m'] > 0.0
    # sampled one tick late: the same time in saturation, the estimate of tick k against the
    # position at k (the final sample has none then)
    from auv_plant_sim.metrics.step import estimate_errors
    late = {k: np.concatenate(([v[0]], v[:-1])) for k, v in held.items()}
    lagged = scenario_metrics(sc, res.t, x, command=late['n'], estimate=late['x_est'],
                              sample_delay=1)
    assert lagged['saturation_fraction'] == run['saturation_fraction']
    assert (lagged['estimate_rmse_m'], lagged['estimate_max_abs_error_m']) == estimate_errors(
        x[:-1], held['x_est'][:-1])
    assert 'estimate_rmse_m' not in scenario_metrics(sc, res.t, x)   # no estimate given
