"""``auv-servo sweep`` engines side by side on one sweep: in-process, a Dask LocalCluster of one
worker and of two workers (loopback). Reports the 2-worker / 1-worker speed-up and the Dask
overhead (1 worker against in-process, the same single core of work), and checks the three
runs tables are bitwise equal.

Usage: ``.venv/bin/python benchmarks/bench_sweep.py`` (or via ``make bench``).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from auv_plant_sim.sweep import SweepSpec, sweep

COMMAND = '.venv/bin/python benchmarks/bench_sweep.py'


def run(quick: bool = False) -> dict:
    """A tau x eta sweep (8 x 4 points x 16 seeds x 60 s, 3.1e7 vehicle-steps; quick: 20 s)."""
    duration = 20.0 if quick else 60.0
    spec = SweepSpec(scenario='paper_step',
                     grid=(('plant.tau', (0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4)),
                           ('controller.eta', (0.1524, 0.3048, 0.6096, 0.9144))),
                     seeds=16, duration_s=duration, window_s=duration / 6, chunk_runs=32)
    tmp = Path(tempfile.mkdtemp(prefix='bench_sweep_'))
    rows = {}
    try:
        for name, kw in (('in-process', {}), ('dask 1 worker', {'workers': 1}),
                         ('dask 2 workers', {'workers': 2})):
            s = sweep(spec, tmp / name.replace(' ', '_'), plots=False, **kw)
            rows[name] = dict(wall_s=s['wall_time_s'], start_s=s['engine'].get('start_s', 0.0),
                              vehicle_steps=s['vehicle_steps'],
                              vehicle_steps_per_s=s['vehicle_steps_per_s'], chunks=s['chunks'])
        tables = [(tmp / n.replace(' ', '_') / 'runs.parquet').read_bytes() for n in rows]
        identical = all(t == tables[0] for t in tables)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    speedup = rows['dask 1 worker']['wall_s'] / rows['dask 2 workers']['wall_s']
    overhead = rows['dask 1 worker']['wall_s'] / rows['in-process']['wall_s'] - 1.0
    one, two = rows['dask 1 worker'], rows['dask 2 workers']
    overhead_run = (one['wall_s'] - one['start_s']) / rows['in-process']['wall_s'] - 1.0
    speedup_run = (one['wall_s'] - one['start_s']) / (two['wall_s'] - two['start_s'])
    load = os.getloadavg()[0]
    lines = [f'command: {COMMAND}' + (' (quick)' if quick else ''),
             f'{"engine":<15} {"wall s":>8} {"of it start s":>14} {"vehicle-steps/s":>16} '
             f'{"chunks":>7}']
    for name, r in rows.items():
        lines.append(f'{name:<15} {r["wall_s"]:>8.2f} {r["start_s"]:>14.2f} '
                     f'{r["vehicle_steps_per_s"]:>16.3g} {r["chunks"]:>7d}')
    lines.append(f'2 workers / 1 worker speed-up {speedup:.2f}x (target >= 1.7x); Dask overhead '
                 f'vs in-process {100 * overhead:+.1f} % (target <= 10 %); '
                 f'runs tables bitwise identical: {identical}')
    lines.append(f'without cluster start-up: speed-up {speedup_run:.2f}x, overhead '
                 f'{100 * overhead_run:+.1f} %; 1-min load average at the end {load:.1f} '
                 f'on {os.cpu_count()} cores')
    return dict(rows=rows, speedup_2_vs_1=speedup, dask_overhead=overhead,
                speedup_2_vs_1_without_start=speedup_run,
                dask_overhead_without_start=overhead_run, load_average=load,
                identical_tables=identical, table='\n'.join(lines))


if __name__ == '__main__':
    print(run()['table'])
