"""The Optuna study of ``auv-servo tune``, its held-out check and its outputs (the rules are
in :mod:`auv_plant_sim.tune.search`; rclpy only for the node-graph check)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Callable

from auv_msgs_util.errors import UserError
from auv_msgs_util.stop_signals import StopSignals, Terminated
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.scenario.overrides import apply_overrides
from auv_plant_sim.tune.params import write_params_files
from auv_plant_sim.tune.search import (Evaluator, TuneSpec, cmaes_population, draw_samples,
                                       search_value, summarise, validate)

__all__ = ['JOURNAL', 'STUDY_NAME', 'candidate_scenario', 'graph_check', 'run_tune',
           'trial_seed']

#: The study's journal in the output folder (what ``--resume`` continues) and its name.
JOURNAL = 'study.journal'
STUDY_NAME = 'auv-servo-tune'
#: Simulated seconds of the pick's run through the node graph.
GRAPH_CHECK_S = 30.0


def trial_seed(seed: int, number: int) -> int:
    """The sampler seed of trial ``number`` of a tune with ``--seed`` ``seed``."""
    return (int(seed) * 1_000_003 + int(number)) % 2 ** 32


def strict(doc: Any) -> Any:
    """``doc`` with non-finite floats as None (strict JSON)."""
    if isinstance(doc, dict):
        return {k: strict(v) for k, v in doc.items()}
    if isinstance(doc, (list, tuple)):
        return [strict(v) for v in doc]
    if isinstance(doc, float) and not math.isfinite(doc):
        return None
    return doc


def _write_json(path: Path, doc: Any) -> None:
    tmp = path.with_name(f'.{path.name}.tmp')
    tmp.write_text(json.dumps(strict(doc), indent=2, allow_nan=False) + '\n')
    os.replace(tmp, path)


def candidate_scenario(base: Scenario, spec: TuneSpec, params: dict[str, Any]) -> Scenario:
    """``base`` with a trial's values of the tuned fields."""
    return apply_overrides(base, {n: params[n] for n in spec.tune_names}, where='--tune')


def _constraints(trial: Any) -> list[float]:
    return list(trial.user_attrs['summary']['constraints'])


def _sampler(spec: TuneSpec, number: int) -> Any:
    """The sampler that asks trial ``number``: seeded from ``--seed`` and the number (both
    samplers keep their state in the study, so a fresh one per trial continues it)."""
    import optuna
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')     # constant_liar / constraints_func: experimental
        if spec.sampler == 'cmaes':         # no constraints: told search_value
            import cmaes  # noqa: F401  (CmaEsSampler's backend; an ImportError here names it)
            return optuna.samplers.CmaEsSampler(seed=trial_seed(spec.seed, number),
                                                popsize=cmaes_population(spec),
                                                warn_independent_sampling=False)
        return optuna.samplers.TPESampler(seed=trial_seed(spec.seed, number),
                                          constraints_func=_constraints, constant_liar=True)


def _open_study(out: Path, resume: bool) -> Any:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    path = str(out / JOURNAL)
    if resume:   # the tune is this folder's only writer: a lock left by a kill is stale
        Path(path + '.lock').unlink(missing_ok=True)
    storage = JournalStorage(JournalFileBackend(path, lock_obj=JournalFileOpenLock(path)))
    return optuna.create_study(study_name=STUDY_NAME, storage=storage, direction='minimize',
                               load_if_exists=True)


def _suggest(trial: Any, spec: TuneSpec, base: Scenario) -> dict[str, Any]:
    params: dict[str, Any] = {}
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        for name, lo, hi, log in spec.tune:
            section, fld = name.split('.', 1)
            if isinstance(getattr(getattr(base, section), fld), int):
                params[name] = trial.suggest_int(name, int(math.ceil(lo)), int(hi), log=log)
            else:
                params[name] = trial.suggest_float(name, lo, hi, log=log)
    return params


def _min_standoffs(base: Scenario, spec: TuneSpec, params: list[dict[str, Any]]) -> list[float]:
    return [float(params_i.get('controller.min_standoff', base.controller.min_standoff))
            for params_i in params]


def defaults_of(base: Scenario, spec: TuneSpec) -> dict[str, Any]:
    """The scenario's values of the tuned fields (trial 0)."""
    return {n: getattr(getattr(base, n.split('.')[0]), n.split('.', 1)[1])
            for n in spec.tune_names}


