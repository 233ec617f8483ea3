"""Fast by default: ``auv-servo sweep`` and ``auv-servo reproduce`` as typed, against a base
tree side by side, and where the sweep's time goes.

Usage: ``.venv/bin/python benchmarks/bench_fast_default.py [--quick] [--base-dir DIR]
[--rounds R]`` (or via ``make bench``, the base tree from ``$AUV_BENCH_BASE_DIR``). The base
tree is a checkout of the previous revision with its own ``.venv`` (e.g. the worktree that
``tools/compare_revisions.py --base-dir`` keeps); without one only this tree is measured.

* the sweep: :data:`SWEEP_ARGS` (10 phi values x 1000 seeds x 60 s, 6e7 vehicle-steps, every
  core by default), each tree once per round, interleaved, the order reversed every other
  round; its ``summary.json`` figure (``vehicle_steps_per_s``, wall of the chunks) and the
  whole process's wall; the runs and points tables compared bit for bit (NaN == NaN);
* where a sweep's time goes (this tree, a fresh process): importing the sweep, loading the
  compiled loop, simulating and the metrics of one chunk of the sweep's plan, the chunk's
  table, the points table and the Parquet files of the whole sweep, each in wall and CPU
  time (vehicle-steps per CPU second of the simulation and of the metrics); the engine's
  floor for the sweep, what no scheduling or metrics work can beat: the fork server's
  start-up plus the closed loop alone (the same chunk with no history kept) shared by the
  processes; a pool's
  start-up to its first task, ``spawn`` against the warm ``forkserver``
  (:mod:`auv_plant_sim.sweep.warm`), and the fork server's own start-up with the part of it
  that is numba's import;
* ``auv-servo reproduce`` as ``make reproduce`` runs it (:data:`REPRODUCE_ARGS`), once per
  tree; its ``summary.json`` compared without the timing fields (same claims and numbers).

``--quick``: the sweep with 100 seeds, and ``reproduce`` with small ensembles and no
"beyond the paper" cases (:data:`QUICK_REPRODUCE_ARGS`), this tree only. Wall-clock figures on
a shared machine are comparable only side by side: the table gives the load average.
Targets (issue 33): the sweep >= 5e7 vehicle-steps/s on a quiet 2-core machine;
``make reproduce`` <= 300 s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
COMMAND = '.venv/bin/python benchmarks/bench_fast_default.py'
PHI = ','.join(f'{v:g}' for v in np.round(np.arange(0.2, 0.651, 0.05), 2))
SWEEP_ARGS = ['sweep', '--scenario', 'paper_step', '--grid', f'controller.phi={PHI}',
              '--seeds', '1000', '--duration', '60']
REPRODUCE_ARGS = ['reproduce']
QUICK_REPRODUCE_ARGS = ['reproduce', '--no-plots', '--seeds', '4', '--robust-seeds', '2',
                        '--beyond-seeds', '0']
#: Columns renamed since the base revision (base name: current name), compared as one.
RENAMED = {'propeller_std_rad_s': 'late_propeller_std_rad_s'}
#: The sweep's target: vehicle-steps/s of its ``summary.json`` on a quiet 2-core machine.
TARGET_STEPS_PER_S = 5e7
#: Fields of reproduce's summary.json that are timings of the run, not results.
TIMING_KEYS = ('wall_time_s', 'cpu_time_s', 'load_average_1min')


def _auv_servo(tree: Path) -> list[str]:
    return [str(tree / '.venv' / 'bin' / 'auv-servo')]


def _timed(cmd: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f'{" ".join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}')
    return wall


def _tables(out: Path) -> dict[str, Any]:
    import pyarrow.parquet as pq
    cols: dict[str, Any] = {}
    for name in ('runs', 'points'):
        t = pq.read_table(out / f'{name}.parquet')
        for c in t.column_names:
            new = next((c.replace(old, cur) for old, cur in RENAMED.items()
                        if c.startswith(old)), c)
            cols[f'{name}.{new}'] = t.column(c).to_numpy(zero_copy_only=False)
    return cols


def _same_tables(a: dict[str, Any], b: dict[str, Any]) -> bool | str:
    """True when the tables ``a`` (current) and ``b`` (base) hold the same columns bit for bit
    (NaN == NaN); else which columns differ, and those only one of them has."""
    differ = []
    for k in sorted(a.keys() & b.keys()):
        x, y = a[k], b[k]
        if x.dtype == np.float64 and y.dtype == np.float64:
            same = x.shape == y.shape and np.array_equal(x.view(np.int64), y.view(np.int64))
        else:
            same = x.shape == y.shape and np.array_equal(x, y)
        if not same:
            differ.append(k)
    if not differ and a.keys() == b.keys():
        return True
    parts = [f'{len(a.keys() & b.keys()) - len(differ)} common columns equal, '
             f'differing: {differ}']
    for name, only in (('current', sorted(a.keys() - b.keys())),
                       ('base', sorted(b.keys() - a.keys()))):
        if only:
            parts.append(f'only in {name}: {only}')
    return '; '.join(parts)


def _strip_timings(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _strip_timings(v) for k, v in doc.items() if k not in TIMING_KEYS}
    if isinstance(doc, list):
        return [_strip_timings(v) for v in doc]
    return doc


def _breakdown(seeds: int) -> dict[str, Any]:
    """Where the sweep's time goes, in this (fresh) process: see the module docstring. Each
    stage's wall and CPU time (``*_s``, ``*_cpu_s``: the CPU time is what a loaded machine
    inflates least)."""
    marks: list[tuple[float, float]] = []

    def mark() -> float:
        marks.append((time.perf_counter(), time.process_time()))
        return marks[-1][0]
    t0 = mark()
    from auv_plant_sim.sweep import chunk, runner, tables
    from auv_plant_sim.sweep.engines import load_compiled_loop
    from auv_plant_sim.sweep.memory import batch_malloc
    from auv_plant_sim.sweep.plan import plan_chunks
    batch_malloc()
    t1 = mark()
    load_compiled_loop()
    t2 = mark()
    spec = runner.SweepSpec(scenario='paper_step',
                            grid=(('controller.phi', tuple(float(v) for v in PHI.split(','))),),
                            seeds=seeds, duration_s=60.0)
    base, rows = runner.build_points(spec)
    max_runs = runner.default_chunk_runs(base, len(rows) * spec.seeds)
    jobs = runner.usable_cores()
    chunks = plan_chunks(spec, rows, max_runs, jobs)
    c = max(chunks, key=lambda c: c.runs)
    args = runner._chunk_args(c, base, spec, rows)
    t3 = mark()
    res = chunk.simulate_chunk(base, spec.fields, args[2], args[4])
    t4 = mark()
    cols = chunk.chunk_columns(res, spec.fields, *args[2:])
    t5 = mark()
    table = tables.arrow_table(cols, spec.fields)
    tmp = Path(tempfile.mkdtemp(prefix='bench_fast_'))
    try:
        tables.write_atomic(table, tmp / 'chunk.parquet')
        t6 = mark()
        import pyarrow as pa
        runs = pa.concat_tables([table] * len(chunks))    # a whole sweep's worth of rows
        t7 = mark()
        points = tables.points_table(runs, spec.fields)
        tables.write_atomic(runs, tmp / 'runs.parquet')
        tables.write_atomic(points, tmp / 'points.parquet')
        t8 = mark()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    # the chunk as a sweep's process runs it (run_chunk: on the compiled engine in seed slices,
    # each simulated and its metrics computed in turn), once the loop is loaded
    run0 = time.process_time()
    chunk.run_chunk(*args)
    run_cpu = time.process_time() - run0
    # the same chunk with no history kept: the closed loop alone (the engine's floor)
    kept = chunk.METRIC_HISTORIES
    chunk.METRIC_HISTORIES = ()      # type: ignore[assignment]
    try:
        bare0 = time.process_time()
        chunk.simulate_chunk(base, spec.fields, args[2], args[4])
        bare_cpu = time.process_time() - bare0
    finally:
        chunk.METRIC_HISTORIES = kept    # type: ignore[assignment]
    steps = int(round(base.duration_s * base.plant_rate_hz)) * c.runs
    names = ('import', 'load_compiled', 'plan', 'simulate', 'metrics', 'chunk_table')
    cpu = {f'{n}_cpu_s': marks[i + 1][1] - marks[i][1] for i, n in enumerate(names)}
    cpu['sweep_tables_cpu_s'] = marks[8][1] - marks[7][1]
    cpu['simulate_vehicle_steps_per_cpu_s'] = steps / cpu['simulate_cpu_s']
    cpu['metrics_vehicle_steps_per_cpu_s'] = steps / cpu['metrics_cpu_s']
    cpu['bare_loop_vehicle_steps_per_cpu_s'] = steps / bare_cpu
    cpu['run_chunk_cpu_s'] = run_cpu
    cpu['run_chunk_vehicle_steps_per_cpu_s'] = steps / run_cpu
    return dict(**cpu, import_s=t1 - t0, load_compiled_s=t2 - t1, plan_s=t3 - t2,
                chunk_runs=c.runs, chunks=len(chunks), jobs=jobs, simulate_s=t4 - t3,
                run_steps=int(round(base.duration_s * base.plant_rate_hz)),
                simulate_vehicle_steps_per_s=steps / (t4 - t3), metrics_s=t5 - t4,
                chunk_table_s=t6 - t5, sweep_tables_s=t8 - t7,
                sweep_table_runs=runs.num_rows)


def _pool_start(method: str) -> dict[str, float]:
    """A 2-process pool's start-up to both processes having the compiled loop (``spawn``: each
    loads it; ``forkserver``: forked from the warm server), in this (fresh) process."""
    import multiprocessing
    from auv_plant_sim.sweep import engines
    if method == 'spawn':
        engines.pool_context = lambda: multiprocessing.get_context('spawn')   # type: ignore
    t0 = time.perf_counter()
    pool = engines.PoolEngine(2)

    class Task:
        def __init__(self, index: int) -> None:
            self.index = index
    try:
        list(pool.map(_load_and_pid, [(Task(i), (i,)) for i in range(2)]))
    finally:
        pool.close()
    return dict(start_s=time.perf_counter() - t0)


def _warm_start() -> dict[str, Any]:
    """The fork server's start-up: importing :mod:`auv_plant_sim.sweep.warm` (numba and the
    compiled loop from numba's disk cache) in this (fresh) process; whether numba's registries
    were left unloaded (``lean``: its numpy support not imported)."""
    t0, c0 = time.perf_counter(), time.process_time()
    from auv_plant_sim.sweep import warm
    if not warm.WARM:
        raise RuntimeError('the fork server module did not load the compiled loop')
    return dict(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0,
                lean='numba.np.arraymath' not in sys.modules)


def _numba_import() -> dict[str, float]:
    """Importing numba (without coverage, as the fork server imports it) in this (fresh)
    process, which has numpy: the part of the fork server's start-up that any process running
    the compiled loop pays."""
    # no coverage, as sweep.warm has it (importing that module would load the loop)
    sys.modules.setdefault('coverage', None)   # type: ignore[arg-type]
    c0 = time.process_time()
    import numba  # noqa: F401
    return dict(numba_cpu_s=time.process_time() - c0)


def _load_and_pid(i: int, report: Any = None) -> int:
    from auv_plant_sim.sweep.engines import load_compiled_loop
    load_compiled_loop()
    time.sleep(0.2)      # both processes take a task
    return os.getpid()


def _child(mode: str, arg: str) -> dict[str, Any]:
    proc = subprocess.run([sys.executable, __file__, '--child', mode, arg], cwd=ROOT,
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f'bench child {mode} failed:\n{proc.stderr[-3000:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run(quick: bool = False, base_dir: str | None = None, rounds: int = 2) -> dict:
    """The figures of the module docstring; a dict with a ``table``."""
    base_dir = base_dir if base_dir is not None else os.environ.get('AUV_BENCH_BASE_DIR')
    base = Path(base_dir).resolve() if base_dir else None
    if base is not None and not (base / '.venv' / 'bin' / 'auv-servo').is_file():
        raise RuntimeError(f'--base-dir {base}: no .venv/bin/auv-servo there')
    trees = {'current': ROOT} | ({'base': base} if base is not None else {})
    seeds = 100 if quick else 1000
    sweep_args = SWEEP_ARGS[:-3] + [str(seeds)] + SWEEP_ARGS[-2:]
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix='bench_fast_default_'))
    sweeps: dict[str, list[dict[str, Any]]] = {k: [] for k in trees}
    tables: dict[str, dict[str, Any]] = {}
    try:
        for r in range(rounds if not quick else 1):
            order = list(trees) if r % 2 == 0 else list(trees)[::-1]
            for name in order:
                out = tmp / f'sweep_{name}_{r}'
                wall = _timed(_auv_servo(trees[name]) + sweep_args + ['--out', str(out)],
                              trees[name])
                s = json.loads((out / 'summary.json').read_text())
                sweeps[name].append(dict(process_s=wall, wall_s=s['wall_time_s'],
                                         vehicle_steps_per_s=s['vehicle_steps_per_s'],
                                         workers=s['engine'].get('workers')))
                tables.setdefault(name, _tables(out))
                shutil.rmtree(out, ignore_errors=True)
        breakdown = _child('breakdown', str(seeds))
        pools = {m: _child('pool', m) for m in ('spawn', 'forkserver')}
        warm = _child('warm', '-')
        imports = _child('numba', '-')
        repro: dict[str, dict[str, Any]] = {}
        summaries: dict[str, Any] = {}
        for name in (['current'] if quick else list(trees)):
            out = tmp / f'reproduce_{name}'
            args = QUICK_REPRODUCE_ARGS if quick else REPRODUCE_ARGS
            wall = _timed(_auv_servo(trees[name]) + args + ['--out', str(out)], trees[name])
            summaries[name] = _strip_timings(json.loads((out / 'summary.json').read_text()))
            repro[name] = dict(process_s=wall)
            shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load1 = os.getloadavg()[0]

    def best(rs: list[dict[str, Any]], key: str, higher: bool) -> float:
        vals = [x[key] for x in rs]
        return max(vals) if higher else min(vals)

    def ratio(key: str, higher: bool, what: dict[str, Any]) -> str:
        if 'base' not in what:
            return 'n/a (no base tree)'
        a, b = what['current'], what['base']
        return f'{a / b:.2f}x' if higher else f'{b / a:.2f}x faster'

    fig: dict[str, dict[str, Any]] = {
        'sweep vehicle-steps/s (summary.json)': {
            k: best(v, 'vehicle_steps_per_s', True) for k, v in sweeps.items()},
        'sweep process wall s': {k: best(v, 'process_s', False) for k, v in sweeps.items()},
        'reproduce process wall s': {k: v['process_s'] for k, v in repro.items()},
    }
    higher = {'sweep vehicle-steps/s (summary.json)': True}
    args_line = ' '.join(sweep_args)
    lines = [f'command: {COMMAND}' + (' --quick' if quick else '')
             + (f' --base-dir {base}' if base else ''),
             f'1-min load average: {load0:.1f} at the start, {load1:.1f} at the end, on '
             f'{os.cpu_count()} cores (other processes share them: compare ratios)',
             f'sweep: auv-servo {args_line} (best of {len(sweeps["current"])} per tree, '
             'interleaved)',
             f'reproduce: auv-servo {" ".join(QUICK_REPRODUCE_ARGS if quick else REPRODUCE_ARGS)}',
             '', '| figure | current | base | current vs base |', '|---|---|---|---|']
    for key, v in fig.items():
        cur, bas = v.get('current'), v.get('base')
        lines.append(f'| {key} | {cur:.3g} | ' + (f'{bas:.3g}' if bas is not None else 'n/a')
                     + f' | {ratio(key, higher.get(key, False), v)} |')
    same_tables = (_same_tables(tables['current'], tables['base'])
                   if 'base' in tables else None)
    same_summary: Any = None
    if 'base' in summaries:   # True, or the top-level sections that differ
        cur, bas = summaries['current'], summaries['base']
        same_summary = cur == bas or sorted(k for k in set(cur) | set(bas)
                                            if cur.get(k) != bas.get(k))
    b = breakdown
    steps = b['simulate_vehicle_steps_per_s']
    # the sweep's vehicle-steps over (start-up + its share of the bare loop per process)
    total = float(seeds * len(PHI.split(',')) * b['run_steps'])
    floor = total / (warm['cpu_s'] + total / (b['jobs'] * b['bare_loop_vehicle_steps_per_cpu_s']))
    # the CPU per vehicle-step a sweep at TARGET_STEPS_PER_S may spend after the start-up
    budget_ns = (total / TARGET_STEPS_PER_S - warm['wall_s']) * b['jobs'] / total * 1e9
    lines += ['', f"where one sweep process's time goes (this tree; the largest chunk of "
              f"{b['chunks']}, {b['chunk_runs']} runs, {b['jobs']} processes):",
              f"import {b['import_s']:.2f} s, load the compiled loop {b['load_compiled_s']:.2f} "
              f"s, plan {b['plan_s']:.2f} s, simulate {b['simulate_s']:.2f} s "
              f"({steps:.3g} vehicle-steps/s), metrics {b['metrics_s']:.2f} s, chunk table "
              f"{b['chunk_table_s']:.2f} s; the sweep's runs + points tables "
              f"({b['sweep_table_runs']} runs) {b['sweep_tables_s']:.2f} s",
              f"CPU time of the same stages: load {b['load_compiled_cpu_s']:.2f} s, simulate "
              f"{b['simulate_cpu_s']:.2f} s ({b['simulate_vehicle_steps_per_cpu_s']:.3g} "
              f"vehicle-steps per CPU s), metrics {b['metrics_cpu_s']:.2f} s "
              f"({b['metrics_vehicle_steps_per_cpu_s']:.3g} per CPU s), chunk table "
              f"{b['chunk_table_cpu_s']:.2f} s; the sweep's tables {b['sweep_tables_cpu_s']:.2f} s",
              f"the fork server's start-up (import sweep.warm, fresh process): "
              f"{warm['cpu_s']:.2f} s CPU, {warm['wall_s']:.2f} s wall (numba's registries "
              f"{'not loaded' if warm['lean'] else 'loaded'}); of it importing numba "
              f"{imports['numba_cpu_s']:.2f} s CPU",
              f"the engine's floor for this sweep: the fork server's start-up, then the closed "
              f"loop alone (no history kept, {b['bare_loop_vehicle_steps_per_cpu_s']:.3g} "
              f"vehicle-steps per CPU s) on {b['jobs']} processes, no metrics, tables or "
              f"scheduling: {floor:.3g} vehicle-steps/s",
              f"the chunk as a sweep process runs it (run_chunk: seed slices, each simulated, "
              f"then its metrics): {b['run_chunk_cpu_s']:.2f} s CPU, "
              f"{1e9 / b['run_chunk_vehicle_steps_per_cpu_s']:.1f} ns per vehicle-step; the "
              f"closed loop alone {1e9 / b['bare_loop_vehicle_steps_per_cpu_s']:.1f} ns",
              f"the 5e7 vehicle-steps/s target for this sweep leaves {budget_ns:.1f} ns of CPU "
              f"per vehicle-step on {b['jobs']} processes after the fork server's start-up "
              f"({warm['wall_s']:.2f} s wall)",
              f"2-process pool to both processes holding the compiled loop: spawn "
              f"{pools['spawn']['start_s']:.2f} s, warm forkserver "
              f"{pools['forkserver']['start_s']:.2f} s",
              f'sweep tables bit for bit against the base: {same_tables}',
              f'reproduce summary.json (without timings) equal to the base: {same_summary} '
              '(a list: the sections that differ)']
    return dict(sweeps=sweeps, reproduce=repro, breakdown=breakdown, pools=pools, warm=warm,
                imports=imports, floor_vehicle_steps_per_s=floor, target_budget_ns=budget_ns,
                figures=fig, identical_tables=same_tables, identical_summary=same_summary,
                load_average=[load0, load1], table='\n'.join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='a smaller sweep, quick reproduce')
    ap.add_argument('--base-dir', help='base tree with its .venv (default $AUV_BENCH_BASE_DIR)')
    ap.add_argument('--rounds', type=int, default=2, help='sweeps per tree (default 2)')
    ap.add_argument('--child', nargs=2, help=argparse.SUPPRESS)   # internal: one measurement
    args = ap.parse_args(argv)
    if args.child:
        mode, arg = args.child
        result = (_breakdown(int(arg)) if mode == 'breakdown' else _warm_start()
                  if mode == 'warm' else _numba_import() if mode == 'numba'
                  else _pool_start(arg))
        print(json.dumps({k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                          for k, v in result.items()}))
        return 0
    if args.rounds < 1:
        ap.error(f'--rounds {args.rounds}: must be >= 1')
    print(run(quick=args.quick, base_dir=args.base_dir, rounds=args.rounds)['table'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
