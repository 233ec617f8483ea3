"""``auv-servo tune``: a robust search for gains over the plant's uncertainty (pure: no rclpy).

A *trial* is one candidate value of each ``--tune`` field (a controller or estimator node
parameter). It runs on every plant *sample* (one uniform draw of each ``--uncertain`` plant or
sonar field; the nominal plant without them) times every noise seed, as points of the sweep's
chunks (:func:`auv_plant_sim.sweep.chunk.run_chunk`: batch shape ``(seeds, points)``, the
compiled engine; several trials share a batch), with the sweep's metrics and stability
verdict. Its *objective* is the mean over those runs of a weighted sum of ``iae`` (IAE [m s]),
``settling`` (settling time [s], the run's duration when it never settles) and ``chatter``
(late propeller std [rad/s]).

A trial is *feasible* when every run is ``stable`` (the verdict over the last three windows;
undetermined counts as not stable), the closest approach to the target of every run is at
least the controller's ``min_standoff`` and, with the limits, every run's late propeller std
and its time in saturation (the run metric ``saturation_fraction``: the fraction [0, 1] of its
control ticks whose command is at the controller's ``max_propeller_speed``) are within them.
The closest approach [m] is the run metric ``min_range_m``, the smallest true range over the
run (:func:`~auv_plant_sim.metrics.step.min_range`; a diverged run's NaN counts as -inf).
A scenario whose events move the setpoint is judged as the sweep judges it: IAE summed over
its setpoint segments, the last segment's settling time from its start, the closest approach
over the whole run. The *pick* is the feasible trial of least objective.

The search is Optuna's TPE sampler with the constraints above (``constraints_func``), or its
CMA-ES sampler (``--sampler cmaes``), which takes no constraints: it is told an infeasible
trial's :func:`search_value` instead of its objective (:data:`INFEASIBLE_VALUE` plus the sum of
its constraint violations), so an infeasible trial ranks behind every feasible one and the less
violating first; its population is the smallest multiple of ``--batch`` that is at least
CMA-ES's default ``4 + floor(3 ln d)`` for ``d`` tuned fields (:func:`cmaes_population`), so a
generation is whole batches. Trial 0 is the scenario's own values (``enqueue_trial``). Each
trial's sampler is seeded from ``--seed`` and the trial number and the study (with CMA-ES's
state) lives in a journal file, so the same seed gives the same trials and a resumed study the
same as one never interrupted: trials asked but not told when the tune stopped are evaluated
again with their stored values.

Held-out check: the defaults and the pick re-run on fresh plant draws (another random stream)
and fresh seeds (after the search's), judged as in the search.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from auv_msgs_util.errors import UserError
from auv_plant_sim.metrics.schema import LATE_WINDOW_S
from auv_plant_sim.scenario.model import Scenario, load_scenario
from auv_plant_sim.scenario.overrides import apply_overrides, check_name
from auv_plant_sim.sweep.engines import DaskEngine, PoolEngine
from auv_plant_sim.sweep.plan import default_chunk_runs, plan_chunks
from auv_plant_sim.sweep.chunk import run_chunk
from auv_plant_sim.sweep.verdict import VERDICT_WINDOWS
from auv_plant_sim.tune.args import INFEASIBLE_VALUE, SAMPLERS
from auv_plant_sim.tune.params import CONTROLLER_NODE, ESTIMATOR_NODE, NODE_FIELDS

__all__ = ['INFEASIBLE_VALUE', 'OBJECTIVE_TERMS', 'SAMPLERS', 'TUNE_SECTIONS',
           'UNCERTAIN_SECTIONS', 'Evaluator', 'TuneSpec', 'closest_approach',
           'cmaes_population', 'draw_samples', 'parse_objective', 'parse_range',
           'search_value', 'summarise', 'validate']

#: Objective term -> the per-run metric it averages (the run-metrics schema's names).
OBJECTIVE_TERMS = {'iae': 'iae_m_s', 'settling': 'settling_time_s',
                   'chatter': 'late_propeller_std_rad_s'}
#: Sections of the decision variables (node parameters) and of the uncertain fields.
TUNE_SECTIONS = ('controller', 'estimator')
UNCERTAIN_SECTIONS = ('plant', 'sonar')
#: Per-run columns a trial's summary reads.
RUN_COLUMNS = ('stable', 'verdict', 'iae_m_s', 'settling_time_s', 'late_propeller_std_rad_s',
               'min_range_m', 'saturation_fraction')



@dataclass(frozen=True)
class TuneSpec:
    """A tune (the command line, validated; stored in ``spec.json``)."""

    scenario: str
    tune: tuple[tuple[str, float, float, bool], ...]
    uncertain: tuple[tuple[str, float, float], ...] = ()
    objective: str = 'iae'
    trials: int = 1
    seeds: int = 1
    samples: int = 1
    duration_s: float = 120.0
    window_s: float = LATE_WINDOW_S
    max_propeller_std: float | None = None
    max_saturation: float | None = None
    sampler: str = 'tpe'
    seed: int = 0
    batch: int = 8
    held_out_samples: int = 1
    held_out_seeds: int = 1

    def to_json(self) -> dict[str, Any]:
        """JSON-ready form (lists for tuples)."""
        d = dataclasses.asdict(self)
        d['tune'] = [list(t) for t in self.tune]
        d['uncertain'] = [list(u) for u in self.uncertain]
        return d

    @property
    def tune_names(self) -> list[str]:
        """The decision variables' names."""
        return [t[0] for t in self.tune]

    @property
    def uncertain_names(self) -> list[str]:
        """The uncertain fields' names."""
        return [u[0] for u in self.uncertain]


