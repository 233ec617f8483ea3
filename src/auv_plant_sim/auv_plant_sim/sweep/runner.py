"""``auv-servo sweep``: Monte-Carlo stability and performance maps over scenario parameters.

A sweep runs every *point* (one value of each ``--grid`` field, times ``--samples`` uniform
draws of the ``--random`` fields) with ``--seeds`` noise seeds: run ``(point p, seed j)`` is
:func:`auv_plant_sim.sim.engine.simulate` of the scenario with the point's overrides and
seed ``scenario.seed + j``. Runs are computed in vectorised *chunks* (batch shape
``(seeds, points)``): each row has its own sonar generator (:class:`~auv_plant_sim.plant.sonar.
RowStreams`, the same draws as a single run with that seed, shared by the row's points as
common random numbers) and each column its own ``plant`` / ``controller`` values and estimator
``process_noise`` / ``measurement_noise`` / ``gate_threshold``, so a run's numbers do not depend
on the chunk, the engine or the worker count. Points that differ in any other field (sonar, the
other estimator fields, scenario) go to separate chunks.

Per run: final error, overshoot, settling time and IAE per setpoint segment as ``auv-servo run``
reports them (:func:`~auv_plant_sim.metrics.run.scenario_metrics`: the largest overshoot, the
summed IAE, the last segment's settling time from its start, in the band of
:func:`~auv_plant_sim.metrics.step.settling_band`: the larger of 2 % of the step and 2 sigma of the
sonar noise), peak-to-peak position and propeller std over the late window (the last
``--window`` s), the propeller's total variation, the estimate's RMS and largest error against
truth over the samples it exists (``estimate_rmse_m``, ``estimate_max_abs_error_m``), the closest
true approach to the target (``min_range_m``: the smallest true range), failsafe time
(control periods with the failsafe's zero command), the time in saturation
(``saturation_fraction``: the fraction of the control ticks whose command is at the
controller's ``max_propeller_speed``), and two verdicts:

* ``settled``: the error stays inside that settling band from some time to the end;
* ``stable`` (independent of where in a cycle the run stops): the peak-to-peak position
  ``A_1, A_2, A_3`` over the last three windows of ``--window`` s is finite and either
  ``A_3 <= 10 %`` of the step (what sonar noise leaves is about 5 %) or the envelope shrinks
  steadily: ``A_1 > A_2 > A_3`` and ``A_3 <= 0.9 A_1``. A window of at least one
  oscillation period makes each ``A_i`` independent of the phase; a sustained or growing
  limit cycle larger than the floor is unstable. The windows should lie after the step's
  transient (e.g. 10 s windows in runs of 60 s or more).

The columns are the sweep's names of the run-metrics schema (:mod:`auv_plant_sim.metrics.schema`).
Per point: mean and sd (over seeds, ``ddof=1``) of every metric, settling time averaged over the
runs that settle, and the fractions of seeds that settle and stay stable.

Output in ``--out DIR``: ``runs.parquet`` and ``points.parquet`` (pyarrow; pandas, polars and
DuckDB read them), ``summary.json`` (spec, engine, wall time, ``vehicle_steps_per_s``), heat maps
for 2-D grids (stable/unstable boundary drawn at a stable fraction of 0.5) or line plots with
+-1 sd bands for 1-D grids, and ``chunks/`` holding one Parquet file per finished chunk, written
atomically, which ``--resume`` keeps and only the missing chunks are computed, and
``plan.json``: the chunk plan (:mod:`auv_plant_sim.sweep.plan`: with more runs than one chunk,
a multiple of the engine's processes, so none idles at the end; a resume keeps it).

Engines: in-process (default, chunks in this process; ``--jobs N`` runs them on N local
processes), or a Dask distributed cluster:
``--workers N`` starts a ``LocalCluster`` of N single-threaded worker processes on loopback,
``--scheduler tcp://HOST:PORT`` connects to a running one (its workers need this package)
(:mod:`auv_plant_sim.sweep.engines`). The progress bar counts runs as chunks simulate.
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from auv_msgs_util.errors import UserError
from auv_plant_sim.metrics.schema import LATE_WINDOW_S
from auv_plant_sim.metrics.step import SETTLING_RULE
from auv_plant_sim.scenario.model import Scenario, load_scenario
from auv_plant_sim.sim.cache import compile_note
from auv_plant_sim.sim.engine import engine_for
from auv_plant_sim.sim.support import unsupported as unsupported_features
from auv_plant_sim.scenario.overrides import apply_overrides
from auv_plant_sim.sweep.verdict import (UNDETERMINED, UNSTABLE, VERDICT_NAMES,
                                         VERDICT_WINDOWS, describe_rule)
from auv_plant_sim.sweep.engines import (ChunkProgress, DaskEngine, PoolEngine, pool_context,
                                         task_report)
from auv_plant_sim.sweep.chunk import METRIC_HISTORIES, chunk_scenario, run_chunk
from auv_plant_sim.sweep.plan import Chunk, default_chunk_runs, plan_chunks
from auv_plant_sim.sweep.plots import import_pyplot, plottable
from auv_plant_sim.sweep.tables import (BOOL_METRICS, FLOAT_METRICS, VERDICT_METRICS,
                                        arrow_table, points_table, write_atomic)



@dataclass(frozen=True)
class SweepSpec:
    """What to sweep (the command line, validated; stored in ``summary.json``)."""

    scenario: str
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    random: tuple[tuple[str, float, float], ...] = ()
    samples: int = 0
    seeds: int = 1
    duration_s: float | None = None
    window_s: float = LATE_WINDOW_S
    sample_seed: int = 0
    chunk_runs: int | None = None

    def to_json(self) -> dict[str, Any]:
        """JSON-ready form (lists for tuples)."""
        d = asdict(self)
        d['grid'] = [[name, list(values)] for name, values in self.grid]
        d['random'] = [list(r) for r in self.random]
        return d

    @property
    def fields(self) -> list[str]:
        """Swept field names, grid fields first."""
        return [name for name, _ in self.grid] + [name for name, _, _ in self.random]


def build_points(spec: SweepSpec) -> tuple[Scenario, list[tuple[Any, ...]]]:
    """The base scenario and every point's values (in ``spec.fields`` order), each checked by
    building its scenario, so a bad value fails before anything runs."""
    base = load_scenario(spec.scenario)
    if spec.duration_s is not None:
        base = base.replace(duration_s=float(spec.duration_s))
    if VERDICT_WINDOWS * spec.window_s > base.duration_s + 1e-9:
        raise UserError(f'--window = {spec.window_s} is not allowed: the verdict needs '
                         f'{VERDICT_WINDOWS} windows within the duration {base.duration_s} s')
    grid_rows = list(itertools.product(*[values for _, values in spec.grid])) or [()]
    if spec.random:
        rng = np.random.default_rng(spec.sample_seed)
        draws = rng.uniform([lo for _, lo, _ in spec.random], [hi for _, _, hi in spec.random],
                            (spec.samples, len(spec.random)))
        rows = [g + tuple(float(v) for v in d) for g in grid_rows for d in draws]
    else:
        rows = grid_rows
    names = spec.fields
    checked: set[tuple[str, Any]] = set()
    for row in rows:   # each value once is enough: fields are validated independently
        for name, value in zip(names, row):
            if (name, value) not in checked:
                apply_overrides(base, {name: value}, where=_option(spec, name))
                checked.add((name, value))
    return base, rows


def verdict_summary(runs: Any) -> dict[str, Any]:
    """Fractions of runs per verdict and, if any run is undetermined, what would decide it.

    ``undetermined`` is None when every run is decided, else ``runs`` / ``points`` counts and
    the largest ``suggest_duration_s`` / ``suggest_window_s`` [s] over those runs.
    """
    verdicts = np.asarray(runs.column('verdict').to_pylist())
    out: dict[str, Any] = {f'fraction_{VERDICT_NAMES[c]}': float(np.mean(verdicts
                                                                         == VERDICT_NAMES[c]))
                           for c in (UNSTABLE, UNDETERMINED)}
    und = verdicts == VERDICT_NAMES[UNDETERMINED]
    out['undetermined'] = None
    if und.any():
        def largest(name: str) -> float | None:
            v = np.asarray(runs.column(name).to_numpy(), dtype=float)[und]
            return float(np.nanmax(v)) if np.isfinite(v).any() else None
        points = np.asarray(runs.column('point_id').to_numpy())[und]
        out['undetermined'] = {'runs': int(und.sum()), 'points': int(np.unique(points).size),
                               'suggest_duration_s': largest('suggest_duration_s'),
                               'suggest_window_s': largest('suggest_window_s')}
    return out


def _check_resumed_chunks(paths: Sequence[Path], out: Path, dask: Any) -> None:
    """Refuse (UserError) to resume chunks without this version's metric columns (before the
    stability verdict's, or the schema's names): their ``stable`` may be another rule's, and
    their tables do not concatenate with new ones."""
    import pyarrow.parquet as pq
    want = set(FLOAT_METRICS + BOOL_METRICS + VERDICT_METRICS)
    if all(want <= set(pq.read_schema(p).names) for p in paths):
        return
    if dask is not None:
        dask.close()
    raise UserError(f'--resume: the chunks in {out} were written by an older auv-servo sweep '
                    '(other metric columns); run the sweep again into another --out')


def _option(spec: SweepSpec, name: str) -> str:
    return '--grid' if name in dict(spec.grid) else '--random'


def _chunk_path(chunk_dir: Path, c: Chunk) -> Path:
    return chunk_dir / f'chunk_{c.index:06d}.parquet'


def chunk_engines(base: Scenario, names: Sequence[str], rows: Sequence[tuple[Any, ...]],
                  chunks: Sequence[Chunk]) -> dict[str, Any]:
    """Which simulation engine runs the ``chunks`` (:func:`auv_plant_sim.sim.engine.engine_for`
    of each chunk's scenario and batch), for ``summary.json``: the runs on each engine, when
    some run on the numpy engine why (the distinct reasons, sorted), ``unsupported``, the runs
    whose scenario the compiled engine does not run (not merely a small chunk), and
    ``unsupported_because``, those reasons alone."""
    runs = {'compiled': 0, 'numpy': 0}
    why: set[str] = set()
    features: set[str] = set()
    unsupported = 0
    for c in chunks:
        sc = chunk_scenario(base, names, [rows[p] for p in c.points])
        engine, reason = engine_for(sc, (len(c.seed_indices), len(c.points)), METRIC_HISTORIES)
        runs[engine] += c.runs
        if reason is not None:
            why.add(reason)
            if unsupported_features(sc, METRIC_HISTORIES) is not None:
                unsupported += c.runs
                features.add(reason)
    return {'runs': runs, 'numpy_because': sorted(why) or None, 'unsupported': unsupported,
            'unsupported_because': sorted(features) or None}


# -- engines ----------------------------------------------------------------------------------
def _chunk_args(chunk: Chunk, base: Scenario, spec: SweepSpec,
                rows: Sequence[tuple[Any, ...]]
                ) -> tuple[Scenario, Sequence[str], list[tuple[Any, ...]], list[int], list[int],
                           list[int], int, float]:
    return (base, spec.fields, [rows[p] for p in chunk.points], list(chunk.points),
            [base.seed + j for j in chunk.seed_indices], list(chunk.seed_indices), spec.seeds,
            spec.window_s)


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity; ``os.cpu_count()`` where that is
    not known): the in-process engine's default process count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def sweep(spec: SweepSpec, out: Path, *, workers: int | None = None,
          scheduler: str | None = None, resume: bool = False, progress: bool = False,
          overlay: Callable[..., None] | None = None, plots: bool = True,
          jobs: int | None = 1, note: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run (or continue) a sweep into ``out`` and return its summary.

    Parameters
    ----------
    spec : SweepSpec
        What to run.
    out : Path
        Output directory (tables, summary.json, plots, chunks/).
    workers, scheduler : optional
        Dask engine: a LocalCluster of ``workers`` processes, or the scheduler's address.
    resume : bool
        Keep the finished chunks of an earlier, interrupted sweep of the same spec.
    progress : bool
        Show a tqdm progress bar with ETA on stderr.
    overlay : callable, optional
        ``overlay(ax, scenario, x_field, x_values, y_field, y_values)`` draws on each heat map
        (the analytic stability boundary).
    jobs : int, optional
        In-process engine: chunks on this many local processes (1, the default here: in this
        process; None or 0: one per core, ``auv-servo sweep``'s default; a sweep of one chunk
        runs in this process). The tables are the same bit for bit whatever the engine and
        ``jobs``.
    note : callable, optional
        Called with one line before the chunks run when some of them run on the numpy
        simulation engine, saying why (``summary['engine']['simulation']``).
    """
    dask_engine = workers is not None or bool(scheduler)
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 0):
        raise UserError(f'--jobs = {jobs} is not allowed: must be an integer >= 0 '
                         '(0: one per core)')
    if jobs is not None and jobs > 1 and dask_engine:
        raise UserError('--jobs is not allowed with --workers or --scheduler: it sets the '
                         'processes of the in-process engine')
    jobs = 1 if dask_engine else (jobs or usable_cores())
    if workers is not None and workers < 1:
        raise UserError(f'--workers = {workers} is not allowed: must be >= 1')
    if workers is not None and scheduler:
        raise UserError('--workers and --scheduler are not allowed together: pick one engine')
    base, rows = build_points(spec)
    max_runs = spec.chunk_runs or default_chunk_runs(base, len(rows) * spec.seeds)
    chunk_dir = out / 'chunks'
    spec_path = out / 'spec.json'
    plan_path = out / 'plan.json'
    spec_json = spec.to_json()
    if resume:
        if not spec_path.is_file():
            raise UserError(f'--resume: {out} holds no sweep (no spec.json)')
        if json.loads(spec_path.read_text()) != json.loads(json.dumps(spec_json)):
            raise UserError(f'--resume: the sweep in {out} has another spec; '
                             'give the same options or another --out')
    elif spec_path.exists() or (chunk_dir.is_dir() and any(chunk_dir.iterdir())):
        raise UserError(f'--out {out} already holds a sweep: add --resume to continue it or '
                         'choose another directory')
    wall0 = time.perf_counter()
    if jobs > 1 and len(rows) * spec.seeds > max_runs:
        # more than one chunk: the pool's fork server loads the compiled loop while this
        # process plans the chunks (engines.pool_context) and imports the tables' library,
        # which it needs for the first finished chunk, and the plots' (else imported after
        # the chunks): now the second core is idle, then it is the pool's. (In this thread:
        # an import thread still running when the pool started made a SIGTERM then leave a
        # pool process's traceback.)
        pool_context()
        import pyarrow.parquet
        if plots and plottable(spec):
            import_pyplot()
    dask = None
    engine: dict[str, Any] = {'kind': 'in-process', 'workers': jobs}
    if workers is not None or scheduler:   # connect before anything is written
        dask = DaskEngine(workers, scheduler)
        engine = {'kind': 'dask-local' if scheduler is None else 'dask',
                  'workers': dask.workers, 'scheduler': scheduler or dask.address,
                  'start_s': time.perf_counter() - wall0}
    try:
        # the chunk count is a multiple of the engine's processes; a resume keeps the count
        # the sweep was planned for (1 for a sweep from before plan.json: the fixed plan)
        if resume:
            parallel = (int(json.loads(plan_path.read_text())['parallel'])
                        if plan_path.is_file() else 1)
        else:
            parallel = max(1, int(engine['workers']))
        chunks = plan_chunks(spec, rows, max_runs, parallel)
        chunk_dir.mkdir(parents=True, exist_ok=True)
        if not resume:
            for path, doc in ((plan_path, {'parallel': parallel, 'chunks': len(chunks),
                                           'max_chunk_runs': max_runs}),
                              (spec_path, spec_json)):
                tmp = path.with_name(f'.{path.name}.tmp')
                tmp.write_text(json.dumps(doc, indent=2) + '\n')
                os.replace(tmp, path)
        todo = [c for c in chunks if not _chunk_path(chunk_dir, c).is_file()]
        engine['simulation'] = sim = chunk_engines(base, spec.fields, rows, todo)
    except BaseException:
        if dask is not None:
            dask.close()
        raise

    def chunk_path(c: Chunk) -> Path:
        return _chunk_path(chunk_dir, c)

    if sim['runs']['compiled'] and dask is None and note is not None and (
            line := compile_note()) is not None:    # (a Dask worker has its own cache)
        note(line)
    if sim['unsupported'] and note is not None:    # (a chunk too small to compile: fast anyway)
        note(f"{sim['unsupported']} of {sum(c.runs for c in todo)} runs need the numpy "
             f"simulation engine (slower): {'; '.join(sim['unsupported_because'])}")
    if resume and len(todo) < len(chunks):
        _check_resumed_chunks([chunk_path(c) for c in chunks if c not in todo], out, dask)
    total_runs = sum(c.runs for c in chunks)
    resumed_runs = total_runs - sum(c.runs for c in todo)
    steps = int(round(base.duration_s * base.plant_rate_hz))
    bar = tracker = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total_runs, initial=resumed_runs, unit='run', desc='sweep',
                   file=sys.stderr, dynamic_ncols=True)
        # runs advance while chunks simulate (not only when one finishes): an ETA from the
        # first seconds, also when every worker has a single chunk
        tracker = ChunkProgress({c.index: c.runs for c in todo}, bar.update)
    # largest first: workers that take the next chunk when free end nearly together
    tasks = [(c, _chunk_args(c, base, spec, rows))
             for c in sorted(todo, key=lambda c: -c.runs)]
    pool: PoolEngine | None = None
    try:
        if dask is not None:
            results: Iterable[tuple[Chunk, Any]] = dask.map(run_chunk, tasks, tracker)
        elif jobs > 1 and len(tasks) > 1:
            pool = PoolEngine(min(jobs, len(tasks)))
            results = pool.map(run_chunk, tasks, tracker)
        else:
            results = ((c, run_chunk(*args, report=task_report(tracker, c.index)))
                       for c, args in tasks)
        for c, cols in results:
            write_atomic(arrow_table(cols, spec.fields), chunk_path(c))
            if tracker is not None:
                tracker.finish(c.index)
    finally:
        wall = time.perf_counter() - wall0
        if dask is not None:
            dask.close()
        if pool is not None:
            pool.close()
        if bar is not None:
            bar.close()
    import pyarrow as pa
    import pyarrow.parquet as pq
    runs = pa.concat_tables([pq.read_table(chunk_path(c)) for c in chunks])
    runs = runs.take(pa.array(np.argsort(runs.column('run_id').to_numpy(), kind='stable')))
    points = points_table(runs, spec.fields)
    write_atomic(runs, out / 'runs.parquet')
    write_atomic(points, out / 'points.parquet')
    computed = total_runs - resumed_runs
    summary = {
        'spec': spec_json, 'scenario': base.name, 'duration_s': base.duration_s,
        'fields': spec.fields, 'points': len(rows), 'seeds': spec.seeds,
        'seed_values': [base.seed + j for j in range(spec.seeds)], 'runs': total_runs,
        'chunks': len(chunks), 'chunk_runs': max_runs,
        'largest_chunk_runs': max(c.runs for c in chunks), 'plan_parallel': parallel,
        'runs_computed': computed,
        'runs_resumed': resumed_runs, 'engine': engine, 'wall_time_s': wall,
        'vehicle_steps': computed * steps,
        'vehicle_steps_per_s': computed * steps / wall if wall > 0 and computed else None,
        'fraction_stable': float(np.mean(runs.column('stable').to_numpy(zero_copy_only=False))),
        'fraction_settled': float(np.mean(runs.column('settled').to_numpy(zero_copy_only=False))),
        **verdict_summary(runs),
        'verdict': describe_rule(spec.window_s) + '; '
                   f'settled: {SETTLING_RULE}',
        'files': ['runs.parquet', 'points.parquet'],
    }
    if plots:
        from auv_plant_sim.sweep.plots import plot_sweep
        summary['files'] += plot_sweep(points, spec, base, out, overlay=overlay)
    tmp = out / '.summary.json.tmp'
    tmp.write_text(json.dumps(summary, indent=2) + '\n')
    os.replace(tmp, out / 'summary.json')
    return summary