def _stop(stop: StopSignals) -> None:
    # a signal that arrived while the trials were told: stop now (the study is consistent)
    if stop.signum == signal.SIGTERM:
        raise Terminated()
    if stop.requested:
        raise KeyboardInterrupt()


def search(study: Any, spec: TuneSpec, base: Scenario, evaluator: Evaluator,
           progress: bool = False) -> None:
    """Run the study until ``spec.trials`` trials are complete: batches of ``spec.batch``
    trials (first any asked but not told, from an interrupted tune) each simulated in one
    evaluation; each batch is told with signals deferred, so an interrupt leaves the journal
    whole (trials being simulated stay asked, and are simulated again on ``--resume``)."""
    from optuna.trial import Trial, TrialState
    if not study.trials:
        study.enqueue_trial(defaults_of(base, spec))
    samples = draw_samples(spec, spec.samples, 0)
    seeds = [base.seed + j for j in range(spec.seeds)]

    def complete() -> int:
        return sum(t.state == TrialState.COMPLETE for t in study.get_trials(deepcopy=False))

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=spec.trials, initial=complete(), unit='trial', desc='tune',
                   file=sys.stderr, dynamic_ncols=True)
    try:
        while complete() < spec.trials:
            trials = study.get_trials(deepcopy=False)
            batch = [(t._trial_id, t.number, dict(t.params)) for t in trials
                     if t.state == TrialState.RUNNING]
            asked = sum(t.state != TrialState.WAITING for t in trials)
            while len(batch) < spec.batch and asked < spec.trials:
                study.sampler = _sampler(spec, asked)
                trial = study.ask()
                batch.append((trial._trial_id, trial.number, _suggest(trial, spec, base)))
                asked += 1
            params = [p for _, _, p in batch]
            runs = evaluator.runs([[p[n] for n in spec.tune_names] for p in params], samples,
                                  seeds)
            summaries = summarise(spec, base, runs, _min_standoffs(base, spec, params))
            with StopSignals() as stop:
                for (trial_id, number, _), summary in zip(batch, summaries):
                    Trial(study, trial_id).set_user_attr('summary', summary)
                    study.tell(number, search_value(spec, summary))
            if bar is not None:
                bar.update(len(batch))
            _stop(stop)
    finally:
        if bar is not None:
            bar.close()


def history(study: Any) -> list[dict[str, Any]]:
    """Every complete trial: number, values of the tuned fields and its summary."""
    from optuna.trial import TrialState
    return [{'number': t.number, 'params': dict(t.params), **t.user_attrs['summary']}
            for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]