def parse_range(text: str, option: str, allow_log: bool) -> tuple[str, float, float, bool]:
    """``SECTION.FIELD=LOW:HIGH[:log]`` -> (name, low, high, log) (checked name)."""
    name, eq, raw = text.partition('=')
    name = name.strip()
    if not eq or not raw.strip():
        raise UserError(f'{option} {text!r} is not allowed: must be SECTION.FIELD=LOW:HIGH'
                        + ('[:log]' if allow_log else ''))
    check_name(name, option)
    parts = raw.strip().split(':')
    log = allow_log and len(parts) == 3 and parts[2].strip() == 'log'
    try:
        lo, hi = (float(p) for p in parts[:2]) if len(parts) == 2 or log else (math.nan,) * 2
    except ValueError:
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise UserError(f'{option} {name}={raw.strip()!r} is not allowed: must be LOW:HIGH'
                        + ('[:log]' if allow_log else '') + ' with finite numbers')
    if not lo < hi:
        raise UserError(f'{option} {name}={raw.strip()!r} is not allowed: LOW must be < HIGH')
    if log and lo <= 0.0:
        raise UserError(f'{option} {name}={raw.strip()!r} is not allowed: a log range needs '
                        'LOW > 0')
    return name, lo, hi, log


def parse_objective(text: str) -> dict[str, float]:
    """``'iae+0.01*chatter'`` -> ``{'iae': 1.0, 'chatter': 0.01}`` (weights >= 0)."""
    terms: dict[str, float] = {}
    for part in text.replace(' ', '').split('+'):
        m = re.fullmatch(r'(?:([0-9.]+(?:e[-+]?\d+)?)\*)?([a-z]+)', part)
        if m is None or m.group(2) not in OBJECTIVE_TERMS or m.group(2) in terms:
            raise UserError(f'--objective {text!r} is not allowed: a sum of [WEIGHT*]TERM, each '
                            'TERM once, TERM one of ' + ', '.join(OBJECTIVE_TERMS))
        try:
            weight = float(m.group(1)) if m.group(1) else 1.0
        except ValueError:
            raise UserError(f'--objective {text!r}: weight {m.group(1)!r} is not a number'
                            ) from None
        terms[m.group(2)] = weight
    return terms


def _node_parameter(name: str) -> bool:
    section, fld = name.split('.', 1)
    node = CONTROLLER_NODE if section == 'controller' else ESTIMATOR_NODE
    return NODE_FIELDS[node].get(fld) == name


