"""``auv-servo tune`` on a tiny problem (paper_step, 2 plant samples x 2 seeds, 20 s):
determinism, the defaults as trial 0, resume after an interrupted study, the constraints, bad
input, and the ROS 2 parameter files it writes (read back by ``auv-servo run --params-file``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from auv_plant_sim import cli
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.scenario.overrides import apply_overrides
from auv_plant_sim.tune import search as search_mod
from auv_plant_sim.tune.params import (CONTROLLER_NODE, ESTIMATOR_NODE, params_file_overrides,
                                       write_params_files)
from auv_plant_sim.tune.search import (INFEASIBLE_VALUE, TuneSpec, cmaes_population,
                                       search_value, summarise)
from auv_plant_sim.tune.study import pick, run_tune

pytestmark = pytest.mark.pure

TINY = TuneSpec(scenario='paper_step',
                tune=(('controller.eta', 0.05, 1.5, True), ('controller.lambda1', 0.2, 3.0, False)),
                uncertain=(('plant.current', -1.6, -0.8),), objective='iae+0.01*chatter',
                trials=6, seeds=2, samples=2, duration_s=20.0, window_s=5.0, seed=3, batch=3,
                held_out_samples=2, held_out_seeds=2)


def _tune(out: Path, spec: TuneSpec = TINY, **kw) -> dict:
    return run_tune(spec, out, graph=False, plots=False, **kw)


@pytest.fixture(scope='module')
def whole(tmp_path_factory) -> dict:
    """The tiny tune, uninterrupted."""
    return _tune(tmp_path_factory.mktemp('tune') / 'whole')


def _trials(report: dict) -> list[tuple]:
    return [(t['number'], t['params'], t['objective'], t['feasible'])
            for t in report['search']['history']]


def test_same_seed_same_result_and_defaults_are_trial_0(tmp_path, whole):
    a = whole
    b = _tune(tmp_path / 'b')
    assert _trials(a) == _trials(b) and a['pick'] == b['pick'] and a['tuned'] == b['tuned']
    base = load_scenario('paper_step')
    first = a['search']['history'][0]
    assert first['number'] == 0
    assert first['params'] == {'controller.eta': base.controller.eta,
                               'controller.lambda1': base.controller.lambda1}
    assert a['defaults'] == first['params']
    assert len({json.dumps(t['params'], sort_keys=True) for t in a['search']['history']}) == 6


def test_pick_is_feasible_and_nothing_better_is(whole):
    report = whole
    trials = report['search']['history']
    best = [t for t in trials if t['number'] == report['pick_trial']][0]
    assert best['feasible'] and best['fraction_stable'] == 1.0
    assert best['min_standoff_m'] >= load_scenario('paper_step').controller.min_standoff
    assert all(not t['feasible'] for t in trials if t['objective'] < best['objective'])
    # the held-out check is on draws and seeds the search never used
    held, srch = report['held_out'], report['search']
    assert not set(held['seed_values']) & set(srch['seed_values'])
    assert held['runs'] == 4 and report['tuned']['runs'] == 4


def test_unstable_or_too_close_candidate_is_never_picked():
    base = apply_overrides(load_scenario('paper_step'), {'scenario.duration_s': 20.0})
    shape = (3, 2, 2)
    runs = {'stable': np.ones(shape, bool), 'verdict': np.full(shape, 'stable', object),
            'iae_m_s': np.full(shape, 5.0), 'settling_time_s': np.full(shape, 10.0),
            'late_propeller_std_rad_s': np.full(shape, 20.0),
            'min_range_m': np.full(shape, 2.0), 'saturation_fraction': np.zeros(shape)}
    runs['iae_m_s'][0] = 1.0                      # best objective, one run unstable
    runs['stable'][0, 1, 0] = False
    runs['verdict'][0, 1, 0] = 'unstable'
    runs['iae_m_s'][1] = 2.0                      # next best, passes within 0.5 m of the target
    runs['min_range_m'][1, 0, 1] = 0.5
    spec = TuneSpec(**{**TINY.__dict__, 'duration_s': 20.0})
    summaries = summarise(spec, base, runs, [1.0, 1.0, 1.0])
    assert [s['feasible'] for s in summaries] == [False, False, True]
    assert summaries[0]['constraints'][0] == 1.0 and summaries[1]['min_standoff_m'] == 0.5
    assert summaries[2]['min_standoff_m'] == 2.0
    runs['min_range_m'][2, 1, 1] = np.nan         # a diverged run's closest approach: -inf
    again = summarise(spec, base, runs, [1.0, 1.0, 1.0])
    assert not again[2]['feasible'] and again[2]['min_standoff_m'] == -np.inf
    trials = [{'number': i, **s} for i, s in enumerate(summaries)]
    assert pick(trials)['number'] == 2
    assert pick(trials[:2]) is None


def test_resume_after_an_interrupted_study_equals_an_uninterrupted_one(tmp_path, monkeypatch,
                                                                     whole):
    calls = {'n': 0}
    real = search_mod.Evaluator.runs

    def interrupted(self, *args, **kw):
        calls['n'] += 1
        if calls['n'] == 2:           # the second batch: asked, being simulated
            raise KeyboardInterrupt
        return real(self, *args, **kw)

    monkeypatch.setattr(search_mod.Evaluator, 'runs', interrupted)
    with pytest.raises(KeyboardInterrupt):
        _tune(tmp_path / 'cut')
    monkeypatch.setattr(search_mod.Evaluator, 'runs', real)
    assert not (tmp_path / 'cut' / 'report.json').exists()
    with pytest.raises(search_mod.UserError, match='already holds a tune'):
        _tune(tmp_path / 'cut')
    resumed = _tune(tmp_path / 'cut', resume=True)
    assert _trials(resumed) == _trials(whole)
    assert resumed['pick'] == whole['pick'] and resumed['tuned'] == whole['tuned']


@pytest.mark.parametrize('extra, named', [
    (['--tune', 'controller.etaa=0.1:1'], 'etaa'),
    (['--tune', 'controller.eta=1:0.1'], 'controller.eta'),
    (['--tune', 'controller.phi=-1:1'], 'controller.phi'),
    (['--tune', 'controller.eta=0.1:1', '--uncertain', 'plant.tau=-1:1'], 'plant.tau'),
    (['--tune', 'plant.tau=0:1'], 'plant.tau'),
    (['--tune', 'controller.eta=0.1:1', '--trials', '0'], '--trials'),
    (['--tune', 'controller.eta=0.1:1', '--max-saturation', '1.5'], '--max-saturation'),
    (['--tune', 'controller.eta=0.1:1', '--max-saturation', '-0.1'], '--max-saturation'),
    (['--tune', 'controller.eta=0.1:1', '--max-saturation', 'nan'], '--max-saturation'),
    (['--tune', 'controller.eta=0.1:1', '--sampler', 'cma'], '--sampler'),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, extra, named):
    out = tmp_path / 'out'
    argv = ['tune', '--scenario', 'paper_step', '--trials', '3', '--duration', '20',
            '--window', '5', '--out', str(out), *extra]
    assert cli.main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith('auv-servo: error:') and named in err[0], err
    assert not out.exists()


def test_params_files_load_back_as_declared_parameters(tmp_path):
    from auv_sonar_servo.range_estimator_node import PARAMS as EST_PARAMS
    from auv_sonar_servo.sliding_mode_controller_node import PARAMS as CTL_PARAMS
    base = load_scenario('paper_tau')
    tuned = apply_overrides(base, {'controller.eta': 0.7, 'controller.lambda2': 2.5,
                                   'estimator.process_noise': 3.0})
    paths = write_params_files(tuned, tmp_path / 'params', header='test')
    assert [p.name for p in paths] == [f'{CONTROLLER_NODE}.yaml', f'{ESTIMATOR_NODE}.yaml']
    declared = {CONTROLLER_NODE: {p.name: p for p in CTL_PARAMS},
                ESTIMATOR_NODE: {p.name: p for p in EST_PARAMS}}
    for path in paths:
        node = path.stem
        doc = yaml.safe_load(path.read_text())
        assert list(doc) == [f'/**/{node}']
        params = doc[f'/**/{node}']['ros__parameters']
        for name, value in params.items():
            spec = declared[node][name]      # KeyError: not a declared parameter
            assert not spec.read_only and type(value) is spec.type, (name, value)
            if spec.low is not None:
                assert spec.low <= value <= spec.high, (name, value)
    overrides = params_file_overrides(paths)
    assert overrides['controller.eta'] == 0.7 and overrides['estimator.process_noise'] == 3.0
    again = apply_overrides(base, overrides, where='--params-file')
    assert dataclasses.asdict(again.controller) == dataclasses.asdict(tuned.controller)
    assert again.estimator.process_noise == 3.0


def test_run_params_file_bad_parameter_is_one_line(tmp_path, capsys):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('sliding_mode_controller:\n  ros__parameters:\n    trigger: estimate\n')
    out = tmp_path / 'run'
    assert cli.main(['run', '--params-file', str(bad), '--out', str(out), '--no-record']) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "'trigger'" in err[0] and str(bad) in err[0], err
    assert not out.exists()
    none = tmp_path / 'none.yaml'
    none.write_text('/other_node:\n  ros__parameters:\n    x: 1\n')
    assert cli.main(['run', '--params-file', str(none), '--out', str(out)]) == 2
    assert 'no ros__parameters' in capsys.readouterr().err


def test_saturation_limit_makes_a_trial_that_saturates_infeasible(tmp_path):
    # paper_step's step drives the command to the controller's 400 rad/s limit at the start:
    # with --max-saturation 0 a trial is feasible only if it is otherwise feasible and no run
    # ever commands the limit; report.json's trials carry the worst run's fraction
    spec = dataclasses.replace(TINY, trials=3, max_saturation=0.0)
    report = _tune(tmp_path / 'sat', spec)
    trials = report['search']['history']
    made_infeasible = 0
    for t in trials:
        assert 0.0 <= t['saturation_fraction'] <= t['max_saturation_fraction'] <= 1.0
        assert len(t['constraints']) == 3
        assert t['constraints'][2] == t['max_saturation_fraction'] - 0.0
        otherwise = all(c <= 0.0 for c in t['constraints'][:2])
        assert t['feasible'] == (otherwise and t['max_saturation_fraction'] <= 0.0)
        made_infeasible += otherwise and not t['feasible']
    assert made_infeasible >= 1
    assert trials[0]['max_saturation_fraction'] > 0.0     # the defaults saturate
    assert 'max_saturation_fraction' in report['baseline']
    saved = json.loads((tmp_path / 'sat' / 'report.json').read_text())
    assert saved['search']['history'][0]['max_saturation_fraction'] == \
        trials[0]['max_saturation_fraction']
    # the same tune without the limit keeps the first two constraints and values
    free = _tune(tmp_path / 'free', dataclasses.replace(spec, max_saturation=None))
    for a, b in zip(free['search']['history'], trials):
        assert a['constraints'] == b['constraints'][:2]
        assert a['max_saturation_fraction'] == b['max_saturation_fraction']


def test_cmaes_is_told_a_penalty_for_an_infeasible_trial():
    feasible = {'objective': 3.5, 'feasible': True, 'constraints': [0.0, -0.2]}
    worse = {'objective': 0.1, 'feasible': False, 'constraints': [2.0, -0.2, 0.5]}
    slight = {'objective': 9.0, 'feasible': False, 'constraints': [0.0, 0.25]}
    tpe, cma = TINY, dataclasses.replace(TINY, sampler='cmaes')
    assert [search_value(tpe, s) for s in (feasible, worse, slight)] == [3.5, 0.1, 9.0]
    assert search_value(cma, feasible) == 3.5
    assert search_value(cma, worse) == INFEASIBLE_VALUE + 2.5
    assert search_value(cma, slight) == INFEASIBLE_VALUE + 0.25
    # the population is whole batches: CMA-ES's default for 2 fields is 4 + floor(3 ln 2) = 6
    assert [cmaes_population(dataclasses.replace(cma, batch=b)) for b in (1, 3, 4, 8)] == \
        [6, 6, 8, 8]


#: CMA-ES on the tiny problem: 5 batches of 3 (population 6): trial 0 and two random ones,
#: generation 0 over two batches, generation 1 (CMA-ES told once) over the last two.
CMA = dataclasses.replace(TINY, sampler='cmaes', trials=15, samples=2, seeds=1)


def _generations(out: Path) -> list[int]:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend
    from auv_plant_sim.tune.study import JOURNAL, STUDY_NAME
    study = optuna.load_study(study_name=STUDY_NAME, storage=JournalStorage(
        JournalFileBackend(str(out / JOURNAL))))
    return [t.system_attrs.get('cma:generation', -1) for t in study.trials]


@pytest.fixture(scope='module')
def cma_whole(tmp_path_factory) -> tuple[dict, Path]:
    """The CMA-ES tune, uninterrupted, and its folder."""
    out = tmp_path_factory.mktemp('tune') / 'cma'
    return _tune(out, CMA), out


def test_cmaes_same_seed_same_result_and_defaults_are_trial_0(tmp_path, cma_whole):
    a, out = cma_whole
    b = _tune(tmp_path / 'b', CMA)
    assert _trials(a) == _trials(b) and a['pick'] == b['pick'] and a['tuned'] == b['tuned']
    base = load_scenario('paper_step')
    assert a['search']['history'][0]['params'] == {
        'controller.eta': base.controller.eta, 'controller.lambda1': base.controller.lambda1}
    # CMA-ES asked every trial after the first batch and was told generation 0
    assert _generations(out) == [-1] * 3 + [0] * 6 + [1] * 6
    # another seed: other CMA-ES draws (generation 0's first batch)
    other = _tune(tmp_path / 'seed', dataclasses.replace(CMA, seed=4, trials=6))
    assert all(t['params'] != u['params'] for t, u in zip(other['search']['history'][3:6],
                                                          a['search']['history'][3:6]))


def test_cmaes_resume_after_an_interrupted_study_equals_an_uninterrupted_one(
        tmp_path, monkeypatch, cma_whole):
    calls = {'n': 0}
    real = search_mod.Evaluator.runs

    def interrupted(self, *args, **kw):
        calls['n'] += 1
        if calls['n'] == 4:           # generation 1's first batch: CMA-ES told, asked
            raise KeyboardInterrupt
        return real(self, *args, **kw)

    monkeypatch.setattr(search_mod.Evaluator, 'runs', interrupted)
    with pytest.raises(KeyboardInterrupt):
        _tune(tmp_path / 'cut', CMA)
    monkeypatch.setattr(search_mod.Evaluator, 'runs', real)
    resumed = _tune(tmp_path / 'cut', CMA, resume=True)
    assert _trials(resumed) == _trials(cma_whole[0])
    assert resumed['pick'] == cma_whole[0]['pick']


def test_command_line_sets_the_sampler_and_the_saturation_limit():
    from auv_plant_sim.tune.cli import spec_from_args
    argv = ['tune', '--tune', 'controller.eta=0.1:1', '--trials', '3', '--out', 'x']
    spec = spec_from_args(cli.parse_args(argv))
    assert spec.sampler == 'tpe' and spec.max_saturation is None
    spec = spec_from_args(cli.parse_args(argv + ['--sampler', 'cmaes',
                                                 '--max-saturation', '0.25']))
    assert spec.sampler == 'cmaes' and spec.max_saturation == 0.25
    assert spec.to_json()['sampler'] == 'cmaes'      # in spec.json: --resume checks it


def test_a_scenario_that_moves_the_setpoint_is_judged_as_a_single_run_is(tmp_path):
    # paper_step with its stand-off moved from 2 m to 3 m at 10 s: tune runs it (it used to be
    # refused) and each run's IAE (summed over the two segments), settling time (the second
    # segment's, from 10 s) and closest approach are those of the same run simulated alone and
    # judged by the one metrics call of auv-servo run
    from auv_plant_sim.metrics.run import scenario_metrics
    from auv_plant_sim.sim.engine import simulate

    from auv_plant_sim.scenario.files import config_dir

    doc = yaml.safe_load((config_dir() / 'scenarios' / 'paper_step.yaml').read_text())
    doc['scenario']['name'] = 'two_steps'
    doc['scenario']['events'] = [{'t': 10.0, 'setpoint_m': -3.0}]
    path = tmp_path / 'two_steps.yaml'
    path.write_text(yaml.safe_dump(doc))
    spec = dataclasses.replace(TINY, scenario=str(path), uncertain=(), samples=1,
                               held_out_samples=1, trials=1, seeds=2)
    base = search_mod.validate(spec)
    assert [e['setpoint_m'] for e in base.events] == [-3.0]
    runs = search_mod.Evaluator(base, spec).runs([[base.controller.eta, base.controller.lambda1]],
                                                 [()], [11, 12])
    iae = []
    for j, seed in enumerate((11, 12)):
        res = simulate(base, seed=seed)
        m = scenario_metrics(base, res.t, res.x, command=res.n)
        assert [s['setpoint_m'] for s in m['segments']] == [-2.0, -3.0]
        iae.append(m['iae'])
        assert runs['iae_m_s'][0, 0, j] == m['iae']
        settled = math.nan if m['settling_time_s'] is None else m['settling_time_s']
        assert runs['settling_time_s'][0, 0, j] == pytest.approx(settled, nan_ok=True)
        assert runs['min_range_m'][0, 0, j] == m['min_range_m']
        assert runs['saturation_fraction'][0, 0, j] == m['saturation_fraction']
    # the second segment counts: the IAE exceeds that of the first step alone
    one_step = base.replace(events=())
    single = simulate(one_step, seed=11)
    alone = scenario_metrics(one_step, single.t, single.x)
    assert iae[0] > alone['iae'] + 0.5


def test_a_tune_written_before_the_sampler_and_saturation_options_resumes(tmp_path):
    # 0.2's spec.json has no 'sampler' and no 'max_saturation': that tune ran TPE without a
    # saturation limit, so it resumes with those options left out, and only with them
    from auv_plant_sim.tune import study

    out = tmp_path / 'old'
    out.mkdir()
    old = TINY.to_json()
    del old['sampler'], old['max_saturation']
    (out / 'spec.json').write_text(json.dumps(old))
    (out / study.JOURNAL).write_text('')
    study._engine_ready(out, TINY, resume=True)       # no error
    for changed in (dict(sampler='cmaes'), dict(max_saturation=0.5), dict(trials=7)):
        with pytest.raises(search_mod.UserError, match='has another spec'):
            study._engine_ready(out, dataclasses.replace(TINY, **changed), resume=True)
