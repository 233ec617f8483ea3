"""``auv-servo tune`` end to end, as the command runs it (one fresh process: imports, the
compiled loop's load, the search, the held-out check, the node-graph run of the pick, the
outputs): wall time of the whole tune and of its search, trials per second, and the held-out
figures of the defaults and the pick (stable fraction, IAE, late propeller std, time in
saturation).

Usage: ``.venv/bin/python benchmarks/bench_tune.py [--quick]`` (or via ``make bench``). The
full run is the issue's figure: ``paper_tau`` with ``plant.tau`` uniform in [0.5, 1.5] s and
``plant.current`` within +-50 % of the paper's -1.2192 m/s, tuning eta, phi, lambda1 and
lambda2, 200 trials x 64 plant samples x 1 seed x 120 s (12,800 runs of 12,000 steps), held
out on 64 fresh samples x 2 fresh seeds, on two local processes (``--jobs 2``); ``--quick``
is 24 trials x 8 samples x 60 s.
Target: the full tune finishes in <= 10 min on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COMMAND = '.venv/bin/python benchmarks/bench_tune.py'
TARGET_S = 600.0
ROOT = Path(__file__).resolve().parents[1]


def tune_argv(quick: bool, out: Path) -> list[str]:
    """The ``auv-servo tune`` command line of the benchmark."""
    trials, samples, duration = (24, 8, 60) if quick else (200, 64, 120)
    return ['tune', '--scenario', 'paper_tau',
            '--tune', 'controller.eta=0.05:2:log', '--tune', 'controller.phi=0.05:2:log',
            '--tune', 'controller.lambda1=0.1:3:log', '--tune', 'controller.lambda2=0:3',
            '--uncertain', 'plant.tau=0.5:1.5', '--uncertain', 'plant.current=-1.8288:-0.6096',
            '--trials', str(trials), '--samples', str(samples), '--seeds', '1',
            '--duration', str(duration), '--held-out-samples', '64' if not quick else '16',
            '--held-out-seeds', '2', '--jobs', '2', '--out', str(out)]


def run(quick: bool = False) -> dict:
    """Run the tune once in its own process; a dict with a ``table``."""
    tmp = Path(tempfile.mkdtemp(prefix='bench_tune_'))
    out = tmp / 'tune'
    argv = tune_argv(quick, out)
    exe = Path(sys.executable).with_name('auv-servo')
    load0 = os.getloadavg()[0]
    try:
        t0 = time.perf_counter()
        proc = subprocess.run([str(exe), *argv], capture_output=True, text=True, cwd=ROOT,
                              timeout=3600)
        wall = time.perf_counter() - t0
        if proc.returncode not in (0, 1):
            raise RuntimeError(f'auv-servo tune exited {proc.returncode}: {proc.stderr[-2000:]}')
        report = json.loads((out / 'report.json').read_text())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    search = report['search']
    base, tuned = report['baseline'], report['tuned'] or {}
    rows = [('command', 'auv-servo ' + ' '.join(a if ' ' not in a else repr(a)
                                              for a in argv[:-2])),
            ('wall time, whole tune', f'{wall:.1f} s (target <= {TARGET_S:.0f} s)'),
            ('wall time, search', f"{search['wall_time_s']:.1f} s, "
                                  f"{search['trials'] / search['wall_time_s']:.2f} trials/s"),
            ('runs in the search', f"{search['trials'] * search['samples'] * search['seeds']}"),
            ('feasible trials', f"{search['feasible_trials']} of {search['trials']}"),
            ('held out', f"{report['held_out']['samples']} samples x "
                         f"{report['held_out']['seeds']} seeds x "
                         f"{report['held_out']['duration_s']:g} s"),
            ('defaults: stable, IAE, chatter, saturated',
             f"{base['fraction_stable']:.1%}, {base['iae_m_s']:.2f} m s, "
             f"{base['late_propeller_std_rad_s']:.1f} rad/s, "
             f"{base['saturation_fraction']:.1%} of the control ticks"),
            ('pick: stable, IAE, chatter, saturated',
             f"{tuned.get('fraction_stable', float('nan')):.1%}, "
             f"{tuned.get('iae_m_s', float('nan')):.2f} m s, "
             f"{tuned.get('late_propeller_std_rad_s', float('nan')):.1f} rad/s, "
             f"{tuned.get('saturation_fraction', float('nan')):.1%} of the control ticks"),
            ('pick', ', '.join(f'{k} = {v:.4g}' for k, v in (report['pick'] or {}).items())),
            ('load average at start', f'{load0:.2f}')]
    width = max(len(k) for k, _ in rows)
    table = '\n'.join(f'{k:<{width}}  {v}' for k, v in rows)
    return dict(table=table, quick=quick, wall_s=wall, search_s=search['wall_time_s'],
                target_s=TARGET_S, within_target=wall <= TARGET_S, trials=search['trials'],
                samples=search['samples'], seeds=search['seeds'],
                held_out=report['held_out'], baseline=base, tuned=report['tuned'],
                pick=report['pick'], graph_check=report['graph_check'], load_average=load0,
                command=COMMAND + (' --quick' if quick else ''))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='24 trials x 8 samples x 60 s')
    args = ap.parse_args(argv)
    result = run(quick=args.quick)
    print(result['table'])
    return 0 if result['within_target'] or args.quick else 1


if __name__ == '__main__':
    sys.exit(main())