def validate(spec: TuneSpec) -> Scenario:
    """Check ``spec`` (one-line :class:`UserError` naming what is wrong) and return the base
    scenario (with the duration)."""
    for option, value in (('--trials', spec.trials), ('--seeds', spec.seeds),
                          ('--samples', spec.samples), ('--batch', spec.batch),
                          ('--held-out-samples', spec.held_out_samples),
                          ('--held-out-seeds', spec.held_out_seeds)):
        if not (isinstance(value, int) and value >= 1):
            raise UserError(f'{option} = {value} is not allowed: must be an integer >= 1')
    for option, v in (('--duration', spec.duration_s), ('--window', spec.window_s)):
        if not (math.isfinite(v) and v > 0):
            raise UserError(f'{option} = {v} is not allowed: must be > 0 (s)')
    if spec.max_propeller_std is not None and not (math.isfinite(spec.max_propeller_std)
                                                   and spec.max_propeller_std > 0):
        raise UserError(f'--max-propeller-std = {spec.max_propeller_std} is not allowed: '
                        'must be > 0 (rad/s)')
    if spec.max_saturation is not None and not 0.0 <= spec.max_saturation <= 1.0:
        raise UserError(f'--max-saturation = {spec.max_saturation} is not allowed: must be a '
                        'fraction of the control ticks in [0, 1]')
    if spec.sampler not in SAMPLERS:
        raise UserError(f'--sampler {spec.sampler!r} is not allowed: must be one of '
                        + ', '.join(SAMPLERS))
    if not spec.tune:
        raise UserError('nothing to tune: give at least one --tune SECTION.FIELD=LOW:HIGH')
    if not spec.uncertain and (spec.samples != 1 or spec.held_out_samples != 1):
        raise UserError('--samples and --held-out-samples are not allowed without --uncertain '
                        '(the nominal plant is one sample)')
    parse_objective(spec.objective)
    names = spec.tune_names + spec.uncertain_names
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(f'{dup[0]} is given twice: each field in one --tune or --uncertain only')
    base = load_scenario(spec.scenario).replace(duration_s=float(spec.duration_s))
    if VERDICT_WINDOWS * spec.window_s > base.duration_s + 1e-9:
        raise UserError(f'--window = {spec.window_s} is not allowed: the verdict needs '
                        f'{VERDICT_WINDOWS} windows within --duration {base.duration_s} s')
    for option, items, sections in (('--tune', spec.tune, TUNE_SECTIONS),
                                    ('--uncertain', spec.uncertain, UNCERTAIN_SECTIONS)):
        for item in items:
            name, lo, hi = item[0], item[1], item[2]
            section = name.split('.', 1)[0]
            if section not in sections:
                raise UserError(f'{option} {name!r} is not allowed: {option} takes fields of '
                                + ' and '.join(sections))
            if option == '--tune' and not _node_parameter(name):
                raise UserError(f'--tune {name!r} is not allowed: it is not a parameter of the '
                                f'{CONTROLLER_NODE} or {ESTIMATOR_NODE} node')
            if section == 'estimator' and base.estimator is None:
                raise UserError(f'{option} {name!r} is not allowed: scenario {base.name!r} feeds '
                                'perfect state (no estimator)')
            current = getattr(getattr(base, section), name.split('.', 1)[1])
            if isinstance(current, (bool, str)) or not isinstance(current, (int, float)):
                raise UserError(f'{option} {name!r} is not allowed: it is not a number '
                                f'(the scenario has {current!r})')
            for end in (lo, hi):
                apply_overrides(base, {name: int(end) if isinstance(current, int) else end},
                                where=option)
            if option == '--tune' and not lo <= float(current) <= hi:
                raise UserError(f'--tune {name}={lo:g}:{hi:g} is not allowed: it must hold the '
                                f"scenario's value {current:g} (the defaults are trial 0)")
    return base


