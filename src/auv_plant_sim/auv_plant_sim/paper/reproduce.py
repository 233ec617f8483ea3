"""``auv-servo reproduce``: the paper's Figures 3-10 from the pure cores (PNG + summary.json).

The cases are :mod:`auv_plant_sim.paper.cases`, the figures :mod:`auv_plant_sim.paper.figures`, the
claims judged over seed ensembles by :mod:`auv_plant_sim.paper.judge`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterable


from auv_msgs_util.errors import UserError
from auv_plant_sim.metrics.step import BAND_FRACTION, NOISE_FLOOR_SIGMAS
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.sim.result import SimulationResult
from auv_plant_sim.paper.cases import (PAPER_CASES, SEED, SUMMARY_KEYS, summarize,
                                       validate_cases)
from auv_plant_sim.paper.figures import draw_figures
from auv_plant_sim.paper.judge import judge
from auv_plant_sim.paper.parallel import TaskPool, resolve_jobs
from auv_plant_sim.sim.cache import compile_note
from auv_plant_sim.paper.args import (ENSEMBLE_SEEDS, ENSEMBLE_WINDOW_S, ROBUST_SEEDS,
                                      ROBUST_WINDOW_S)
from auv_plant_sim.sim import support


def full_run(sc: Scenario) -> SimulationResult:
    """``simulate(sc)``: every history at every plant tick, the same arrays bit for bit,
    through the compiled loop when it runs ``sc`` (its histories kept at their update rates
    and expanded, :meth:`~auv_plant_sim.sim.result.SimulationResult.history`), else the
    numpy path (:func:`~auv_plant_sim.paper.cases.run_case`'s run, several times faster)."""
    names = support.HISTORIES + ('d_hat', 'tau_estimate')
    if support.unsupported(sc, names) is not None:
        return simulate(sc)
    res = simulate(sc, record=names, engine='compiled')
    expanded: dict[str, Any] = {k: res.history(k) for k in res.every}
    return dataclasses.replace(res, every={}, **expanded)


def check_ensemble_options(seeds: int, window_s: float, robust_seeds: int,
                           robust_window_s: float = ROBUST_WINDOW_S) -> None:
    """Refuse bad ensemble sizes with one line naming the option (UserError, a ValueError:
    ``auv-servo`` exits 2)."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise UserError(f'--seeds {seeds} is not allowed: must be an integer >= 1')
    if not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and window_s >= 30.0):
        raise UserError(f'--window {window_s} is not allowed: must be a number >= 30 (s)')
    if not (isinstance(robust_window_s, (int, float)) and math.isfinite(robust_window_s)
            and robust_window_s >= 30.0):
        raise UserError(f'--robust-window {robust_window_s} is not allowed: must be a number '
                        '>= 30 (s)')
    if isinstance(robust_seeds, bool) or not isinstance(robust_seeds, int) \
            or not 0 <= robust_seeds <= seeds:
        raise UserError(f'--robust-seeds {robust_seeds} is not allowed: must be an integer in '
                        f'[0, --seeds = {seeds}] (0 skips the robustness table)')


def reproduce(out_dir: Path, cases: Iterable[str] | None = None, progress: bool = True,
              plots: bool = True, *, claims: bool = True,
              seeds: int = ENSEMBLE_SEEDS,
              window_s: float = ENSEMBLE_WINDOW_S,
              robust_seeds: int = ROBUST_SEEDS,
              robust_window_s: float = ROBUST_WINDOW_S,
              beyond_seeds: int = 0, jobs: int | None = 1) -> dict[str, Any]:
    """Run the paper cases, write the figures and ``summary.json`` into ``out_dir``.

    Returns the summary ``{"cases": {name: {...}}, ...}`` also written to ``summary.json``:
    the single-seed cases (the pictures) and, when every case runs and ``claims`` is true, the
    ensemble sections of :func:`auv_plant_sim.paper.judge.judge` (``claims``, ``analytic``,
    ``robustness``, ``fragile``, ``stability``; ``seeds`` per noisy case, ``window_s`` [s],
    ``robust_seeds`` per robustness variant, 0 = none, for ``robust_window_s`` [s]); with
    ``beyond_seeds > 0`` also the "beyond the paper" ensembles of that many seeds
    (:func:`auv_plant_sim.paper.beyond.evidence`) under ``"beyond_the_paper"``, with their figures.
    ``jobs`` processes run the figure runs, the judgement and each beyond-the-paper run
    (:class:`~auv_plant_sim.paper.parallel.TaskPool`; 1: all in this process, None or 0: one
    per core); the summary is the same whatever ``jobs``, but for the ensemble's
    ``wall_time_s``, ``cpu_time_s`` (this process's and the finished tasks') and
    ``load_average_1min``.
    """
    names = validate_cases(cases)
    check_ensemble_options(seeds, window_s, robust_seeds, robust_window_s)
    jobs = resolve_jobs(jobs)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    wall, cpu = time.perf_counter(), time.process_time()
    run_claims = claims and names == list(PAPER_CASES)
    if progress and names and (line := compile_note()) is not None:   # (the figure runs)
        print(f'auv-servo reproduce: {line}', file=sys.stderr, flush=True)
    pool = TaskPool(jobs if run_claims or beyond_seeds > 0 else 1)

    def say(text: str) -> None:
        if progress:
            print(f'{text} ({time.perf_counter() - wall:.0f} s so far)', file=sys.stderr,
                  flush=True)
    try:
        runs = {name: pool.submit(full_run, PAPER_CASES[name]) for name in names}
        judged_task = pool.submit(
            judge, PAPER_CASES, seeds=seeds, window_s=float(window_s),
            robust_seeds=robust_seeds, robust_window_s=float(robust_window_s),
            first_seed=SEED, progress=say if pool.jobs == 1 else None) if run_claims else None
        from auv_plant_sim.paper import beyond  # only when asked for
        beyond_tasks = beyond.submit(beyond_seeds, pool) if beyond_seeds > 0 else None
        results: dict[str, SimulationResult] = {}
        for i, name in enumerate(names, start=1):
            start = time.perf_counter()
            results[name] = runs[name].result()
            if progress:
                print(f'[{i}/{len(names)}] {name}: {time.perf_counter() - start:.1f} s',
                      file=sys.stderr, flush=True)
        summary: dict[str, Any] = {'cases': {name: summarize(r)
                                             for name, r in results.items()}}
        if plots:
            for path in draw_figures(results, out_dir):
                if progress:
                    print(f'wrote {path}', file=sys.stderr, flush=True)
        if judged_task is not None:
            if pool.jobs > 1:
                say(f'ensembles, robustness and stability on {pool.jobs} processes')
            judged = judged_task.result()
            if pool.jobs > 1:
                say('ensembles, robustness and stability judged')
            judged['ensemble']['wall_time_s'] = round(time.perf_counter() - wall, 1)
            judged['ensemble']['cpu_time_s'] = round(time.process_time() - cpu
                                                     + pool.worker_cpu_s, 1)
            judged['ensemble']['load_average_1min'] = round(os.getloadavg()[0], 2)
            summary.update(judged)
        if beyond_tasks is not None:
            summary['beyond_the_paper'], beyond_results = beyond.evidence(
                beyond_seeds, progress=progress, tasks=beyond_tasks)
            for path in beyond.draw_figures(beyond_results, out_dir) if plots else ():
                if progress:
                    print(f'wrote {path}', file=sys.stderr, flush=True)
    finally:
        pool.close()
    (out_dir / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary


def format_table(summary: dict[str, Any]) -> str:
    """A plain-text table of a summary (one row per case)."""
    head = ('case', 'final err ft', 'overshoot ft', 'settling s', '+-band ft', 'late p2p ft',
            'late rpm std', 'duration s')
    rows = [head]
    for name, m in summary['cases'].items():
        rows.append((name, *('-' if m[k] is None else f'{m[k]:g}' for k in SUMMARY_KEYS)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ['  '.join(c.ljust(w) if i == 0 else c.rjust(w)
                       for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, '  '.join('-' * w for w in widths))
    lines.append(f'settling band: the larger of {100 * BAND_FRACTION:g} % of the step and '
                 f'{NOISE_FLOOR_SIGMAS:g} sigma of the sonar noise')
    return '\n'.join(lines)


def format_claims(summary: dict[str, Any]) -> str:
    """A plain-text table of the ensemble claims (one row per claim)."""
    rows = [('figure', 'claim', 'seeds', 'window s', 'holds', 'verdict')]
    for c in summary['claims']:
        rows.append((c['figure'], c['claim'], str(c['seeds']), f"{c['window_s']:g}",
                     f"{c['holds_fraction']:.2f}", c['verdict']))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ['  '.join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    lines.insert(1, '  '.join('-' * w for w in widths))
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``auv-servo reproduce``: print the summary table, return 0."""
    if args.beyond_seeds < 0:
        raise UserError(f'--beyond-seeds = {args.beyond_seeds} is not allowed: must be >= 0')
    summary = reproduce(args.out, cases=args.cases, progress=True, plots=not args.no_plots,
                        claims=not args.no_claims, seeds=args.seeds, window_s=args.window,
                        robust_seeds=args.robust_seeds, robust_window_s=args.robust_window,
                        beyond_seeds=0 if args.cases else args.beyond_seeds,
                        jobs=args.jobs)
    print(format_table(summary))
    if 'claims' in summary:
        print()
        print(format_claims(summary))
    print(f'\nsummary: {Path(args.out) / "summary.json"}')
    return 0


__all__ = ['check_ensemble_options', 'format_claims', 'format_table', 'reproduce', 'run']