def pick(trials: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The feasible trial of least objective (the lower number on a tie), or None."""
    feasible = [t for t in trials if t['feasible']]
    return min(feasible, key=lambda t: (t['objective'], t['number'])) if feasible else None


def graph_check(scenario: Scenario, duration_s: float) -> dict[str, Any]:
    """One run of ``scenario`` through the node graph (sim time, a private ROS domain, no
    bag): the metrics ``auv-servo run`` reports."""
    from auv_plant_sim.graph.cli import select_domain
    from auv_plant_sim.graph.run import run_scenario
    domain, lease, _ = select_domain(False, None)
    try:
        result = run_scenario(scenario, duration_s=duration_s, domain_id=domain)
    finally:
        if lease is not None:
            lease.release()
    m = result.metrics
    keys = ('duration_s', 'final_error_m', 'overshoot_m', 'settling_time_s', 'iae_m_s',
            'late_propeller_std_rad_s', 'failsafe_cycles', 'seed')
    return {k: m.get(k) for k in keys} | {'scenario': scenario.name}


def _saved_spec(path: Path, spec: TuneSpec) -> Any:
    """The spec stored in ``path``; a field it lacks (written by a version before the field)
    is taken at the default, which is what that version ran, so its tune resumes with the
    option left out."""
    saved = json.loads(path.read_text())
    if isinstance(saved, dict):
        for f in dataclasses.fields(TuneSpec):
            if f.name not in saved and f.default is not dataclasses.MISSING:
                saved[f.name] = json.loads(json.dumps(f.default))
    return saved


def _engine_ready(out: Path, spec: TuneSpec, resume: bool) -> None:
    spec_path = out / 'spec.json'
    if resume:
        if not spec_path.is_file() or not (out / JOURNAL).is_file():
            raise UserError(f'--resume: {out} holds no tune (no spec.json and {JOURNAL})')
        if _saved_spec(spec_path, spec) != json.loads(json.dumps(spec.to_json())):
            raise UserError(f'--resume: the tune in {out} has another spec; give the same '
                            'options or another --out')
    elif spec_path.exists() or (out / JOURNAL).exists():
        raise UserError(f'--out {out} already holds a tune: add --resume to continue it or '
                        'choose another directory')


def run_tune(spec: TuneSpec, out: Path, *, resume: bool = False, workers: int | None = None,
             scheduler: str | None = None, jobs: int = 1, progress: bool = False,
             graph: bool = True, graph_duration_s: float = GRAPH_CHECK_S,
             plots: bool = True, on_start: Callable[[], None] | None = None
             ) -> dict[str, Any]:
    """Run (or continue) a tune into ``out`` and return its report (``report.json``).

    Nothing is written before ``spec`` and the engine are checked. ``on_start()``, if given,
    is called once the study exists (from then on the folder is resumable).
    """
    base = validate(spec)
    if not isinstance(jobs, int) or jobs < 0:
        raise UserError(f'--jobs = {jobs} is not allowed: must be an integer >= 0 '
                        '(0: one per core)')
    jobs = jobs or (os.cpu_count() or 1)
    if jobs > 1 and (workers is not None or scheduler):
        raise UserError('--jobs is not allowed with --workers or --scheduler')
    if workers is not None and workers < 1:
        raise UserError(f'--workers = {workers} is not allowed: must be >= 1')
    _engine_ready(out, spec, resume)
    wall0 = time.perf_counter()
    evaluator = Evaluator(base, spec, workers=workers, scheduler=scheduler, jobs=jobs)
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not resume:
            _write_json(out / 'spec.json', spec.to_json())
        study = _open_study(out, resume)
        if on_start is not None:
            on_start()
        search(study, spec, base, evaluator, progress=progress)
        search_s = time.perf_counter() - wall0
        trials = history(study)
        best = pick(trials)
        defaults = trials[0]['params'] if trials else defaults_of(base, spec)
        held_samples = draw_samples(spec, spec.held_out_samples, 1)
        held_seeds = [base.seed + spec.seeds + j for j in range(spec.held_out_seeds)]
        judged = [defaults] + ([best['params']] if best is not None else [])
        held_runs = evaluator.runs([[p[n] for n in spec.tune_names] for p in judged],
                                   held_samples, held_seeds)
        held = summarise(spec, base, held_runs, _min_standoffs(base, spec, judged))
    finally:
        evaluator.close()
    report: dict[str, Any] = {
        'scenario': base.name, 'spec': spec.to_json(), 'objective': spec.objective,
        'engine': evaluator.kind,
        'defaults': defaults, 'pick': None if best is None else best['params'],
        'pick_trial': None if best is None else best['number'],
        'baseline': held[0], 'tuned': held[1] if best is not None else None,
        'held_out': {'samples': len(held_samples), 'seeds': len(held_seeds),
                     'seed_values': held_seeds, 'runs': len(held_samples) * len(held_seeds),
                     'duration_s': base.duration_s, 'sample_stream': [spec.seed, 1],
                     'values': [list(s) for s in held_samples]},
        'search': {'trials': len(trials), 'samples': spec.samples, 'seeds': spec.seeds,
                   'seed_values': [base.seed + j for j in range(spec.seeds)],
                   'duration_s': base.duration_s, 'sample_stream': [spec.seed, 0],
                   'wall_time_s': search_s, 'feasible_trials': sum(t['feasible'] for t in trials),
                   'history': trials},
        'graph_check': None, 'files': ['report.json'],
    }
    if best is not None:
        tuned = candidate_scenario(base, spec, best['params'])
        header = (f'auv-servo tune: scenario {base.name}, trial {best["number"]} of '
                  f'{len(trials)}, objective {spec.objective}\n'
                  + ', '.join(f'{n} = {v:g}' for n, v in best['params'].items()))
        paths = write_params_files(tuned, out / 'params', header=header)
        report['files'] += [str(p.relative_to(out)) for p in paths]
        if graph:
            report['graph_check'] = graph_check(tuned.replace(duration_s=min(
                graph_duration_s, base.duration_s)), min(graph_duration_s, base.duration_s))
    if plots:
        from auv_plant_sim.tune.plots import plot_pareto, plot_robustness
        report['files'].append(plot_pareto(trials, best, out / 'pareto.png'))
        report['files'].append(plot_robustness(spec, held_samples, held_runs,
                                               out / 'robustness.png'))
    report['wall_time_s'] = time.perf_counter() - wall0
    _write_json(out / 'report.json', report)
    return report