def draw_samples(spec: TuneSpec, count: int, stream: int) -> list[tuple[float, ...]]:
    """``count`` uniform draws of the uncertain fields (``[()]`` without them) from the random
    stream ``(spec.seed, stream)``: 0 for the search, 1 for the held-out check."""
    if not spec.uncertain:
        return [()]
    rng = np.random.default_rng([spec.seed, stream])
    lo = [u[1] for u in spec.uncertain]
    hi = [u[2] for u in spec.uncertain]
    return [tuple(float(v) for v in row) for row in rng.uniform(lo, hi, (count, len(lo)))]


def closest_approach(min_range_m: np.ndarray) -> np.ndarray:
    """Closest range to the target [m] of runs from their ``min_range_m`` column (the rule
    :func:`~auv_plant_sim.metrics.step.min_range`), a NaN (a diverged run) as -inf."""
    closest = np.asarray(min_range_m, dtype=float)
    return np.where(np.isnan(closest), -math.inf, closest)


@dataclass(frozen=True)
class _PlanSpec:
    # what plan_chunks reads of a sweep spec
    fields: list[str]
    seeds: int


class Evaluator:
    """Runs candidates over plant samples x seeds through the sweep's chunk function on an
    engine: in this process, ``jobs`` local processes or a Dask cluster."""

    def __init__(self, base: Scenario, spec: TuneSpec, *, workers: int | None = None,
                 scheduler: str | None = None, jobs: int = 1) -> None:
        self.base, self.spec = base, spec
        self.dask: DaskEngine | None = None
        self.pool: PoolEngine | None = None
        self.parallel = max(1, jobs)
        if workers is not None or scheduler:
            self.dask = DaskEngine(workers, scheduler)
            self.parallel = max(1, self.dask.workers)
        elif jobs > 1:
            self.pool = PoolEngine(jobs)
        self.kind = ('dask' if scheduler else 'dask-local') if self.dask else \
            'in-process'

    def close(self) -> None:
        """Close the engine's processes."""
        if self.dask is not None:
            self.dask.close()
            self.dask = None
        if self.pool is not None:
            self.pool.close()
            self.pool = None

    def runs(self, candidates: Sequence[Sequence[float]], samples: Sequence[tuple[float, ...]],
             seeds: Sequence[int],
             report: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
        """Per-run columns of every candidate (values of ``spec.tune_names``) on every sample
        and seed: arrays of shape ``(candidates, samples, seeds)`` of :data:`RUN_COLUMNS`
        (``verdict`` as the names). ``report(runs)`` counts runs as chunks finish."""
        spec = self.spec
        fields = spec.tune_names + spec.uncertain_names
        ints = [isinstance(getattr(getattr(self.base, n.split('.')[0]), n.split('.')[1]), int)
                for n in spec.tune_names]
        rows = [tuple(int(round(v)) if i else float(v) for v, i in zip(c, ints)) + tuple(s)
                for c in candidates for s in samples]
        n_seeds = len(seeds)
        plan_spec = _PlanSpec(fields, n_seeds)
        max_runs = default_chunk_runs(self.base, len(rows) * n_seeds)
        chunks = plan_chunks(plan_spec, rows, max_runs, self.parallel)
        tasks = [(c, (self.base, fields, [rows[p] for p in c.points], list(c.points),
                      [int(seeds[j]) for j in c.seed_indices], list(c.seed_indices), n_seeds,
                      spec.window_s)) for c in sorted(chunks, key=lambda c: -c.runs)]
        results: Iterable[tuple[Any, Any]]
        if self.dask is not None:
            results = self.dask.map(run_chunk, tasks)
        elif self.pool is not None and len(tasks) > 1:
            results = self.pool.map(run_chunk, tasks)
        else:
            results = ((c, run_chunk(*args)) for c, args in tasks)
        shape = (len(candidates), len(samples), n_seeds)
        out = {k: np.empty(shape, dtype=object if k == 'verdict' else
                           bool if k == 'stable' else float) for k in RUN_COLUMNS}
        for chunk, cols in results:
            for i, run_id in enumerate(cols['run_id']):
                point, seed_index = divmod(int(run_id), n_seeds)
                where = (point // len(samples), point % len(samples), seed_index)
                for k in RUN_COLUMNS:
                    out[k][where] = cols[k][i]
            if report is not None:
                report(chunk.runs)
        return out


def summarise(spec: TuneSpec, base: Scenario, runs: dict[str, np.ndarray],
              controller_min_standoff: Sequence[float]) -> list[dict[str, Any]]:
    """Per candidate (first axis of ``runs``), its objective, constraints and mean metrics.

    ``constraints`` are Optuna's (feasible when all are <= 0): runs not stable, metres inside
    ``min_standoff`` at the closest approach and, with ``spec.max_propeller_std``, rad/s above
    it at the worst run, and with ``spec.max_saturation``, the worst run's
    ``saturation_fraction`` above it (``max_saturation_fraction``; ``saturation_fraction`` is
    the mean over the runs).
    """
    weights = parse_objective(spec.objective)
    out = []
    for c in range(runs['stable'].shape[0]):
        stable = runs['stable'][c].astype(bool)
        values = {}
        for term, metric in OBJECTIVE_TERMS.items():
            v = np.asarray(runs[metric][c], dtype=float)
            if term == 'settling':
                v = np.where(np.isnan(v), spec.duration_s, v)
            v = np.where(np.isfinite(v), v, math.inf)
            values[metric] = float(np.mean(v))
        objective = float(sum(w * values[OBJECTIVE_TERMS[t]] for t, w in weights.items()))
        if math.isnan(objective):
            objective = math.inf
        closest = closest_approach(runs['min_range_m'][c])
        settled = np.isfinite(np.asarray(runs['settling_time_s'][c], dtype=float))
        chatter = np.asarray(runs['late_propeller_std_rad_s'][c], dtype=float)
        worst_chatter = float(np.max(np.where(np.isfinite(chatter), chatter, math.inf)))
        saturation = np.asarray(runs['saturation_fraction'][c], dtype=float)
        saturation = np.where(np.isnan(saturation), math.inf, saturation)
        worst_saturation = float(np.max(saturation))
        constraints = [float(np.count_nonzero(~stable)),
                       float(controller_min_standoff[c] - np.min(closest))]
        if spec.max_propeller_std is not None:
            constraints.append(worst_chatter - spec.max_propeller_std)
        if spec.max_saturation is not None:
            constraints.append(worst_saturation - spec.max_saturation)
        verdicts = runs['verdict'][c].reshape(-1).tolist()
        out.append({
            'objective': objective,
            'feasible': all(v <= 0.0 for v in constraints),
            'constraints': constraints,
            'runs': int(stable.size),
            'fraction_stable': float(np.mean(stable)),
            'fraction_unstable': float(np.mean([v == 'unstable' for v in verdicts])),
            'fraction_undetermined': float(np.mean([v == 'undetermined' for v in verdicts])),
            'fraction_settled': float(np.mean(settled)),
            'iae_m_s': values['iae_m_s'],
            'settling_time_s': values['settling_time_s'],
            'late_propeller_std_rad_s': values['late_propeller_std_rad_s'],
            'max_late_propeller_std_rad_s': worst_chatter,
            'saturation_fraction': float(np.mean(saturation)),
            'max_saturation_fraction': worst_saturation,
            'min_standoff_m': float(np.min(closest)),
        })
    return out


def search_value(spec: TuneSpec, summary: dict[str, Any]) -> float:
    """The value the sampler is told for a trial of :func:`summarise`: its objective; with
    ``--sampler cmaes`` (no constraints), an infeasible trial's :data:`INFEASIBLE_VALUE` plus
    the sum of its positive ``constraints`` instead."""
    if spec.sampler != 'cmaes' or summary['feasible']:
        return float(summary['objective'])
    return INFEASIBLE_VALUE + float(sum(max(c, 0.0) for c in summary['constraints']))


def cmaes_population(spec: TuneSpec) -> int:
    """CMA-ES's population with ``--sampler cmaes``: the smallest multiple of ``spec.batch``
    at least its default ``4 + floor(3 ln d)`` (``d`` tuned fields), so a generation is whole
    batches and every trial asked is in its update."""
    default = 4 + math.floor(3 * math.log(len(spec.tune)))
    return spec.batch * math.ceil(default / spec.batch)
