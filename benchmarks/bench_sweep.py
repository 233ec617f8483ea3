"""``auv-servo sweep`` engines side by side on one sweep: the in-process engine on one and on
two local processes (``--jobs``), a Dask LocalCluster of one and of two workers (loopback),
and, on a small sweep, the chunking of the issue-9 baseline (``--chunk-runs 32``) against the
default chunks. Reports the 2 / 1 speed-ups, the Dask overhead (1 worker against 1 in-process
job, the same single core of work), the chunk memory, and checks that every runs and points
table is bitwise equal. Each sweep runs in a fresh process, as ``auv-servo sweep`` does: each
engine pays its imports and the compiled loop's load once per sweep.

Usage: ``.venv/bin/python benchmarks/bench_sweep.py [--quick] [--rounds R]`` (or via
``make bench``). The full run is a tau x eta sweep of 16 x 16 points x 652 seeds x 60 s = 1.0e9
vehicle-steps per engine and round (3 rounds, each engine once per round, interleaved: about
10 min on a quiet 2-core machine); ``--quick`` is 8 x 4 points x 16 seeds x 20 s. On a shared
virtual machine the same chunk takes 2.6-5 s from minute to minute, so one run of each engine
in turn does not settle a 10 % difference: the ratios are taken within each round and their
median reported.
Targets (issue 9): 2 Dask workers >= 1.7x one; Dask overhead <= 10 % on >= 1e9 steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.sweep.runner import SweepSpec, build_points, sweep
from auv_plant_sim.sweep.memory import batch_malloc
from auv_plant_sim.sweep.plan import history_bytes_per_run, makespan, plan_chunks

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


#: The engines on the big sweep, in a round's order; the next round runs them in reverse, so
#: a drift in the machine's speed over the minutes of a run weighs on each engine alike.
BIG_CASES = (('in-process, 1 job', {}), ('dask, 1 worker', {'workers': 1}),
             ('in-process, 2 jobs', {'jobs': 2}), ('dask, 2 workers', {'workers': 2}))


def _one_case(quick: bool, seeds: int, which: str, chunk_runs: int | None, kw: dict,
              out: Path) -> dict:
    # one sweep in this (fresh) process, as `auv-servo sweep` runs it: the in-process engine
    # gets the CLI's malloc settings and, like each Dask worker, imports the package and loads
    # the compiled loop itself
    small, big = _specs(quick, seeds)
    spec = small if which == 'small' else big
    if chunk_runs is not None:
        spec = dataclasses.replace(spec, chunk_runs=chunk_runs)
    batch_malloc()
    return sweep(spec, out, plots=False, **kw)


def _case_in_own_process(quick: bool, seeds: int, is_small: bool, chunk_runs: int | None,
                         kw: dict, out: Path) -> dict:
    case = dict(quick=quick, seeds=seeds, which='small' if is_small else 'big',
                chunk_runs=chunk_runs, kw=kw, out=str(out))
    proc = subprocess.run([sys.executable, __file__, '--case', json.dumps(case)],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f'bench case {case} failed:\n{proc.stderr[-4000:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _median(values: list[float]) -> float:
    return float(np.median(np.array(values)))


def run(quick: bool = False, seeds: int = 652, rounds: int = 3) -> dict:
    """Run the engines on the sweep (see the module docstring; ``seeds`` per point of the big
    sweep, 652: 1.0e9 vehicle-steps), ``rounds`` times each, interleaved; a dict with a
    ``table``. The ratios are medians over the rounds of the ratios within each round."""
    small, big = _specs(quick, seeds)
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix='bench_sweep_'))
    rows: dict[str, list[dict]] = {}
    tables: dict[str, list[bytes]] = {}
    cases: list[tuple[str, SweepSpec, dict, int | None]] = [
        ('baseline chunks (32 runs), 1 job', small, {}, 32)]
    if quick:
        cases.append(('default chunks, 1 job', small, {}, None))
    for r in range(rounds):
        order = BIG_CASES if r % 2 == 0 else BIG_CASES[::-1]
        cases += [(name, big, kw, None) for name, kw in order]
    try:
        for i, (name, spec, kw, chunk_runs) in enumerate(cases):
            is_small = spec is small
            if chunk_runs is not None:
                spec = dataclasses.replace(spec, chunk_runs=chunk_runs)
            out = tmp / f'{i}_' / name.replace(' ', '_').replace(',', '')
            t0 = time.perf_counter()
            s = _case_in_own_process(quick, seeds, is_small, chunk_runs, kw, out)
            rows.setdefault(name, []).append(dict(
                wall_s=s['wall_time_s'], total_s=time.perf_counter() - t0,
                start_s=s['engine'].get('start_s', 0.0), vehicle_steps=s['vehicle_steps'],
                vehicle_steps_per_s=s['vehicle_steps_per_s'], chunks=s['chunks'],
                chunk_runs=s['chunk_runs'], largest_chunk_runs=s['largest_chunk_runs'],
                busiest_share=_busiest_share(spec, s),
                sweep='small' if spec.duration_s == small.duration_s and
                spec.seeds == small.seeds else 'big'))
            tables.setdefault(rows[name][-1]['sweep'], []).append(b''.join(_tables(out)))
            shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    identical = all(t == ts[0] for ts in tables.values() for t in ts)
    one, two = rows['dask, 1 worker'], rows['dask, 2 workers']
    ip1, ip2 = rows['in-process, 1 job'], rows['in-process, 2 jobs']
    n = len(one)
    speedups = [one[i]['wall_s'] / two[i]['wall_s'] for i in range(n)]
    overheads = [one[i]['wall_s'] / ip1[i]['wall_s'] - 1.0 for i in range(n)]
    speedups_run = [(one[i]['wall_s'] - one[i]['start_s']) / (two[i]['wall_s'] - two[i]['start_s'])
                    for i in range(n)]
    overheads_run = [(one[i]['wall_s'] - one[i]['start_s']) / ip1[i]['wall_s'] - 1.0
                     for i in range(n)]
    jobs_speedups = [ip1[i]['wall_s'] / ip2[i]['wall_s'] for i in range(n)]
    speedup, overhead = _median(speedups), _median(overheads)
    base = rows['baseline chunks (32 runs), 1 job'][0]
    new = rows.get('default chunks, 1 job', ip1)[0]
    chunk_gain = new['vehicle_steps_per_s'] / base['vehicle_steps_per_s']
    sc = load_scenario('paper_step').replace(duration_s=big.duration_s)
    rows_t = int(round(sc.duration_s * sc.plant_rate_hz)) + 1
    mem_new = history_bytes_per_run(sc) * ip1[0]['chunk_runs']
    mem_old = 15 * 8 * rows_t * ip1[0]['chunk_runs']
    load1 = os.getloadavg()[0]

    def each(values: list[float], pct: bool = False) -> str:
        return ', '.join(f'{100 * v:+.1f} %' if pct else f'{v:.2f}x' for v in values)

    lines = [f'command: {COMMAND}' + (' --quick' if quick else '')
             + (f' --seeds {seeds}' if seeds != 652 and not quick else '')
             + (f' --rounds {rounds}' if rounds != 3 else ''),
             f'1-min load average: {load0:.1f} at the start, {load1:.1f} at the end, on '
             f'{os.cpu_count()} cores (other processes share them: compare ratios); '
             f'{rounds} round(s) of the big sweep, each engine once per round, the order '
             'reversed every other round', '',
             '| engine | sweep | vehicle-steps | chunks x largest | wall s per round | '
             'of it start s | vehicle-steps/s per round |', '|---|---|---|---|---|---|---|']
    def per_round(rs: list[dict], key: str, fmt: str) -> str:
        return ' / '.join(format(x[key], fmt) for x in rs)

    for name, rs in rows.items():
        r = rs[0]
        lines.append(f"| {name} | {r['sweep']} | {r['vehicle_steps']:.3g} | {r['chunks']} x "
                     f"{r['largest_chunk_runs']} | {per_round(rs, 'wall_s', '.2f')} | "
                     f"{per_round(rs, 'start_s', '.2f')} | "
                     f"{per_round(rs, 'vehicle_steps_per_s', '.3g')} |")
    lines += ['',
              f'default chunks / baseline 32-run chunks (1 job): {chunk_gain:.1f}x vehicle-steps/s',
              f'in-process 2 jobs / 1 job: median {_median(jobs_speedups):.2f}x '
              f'(rounds: {each(jobs_speedups)})',
              f"busiest of 2 processes' share of the runs: {ip2[0]['busiest_share']:.0%} with "
              f"the 2-process plan, {ip1[0]['busiest_share']:.0%} with the 1-process plan "
              '(50 %: even; the 2 / 1 speed-up is at most 1 / share)',
              f'Dask 2 workers / 1 worker: median {speedup:.2f}x (target >= 1.7x; rounds: '
              f'{each(speedups)}), {_median(speedups_run):.2f}x without cluster start-up',
              f'Dask 1 worker vs in-process 1 job: median {100 * overhead:+.1f} % (target <= 10 %;'
              f' rounds: {each(overheads, True)}), {100 * _median(overheads_run):+.1f} % '
              'without cluster start-up',
              f'chunk histories: {mem_new / 2 ** 20:.0f} MB for {ip1[0]["chunk_runs"]} runs '
              f'({history_bytes_per_run(sc)} B/run; all 15 histories: '
              f'{mem_old / 2 ** 20:.0f} MB)',
              f'runs and points tables bitwise identical across engines and rounds: {identical}']
    return dict(rows=rows, speedup_2_vs_1=speedup, dask_overhead=overhead,
                speedups_2_vs_1=speedups, dask_overheads=overheads,
                speedup_2_vs_1_without_start=_median(speedups_run),
                dask_overhead_without_start=_median(overheads_run),
                jobs_speedup=_median(jobs_speedups), chunk_gain=chunk_gain,
                busiest_share=ip2[0]['busiest_share'], load_average=[load0, load1],
                identical_tables=identical, table='\n'.join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='the small sweep only (~1e6 steps)')
    ap.add_argument('--seeds', type=int, default=652,
                    help='seeds per point of the 16 x 16-point sweep (default 652: 1.0e9 steps)')
    ap.add_argument('--rounds', type=int, default=3,
                    help='times each engine runs the big sweep, interleaved (default 3); the '
                    'ratios are medians over rounds')
    ap.add_argument('--case', help=argparse.SUPPRESS)   # internal: one sweep, summary on stdout
    args = ap.parse_args(argv)
    if args.case:
        c = json.loads(args.case)
        summary = _one_case(c['quick'], c['seeds'], c['which'], c['chunk_runs'], c['kw'],
                            Path(c['out']))
        print(json.dumps(summary))
        return 0
    if args.rounds < 1:
        ap.error(f'--rounds {args.rounds}: must be >= 1')
    print(run(quick=args.quick, seeds=args.seeds, rounds=args.rounds)['table'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
