"""``auv-servo sweep`` engines side by side on one sweep: the in-process engine on one and on
two local processes (``--jobs``), a Dask LocalCluster of one and of two workers (loopback),
and, on a small sweep, the chunking of the issue-9 baseline (``--chunk-runs 32``) against the
default chunks. Reports the 2 / 1 speed-ups, the Dask overhead (1 worker against 1 in-process
job, the same single core of work), the chunk memory, and checks that every runs and points
table is bitwise equal.

Usage: ``.venv/bin/python benchmarks/bench_sweep.py [--quick]`` (or via ``make bench``).
The full run is a tau x eta sweep of 16 x 16 points x 652 seeds x 60 s = 1.0e9 vehicle-steps
(about 10 min on a quiet 2-core machine); ``--quick`` is 8 x 4 points x 16 seeds x 20 s.
Targets (issue 9): 2 Dask workers >= 1.7x one; Dask overhead <= 10 % on >= 1e9 steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from auv_plant_sim.closed_loop import load_scenario
from auv_plant_sim.sweep import SweepSpec, build_points, sweep
from auv_plant_sim.sweep_engines import batch_malloc
from auv_plant_sim.sweep_plan import history_bytes_per_run, makespan, plan_chunks

COMMAND = '.venv/bin/python benchmarks/bench_sweep.py'


def _specs(quick: bool, seeds: int = 652) -> tuple[SweepSpec, SweepSpec]:
    small = SweepSpec(scenario='paper_step',
                      grid=(('plant.tau', (0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4)),
                            ('controller.eta', (0.1524, 0.3048, 0.6096, 0.9144))),
                      seeds=16, duration_s=20.0, window_s=20.0 / 6)
    if quick:
        return small, small
    big = SweepSpec(scenario='paper_step',
                    grid=(('plant.tau', tuple(float(v) for v in np.linspace(0.0, 1.5, 16))),
                          ('controller.eta',
                           tuple(float(v) for v in np.linspace(0.1524, 0.9144, 16)))),
                    seeds=seeds, duration_s=60.0, window_s=10.0)
    return small, big


def _tables(path: Path) -> list[bytes]:
    return [(path / name).read_bytes() for name in ('runs.parquet', 'points.parquet')]


def _busiest_share(spec: SweepSpec, summary: dict) -> float:
    # the fraction of the runs the busiest of 2 processes computes with the sweep's plan
    # (chunks handed out largest first; 0.5 is an even split, 1.0 one process idle)
    _, rows = build_points(spec)
    chunks = plan_chunks(spec, rows, summary['chunk_runs'], summary['plan_parallel'])
    return makespan([c.runs for c in chunks], 2) / summary['runs']


def run(quick: bool = False, seeds: int = 652) -> dict:
    """Run the engines on the sweep (see the module docstring; ``seeds`` per point of the big
    sweep, 652: 1.0e9 vehicle-steps); a dict with a ``table``."""
    small, big = _specs(quick, seeds)
    batch_malloc()      # the in-process engine runs in this process, as in `auv-servo sweep`
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix='bench_sweep_'))
    rows: dict[str, dict] = {}
    tables: dict[str, list[bytes]] = {}
    cases = [('baseline chunks (32 runs), 1 job', small, {}, 32),
             ('default chunks, 1 job', small, {}, None)]
    if not quick:
        cases = cases[:1]
    cases += [('in-process, 1 job', big, {}, None), ('in-process, 2 jobs', big, {'jobs': 2}, None),
              ('dask, 1 worker', big, {'workers': 1}, None),
              ('dask, 2 workers', big, {'workers': 2}, None)]
    try:
        for name, spec, kw, chunk_runs in cases:
            if chunk_runs is not None:
                spec = dataclasses.replace(spec, chunk_runs=chunk_runs)
            out = tmp / name.replace(' ', '_').replace(',', '')
            t0 = time.perf_counter()
            s = sweep(spec, out, plots=False, **kw)
            rows[name] = dict(wall_s=s['wall_time_s'], total_s=time.perf_counter() - t0,
                              start_s=s['engine'].get('start_s', 0.0),
                              vehicle_steps=s['vehicle_steps'],
                              vehicle_steps_per_s=s['vehicle_steps_per_s'], chunks=s['chunks'],
                              chunk_runs=s['chunk_runs'],
                              largest_chunk_runs=s['largest_chunk_runs'],
                              busiest_share=_busiest_share(spec, s),
                              sweep='small' if spec.duration_s == small.duration_s and
                              spec.seeds == small.seeds else 'big')
            tables[name] = _tables(out)
            shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    by_sweep: dict[str, list[str]] = {}
    for name, r in rows.items():
        by_sweep.setdefault(r['sweep'], []).append(name)
    identical = all(tables[n] == tables[names[0]] for names in by_sweep.values() for n in names)
    one, two = rows['dask, 1 worker'], rows['dask, 2 workers']
    ip1, ip2 = rows['in-process, 1 job'], rows['in-process, 2 jobs']
    speedup = one['wall_s'] / two['wall_s']
    overhead = one['wall_s'] / ip1['wall_s'] - 1.0
    speedup_run = (one['wall_s'] - one['start_s']) / (two['wall_s'] - two['start_s'])
    overhead_run = (one['wall_s'] - one['start_s']) / ip1['wall_s'] - 1.0
    jobs_speedup = ip1['wall_s'] / ip2['wall_s']
    base = rows['baseline chunks (32 runs), 1 job']
    new = rows.get('default chunks, 1 job', ip1)
    chunk_gain = new['vehicle_steps_per_s'] / base['vehicle_steps_per_s']
    sc = load_scenario('paper_step').replace(duration_s=big.duration_s)
    rows_t = int(round(sc.duration_s * sc.plant_rate_hz)) + 1
    mem_new = history_bytes_per_run(sc) * ip1['chunk_runs']
    mem_old = 15 * 8 * rows_t * ip1['chunk_runs']
    load1 = os.getloadavg()[0]
    lines = [f'command: {COMMAND}' + (' --quick' if quick else '')
             + (f' --seeds {seeds}' if seeds != 652 and not quick else ''),
             f'1-min load average: {load0:.1f} at the start, {load1:.1f} at the end, on '
             f'{os.cpu_count()} cores (other processes share them: compare ratios)', '',
             '| engine | sweep | vehicle-steps | chunks x largest | wall s | of it start s | '
             'vehicle-steps/s |', '|---|---|---|---|---|---|---|']
    for name, r in rows.items():
        lines.append(f"| {name} | {r['sweep']} | {r['vehicle_steps']:.3g} | {r['chunks']} x "
                     f"{r['largest_chunk_runs']} | {r['wall_s']:.2f} | {r['start_s']:.2f} | "
                     f"{r['vehicle_steps_per_s']:.3g} |")
    lines += ['',
              f'default chunks / baseline 32-run chunks (1 job): {chunk_gain:.1f}x vehicle-steps/s',
              f'in-process 2 jobs / 1 job: {jobs_speedup:.2f}x',
              f"busiest of 2 processes' share of the runs: {ip2['busiest_share']:.0%} with the "
              f"2-process plan, {ip1['busiest_share']:.0%} with the 1-process plan "
              '(50 %: even; the 2 / 1 speed-up is at most 1 / share)',
              f'Dask 2 workers / 1 worker: {speedup:.2f}x (target >= 1.7x), {speedup_run:.2f}x '
              'without cluster start-up',
              f'Dask 1 worker vs in-process 1 job: {100 * overhead:+.1f} % (target <= 10 %), '
              f'{100 * overhead_run:+.1f} % without cluster start-up',
              f'chunk histories: {mem_new / 2 ** 20:.0f} MB for {ip1["chunk_runs"]} runs '
              f'({history_bytes_per_run(sc)} B/run; all 15 histories: '
              f'{mem_old / 2 ** 20:.0f} MB)',
              f'runs and points tables bitwise identical across engines: {identical}']
    return dict(rows=rows, speedup_2_vs_1=speedup, dask_overhead=overhead,
                speedup_2_vs_1_without_start=speedup_run,
                dask_overhead_without_start=overhead_run, jobs_speedup=jobs_speedup,
                chunk_gain=chunk_gain, busiest_share=ip2['busiest_share'],
                load_average=[load0, load1],
                identical_tables=identical, table='\n'.join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='the small sweep only (~1e6 steps)')
    ap.add_argument('--seeds', type=int, default=652,
                    help='seeds per point of the 16 x 16-point sweep (default 652: 1.0e9 steps)')
    args = ap.parse_args(argv)
    print(run(quick=args.quick, seeds=args.seeds)['table'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
