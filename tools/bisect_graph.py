"""Which commits slowed the node graph: the default scenario through the graph (EventsExecutor,
no bag or, with ``--record``, recording every graph topic; sim time) at several commits, side
by side, in interleaved rounds, wall and CPU time (``time.process_time`` of each run).

Each commit is checked out once as a detached git worktree under ``--work-dir`` and run in a
fresh subprocess of one Python (default: this venv's) with that checkout's three ``src/``
packages first on ``PYTHONPATH``, so only the project code differs between the columns (the
pinned dependencies only gained packages after e562f81). ``--python`` adds a control: the base
commit under another venv (e.g. the base revision's own ``.venv``).

Usage::

    .venv/bin/python tools/bisect_graph.py [--rounds 3] [--record] [--profile REV] REV ...

The first REV is the base of the ratios (wall time of base / wall time of REV: > 1 is faster).
``--profile REV`` also prints that commit's cProfile of one run, sorted by tottime.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKGS = ('auv_msgs_util', 'auv_plant_sim', 'auv_sonar_servo')

# run in the child: the revision's own run_graph (auv_plant_sim after the split, auv_sonar_servo
# before), its default scenario, EventsExecutor, no bag
CHILD = r'''
import json, os, sys
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
import importlib
pkg = sys.argv[1]
run_graph = importlib.import_module(pkg + '.run_graph')
closed_loop = importlib.import_module(pkg + '.closed_loop')
name = getattr(run_graph, 'DEFAULT_SCENARIO', 'paper_step')
sc = closed_loop.load_scenario(name)
repeats, profile, record = int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == '1'
import shutil, tempfile
from pathlib import Path
if profile:
    import cProfile, pstats
    pr = cProfile.Profile()
    pr.enable()
import time
runs = []
for _ in range(repeats):
    tmp = Path(tempfile.mkdtemp(prefix='bisect_graph_'))
    c0 = time.process_time()       # CPU of all threads: far less load-sensitive than wall
    m = dict(run_graph.run_scenario(sc, executor='events',
                                    record_dir=tmp / 'bag' if record else None).metrics)
    m['cpu_s'] = time.process_time() - c0
    shutil.rmtree(tmp, ignore_errors=True)
    runs.append(m)
if profile:
    pr.disable()
    pstats.Stats(pr, stream=sys.stderr).sort_stats('tottime').print_stats(profile)
m = min(runs, key=lambda m: m['wall_time_s'])   # the fastest of the in-process repeats
m['cpu_s'] = min(r['cpu_s'] for r in runs)
print('RESULT ' + json.dumps(dict(module=run_graph.__file__, scenario=name,
      sim_s=m['duration_s'], wall_s=m['wall_time_s'], rtf=m['real_time_factor'],
      cpu_s=m['cpu_s'],
      final_error_m=m['final_error_m'])))
'''


def checkout(rev: str, work_dir: Path) -> tuple[str, Path]:
    """Return ``(full sha, path)`` of a detached worktree of ``rev`` (created once)."""
    sha = subprocess.check_output(['git', '-C', str(ROOT), 'rev-parse', rev], text=True).strip()
    path = work_dir / sha[:10]
    if not (path / 'src').is_dir():
        subprocess.run(['git', '-C', str(ROOT), 'worktree', 'add', '--detach', '-f', str(path),
                        sha], check=True, stdout=subprocess.DEVNULL)
    return sha, path


def run_once(python: str, tree: Path, repeats: int, profile_lines: int = 0,
             record: bool = False) -> dict:
    """``repeats`` graph runs of ``tree``'s code in one ``python`` process; the fastest
    (``record``: each recording every graph topic into a bag)."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(str(tree / 'src' / p) for p in PKGS)
    env['AMENT_PREFIX_PATH'] = str(Path(python).resolve().parents[1])
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # run_graph lives in auv_plant_sim after the split (173456e), in auv_sonar_servo before
    pkg = ('auv_plant_sim' if (tree / 'src/auv_plant_sim/auv_plant_sim/graph/run.py').is_file()
           else 'auv_sonar_servo')
    args = [python, '-c', CHILD, pkg, str(repeats), str(profile_lines), str(int(record))]
    proc = subprocess.run(args, env=env, cwd=tree, capture_output=True, text=True,
                          timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f'{tree}: exit {proc.returncode}\n{proc.stderr[-3000:]}')
    if profile_lines:
        print(proc.stderr)
    line = [x for x in proc.stdout.splitlines() if x.startswith('RESULT ')][-1]
    result = json.loads(line[len('RESULT '):])
    if not result['module'].startswith(str(tree)):
        raise RuntimeError(f'{tree}: imported {result["module"]} (PYTHONPATH not first)')
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('revs', nargs='+', help='commits; the first is the base of the ratios')
    ap.add_argument('--rounds', type=int, default=3, help='interleaved rounds (default 3)')
    ap.add_argument('--in-process', type=int, default=3,
                    help='graph runs per subprocess, the fastest kept (default 3)')
    ap.add_argument('--work-dir', default=str(Path(tempfile.gettempdir()) / 'bisect_graph'),
                    help='where the detached worktrees go (reused)')
    ap.add_argument('--python', default=None,
                    help='also run the base commit under this Python (a venv control)')
    ap.add_argument('--profile', action='append', default=[],
                    help='print cProfile (tottime) of one run of this REV')
    ap.add_argument('--record', action='store_true',
                    help='each run records every graph topic into a bag (as auv-servo run)')
    ap.add_argument('--out', default='out/bench/bisect_graph.json')
    args = ap.parse_args(argv)
    work = Path(args.work_dir)
    work.mkdir(parents=True, exist_ok=True)
    cols = []      # (label, python, tree)
    for rev in args.revs:
        sha, tree = checkout(rev, work)
        subject = subprocess.check_output(['git', '-C', str(ROOT), 'log', '-1', '--format=%s',
                                           sha], text=True).strip()
        cols.append(dict(rev=sha[:7], subject=subject, python=sys.executable, tree=tree))
    if args.python:
        cols.insert(1, dict(cols[0], rev=cols[0]['rev'] + '*',
                            subject=f'(base under {args.python})', python=args.python))
    for col in cols:
        col['runs'] = []
    for k in range(args.rounds):
        for col in (cols if k % 2 == 0 else cols[::-1]):  # alternate the order per round
            r = run_once(col['python'], col['tree'], args.in_process, record=args.record)
            col['runs'].append(r)
            print(f'round {k + 1} {col["rev"]:<8} RTF {r["rtf"]:6.1f}x wall {r["wall_s"]:.2f} s'
                  f' CPU {r["cpu_s"]:.2f} s', flush=True)
    base_wall = min(r['wall_s'] for r in cols[0]['runs'])
    base_cpu = min(r['cpu_s'] for r in cols[0]['runs'])
    print(f'\n{"rev":<8} {"best RTF":>8} {"median":>7} {"base/rev":>8} {"CPU s":>6} '
          f'{"base/rev":>8} {"final err m":>12}  subject')
    for col in cols:
        walls = [r['wall_s'] for r in col['runs']]
        best = min(col['runs'], key=lambda r: r['wall_s'])
        med = statistics.median(r['rtf'] for r in col['runs'])
        col['best_rtf'] = best['rtf']
        col['ratio_to_base'] = base_wall / min(walls)
        col['best_cpu_s'] = min(r['cpu_s'] for r in col['runs'])
        col['cpu_ratio_to_base'] = base_cpu / col['best_cpu_s']
        print(f'{col["rev"]:<8} {best["rtf"]:7.1f}x {med:6.1f}x {col["ratio_to_base"]:7.2f}x '
              f'{col["best_cpu_s"]:6.2f} {col["cpu_ratio_to_base"]:7.2f}x '
              f'{best["final_error_m"]:+12.6f}  {col["subject"][:50]}')
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps([{k: (str(v) if isinstance(v, Path) else v)
                                for k, v in c.items()} for c in cols], indent=2) + '\n')
    print(f'wrote {out}')
    for rev in args.profile:
        sha, tree = checkout(rev, work)
        print(f'\n== cProfile of {sha[:7]} (tottime) ==')
        run_once(sys.executable, tree, 1, profile_lines=35, record=args.record)
    return 0


if __name__ == '__main__':
    sys.exit(main())
