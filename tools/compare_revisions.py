"""Before/after a refactor: the benchmark figures and ``make demo``'s figures of a base revision
and of the current tree, measured side by side in one run.

The base revision (default e562f81, the end of session 1, before issue 8) is checked out as a
detached git worktree with its own venv (its Makefile's ``make setup``); ``--base-dir`` keeps
and reuses that worktree so a second run skips the setup. Every ``benchmarks/bench_*.py``
present in both revisions runs in a fresh subprocess of the matching venv (``runpy`` of the
module, ``run(quick)``, the returned dict read back as JSON), interleaved base, current, base,
current ... so load drifts hit both; ``make demo`` runs the same way. The figures of each
module are picked out by :data:`EXTRACTORS` (a figure one revision lacks is listed as n/a).
Of repeated runs the best value is kept (the fastest, as in bench_graph).

Usage::

    .venv/bin/python tools/compare_revisions.py [--base REV] [--base-dir DIR]
        [--quick] [--repeats N] [--only bench_graph,demo] [--out out/bench/compare.json]
    .venv/bin/python tools/compare_revisions.py --retable out/bench/compare.json

Prints one table (figure, unit, base, current, current/base, verdict with the direction of
"better") and writes it with every raw value to ``out/bench/compare.json``. Wall-clock figures
on a shared machine are only comparable as these side-by-side ratios; a timing figure within
``TIMING_TOL`` of the base counts as same, a deterministic one (errors, counts) within 1e-9.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

RUN_ALL = Path(__file__).resolve().parents[1] / 'benchmarks' / 'run_all.py'
sys.path.insert(0, str(RUN_ALL.parent))
from run_all import jsonable  # noqa: E402  (one copy, also used by the child below)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BASE = 'e562f81'
TIMING_TOL = 0.10     # |ratio - 1| within this is "same" for wall-clock figures
EXACT_TOL = 1e-9      # relative, for deterministic figures (errors, counts)

# a figure: (name, unit, better, kind, value); better is 'higher', 'lower' or 'lower_abs'
# (smaller magnitude, e.g. a signed final error); kind 'timing' or 'exact'
Figure = tuple[str, str, str, str, float | None]

CHILD = r'''
import json, runpy, sys
jsonable = runpy.run_path(sys.argv[3])['jsonable']     # the current tree's run_all.jsonable
mod = runpy.run_path(sys.argv[1], run_name='_compare_' + sys.argv[1].rsplit('/', 1)[-1][:-3])
res = mod['run'](quick=sys.argv[2] == '1')
print('\nCOMPARE_RESULT ' + json.dumps(jsonable(res)), flush=True)
'''


# ---------------------------------------------------------------------------------------------
# figures of each module (the result dicts of both revisions; keys that moved are handled here)

def _num(v: Any) -> float | None:
    if isinstance(v, bool) or v is None:
        return None if v is None else float(v)
    if isinstance(v, (int, float)):
        return float(v)
    try:
        return float(v)          # 'inf' / 'nan' written as strings
    except (TypeError, ValueError):
        return None


def _cores(r: dict) -> list[Figure]:
    out: list[Figure] = []
    for row in r.get('closed_loop', []):
        case = row['case'].replace('closed loop, ', '')
        out.append((f'cores: batch closed loop, {case}', 'veh-steps/s', 'higher', 'timing',
                    _num(row.get('batch_vehicle_steps_per_s'))))
        out.append((f'cores: scalar closed loop, {case}', 'veh-steps/s', 'higher', 'timing',
                    _num(row.get('scalar_vehicle_steps_per_s'))))
    e = r.get('estimator', {})
    out += [('cores: RangeEstimator step', 'us', 'lower', 'timing',
             _num(e.get('ours_us_per_update'))),
            ('cores: filterpy step (control, not project code)', 'us', 'lower', 'timing',
             _num(e.get('filterpy_us_per_update'))),
            ('cores: RangeEstimator / filterpy', 'ratio', 'lower', 'timing',
             _num(e.get('ratio_ours_over_filterpy')))]
    return out


def _graph(r: dict) -> list[Figure]:
    out: list[Figure] = []
    for row in r.get('rows', []):
        rec = row.get('recording')
        if 'shipped_recording' in row:   # bench_graph since the drained recorder
            bag = ('no bag' if not rec else 'bag' if row['shipped_recording']
                   else f'bag ({rec})')
        else:                            # before: recording on the executor was shipped
            bag = {False: 'no bag', True: 'bag', 'same': 'bag', None: 'no bag'}.get(
                rec, f'bag ({rec})')
        label = f'graph: {row["executor"]}, {bag}'
        out.append((f'{label}, real-time factor', 'x', 'higher', 'timing',
                    _num(row.get('real_time_factor'))))
        out.append((f'{label}, final error', 'm', 'lower_abs', 'exact',
                    _num(row.get('final_error_m'))))
    return out


def _analysis(r: dict) -> list[Figure]:
    return [('analysis: write synthetic bag', 's', 'lower', 'timing', _num(r.get('write_s'))),
            ('analysis: analyze_bag metrics', 's', 'lower', 'timing', _num(r.get('analyze_s'))),
            ('analysis: analyze_bag + plots', 's', 'lower', 'timing',
             _num(r.get('analyze_with_plots_s')))]


def _recorder(r: dict) -> list[Figure]:
    w, ros, hz = r.get('writer', {}), r.get('ros_path', {}), r.get('at_100hz', {})
    return [('recorder: Rosbag2Writer', 'msg/s', 'higher', 'timing', _num(w.get('msg_per_s'))),
            ('recorder: bytes per message on disk', 'B', 'lower', 'exact',
             _num(w.get('bytes_per_msg_on_disk'))),
            ('recorder: rclpy pub -> writer', 'msg/s', 'higher', 'timing',
             _num(ros.get('msg_per_s'))),
            ('recorder: dropped at 100 Hz', 'msgs', 'lower', 'exact', _num(hz.get('dropped')))]


def _latency(r: dict) -> list[Figure]:
    out: list[Figure] = []
    for row in r.get('rows', []):
        t = f'latency ({row["trigger"]})'
        for key, name in (('hop1_p50_ms', 'sonar->estimate p50'),
                          ('hop1_p99_ms', 'sonar->estimate p99'),
                          ('hop2_p50_ms', 'estimate->command p50'),
                          ('hop2_p99_ms', 'estimate->command p99'),
                          ('age_p99_ms', 'data age p99'), ('jitter_p99_ms', 'jitter p99')):
            out.append((f'{t}: {name}', 'ms', 'lower', 'timing', _num(row.get(key))))
        out.append((f'{t}: periods > 1.5x', 'count', 'lower', 'timing',
                    _num(row.get('missed_1p5'))))
    return out


def _generic(r: dict) -> list[Figure]:
    """Top-level numbers of a module without an extractor (direction unknown: 'higher')."""
    return [(k, '', 'higher', 'timing', _num(v)) for k, v in r.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)]


#: method differences between the revisions' own modules, printed under the table
NOTES = {
    'bench_graph': 'bench_graph: the current module keeps the fastest of 3 interleaved rounds '
                   'per configuration, e562f81\'s ran each once: its real-time-factor ratios '
                   'favour current (bisect_graph.py compares the graph like for like)',
    'demo': 'demo: settling times of different band rules are listed apart (n/a), not compared',
}

EXTRACTORS: dict[str, Callable[[dict], list[Figure]]] = {
    'bench_cores': _cores, 'bench_graph': _graph, 'bench_analysis': _analysis,
    'bench_recorder': _recorder, 'bench_latency': _latency,
}

_DEMO_RUN = {'final error': ('demo: run final error', 'm', 'lower_abs', 'exact'),
             'real-time factor': ('demo: run real-time factor (with bag)', 'x', 'higher',
                                  'timing')}
_DEMO_ANALYSIS = (('final_error_m', 'demo: analyze final error', 'm', 'lower_abs'),
                  ('late_p2p_m', 'demo: analyze late p2p', 'm', 'lower'),
                  ('settling_time_s', 'demo: analyze settling time', 's', 'lower'),
                  ('overshoot_m', 'demo: analyze overshoot', 'm', 'lower'),
                  ('iae_m_s', 'demo: analyze IAE', 'm s', 'lower'))


def _band(rule: str) -> str:
    """Short name of a settling-band rule (the settling figures of two rules differ in
    definition, so they get different figure names and are not compared)."""
    rule = rule.strip()
    if rule.startswith('2 %'):
        return '2 % band'
    if rule.startswith('noise floor'):
        return 'noise-floor band'
    return rule[:24]


def demo_figures(stdout: str, metrics: dict | None) -> list[Figure]:
    """``make demo``'s figures: the run's printed table and the analysis' metrics.json.

    Settling times carry their band rule in the name (``[2 % band]``: e562f81's only rule;
    ``[noise-floor band]``: the band widened to the sensor noise), so a changed definition
    shows as two n/a rows instead of a false better/worse."""
    out: list[Figure] = []
    run_part = stdout.split('auv-servo analyze')[0]     # make echoes the analyze command
    for line in run_part.splitlines():
        for key, (name, unit, better, kind) in _DEMO_RUN.items():
            if line.startswith(key + ' '):
                m = re.search(r'[-+]?\d+(\.\d+)?', line[len(key):])
                out.append((name, unit, better, kind, float(m.group()) if m else None))
        if line.startswith('settling time'):
            m = re.match(r'settling time( \(2 %\))?\s+(\d+(\.\d+)?) s\b', line)
            rule = re.search(r'band \+-[^:]*: ([^)]*)\)', line)
            band = _band('2 %' if '(2 %)' in line else rule.group(1) if rule else '?')
            out.append((f'demo: run settling time [{band}]', 's', 'lower', 'exact',
                        float(m.group(2)) if m else math.inf))
    bag = (metrics or {}).get('bags', [{}])[0]
    band = _band(bag.get('settling_band_rule', '2 % of step'))
    for key, name, unit, better in _DEMO_ANALYSIS:
        v = bag.get(key, None)
        if key == 'settling_time_s':
            name = f'{name} [{band}]'

        out.append((name, unit, better, 'exact',
                     math.inf if key == 'settling_time_s' and v is None else _num(v)))
    return out


# ---------------------------------------------------------------------------------------------
# pure table logic (tested in tools/tests/test_compare_revisions.py)

def best_of(values: Iterable[float | None], better: str) -> float | None:
    """The best of repeated measurements: max for 'higher', the smallest magnitude for
    'lower_abs', min for 'lower'; None if there is no finite-or-inf number."""
    vals = [v for v in values if v is not None and not math.isnan(v)]
    if not vals:
        return None
    if better == 'higher':
        return max(vals)
    if better == 'lower_abs':
        return min(vals, key=abs)
    return min(vals)


def verdict(base: float | None, current: float | None, better: str, kind: str) -> str:
    """'better', 'same', 'worse' or 'n/a' of ``current`` against ``base``.

    'timing' figures are the same within ``TIMING_TOL`` (relative), 'exact' ones within
    ``EXACT_TOL``; 'lower_abs' compares magnitudes.
    """
    if base is None or current is None:
        return 'n/a'
    b, c = (abs(base), abs(current)) if better == 'lower_abs' else (base, current)
    if b == c:
        return 'same'
    if math.isinf(b) or math.isinf(c):
        gain = c > b
    else:
        tol = TIMING_TOL if kind == 'timing' else EXACT_TOL
        scale = max(abs(b), abs(c))
        if abs(c - b) <= tol * scale or (kind == 'exact' and abs(c - b) <= 1e-12):
            return 'same'
        gain = c > b
    return 'better' if gain == (better == 'higher') else 'worse'


def ratio(base: float | None, current: float | None) -> float | None:
    """current / base, None when undefined."""
    if base is None or current is None or base == 0 or math.isinf(base) or math.isinf(current):
        return None
    return current / base


def compare_rows(base: dict[str, list[Figure]], current: dict[str, list[Figure]]
                 ) -> list[dict[str, Any]]:
    """Table rows from per-run figure lists of both revisions (``{run id: figures}``)."""
    order: list[str] = []
    meta: dict[str, tuple[str, str, str]] = {}
    vals: dict[str, dict[str, list[float | None]]] = {}
    for side, runs in (('base', base), ('current', current)):
        for figs in runs.values():
            for name, unit, better, kind, value in figs:
                if name not in meta:
                    order.append(name)
                    meta[name] = (unit, better, kind)
                vals.setdefault(name, {'base': [], 'current': []})[side].append(value)
    rows = []
    for name in order:
        unit, better, kind = meta[name]
        b = best_of(vals[name]['base'], better)
        c = best_of(vals[name]['current'], better)
        rows.append(dict(figure=name, unit=unit, better_is=better, kind=kind, base=b,
                         current=c, ratio=ratio(b, c), verdict=verdict(b, c, better, kind),
                         base_runs=vals[name]['base'], current_runs=vals[name]['current']))
    return rows


def _fmt(v: float | None) -> str:
    if v is None:
        return '-'
    if math.isinf(v):
        return 'never' if v > 0 else '-inf'
    if v == 0 or 1e-3 <= abs(v) < 1e5:
        return f'{v:.4g}'
    return f'{v:.3e}'


def format_table(rows: list[dict[str, Any]]) -> str:
    """The rows as one aligned text table with a verdict count line."""
    arrow = {'higher': 'higher', 'lower': 'lower', 'lower_abs': '|lower|'}
    head = ('figure', 'unit', 'base', 'current', 'cur/base', 'verdict (better is)')
    body = [(r['figure'], r['unit'], _fmt(r['base']), _fmt(r['current']),
             '-' if r['ratio'] is None else f"{r['ratio']:.3f}",
             f"{r['verdict']} ({arrow[r['better_is']]})") for r in rows]
    widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
    lines = ['  '.join(c.ljust(w) if i in (0, 1, 5) else c.rjust(w)
                       for i, (c, w) in enumerate(zip(row, widths))).rstrip()
             for row in [head, *body]]
    lines.insert(1, '-' * len(lines[0]))
    counts = {v: sum(r['verdict'] == v for r in rows) for v in ('better', 'same', 'worse', 'n/a')}
    lines.append(', '.join(f'{n} {v}' for v, n in counts.items()))
    return '\n'.join(lines)


# ---------------------------------------------------------------------------------------------
# running the revisions

def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float
         ) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = str(tree / '.venv')   # as the Makefile exports it
    env['PYTHONDONTWRITEBYTECODE'] = '1'
    env['MPLBACKEND'] = 'Agg'
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.pop('VIRTUAL_ENV', None)
    env.pop('PYTHONPATH', None)
    return env


def prepare_base(rev: str, base_dir: Path | None) -> tuple[Path, bool]:
    """A worktree of ``rev`` with its venv set up; ``(path, created_temporarily)``."""
    sha = subprocess.check_output(['git', '-C', str(ROOT), 'rev-parse', rev], text=True).strip()
    temp = base_dir is None
    path = Path(tempfile.mkdtemp(prefix='compare_base_')) / 'tree' if temp else base_dir
    assert path is not None
    if (path / '.git').exists():
        head = subprocess.check_output(['git', '-C', str(path), 'rev-parse', 'HEAD'],
                                       text=True).strip()
        if head != sha:
            subprocess.run(['git', '-C', str(path), 'checkout', '-q', '--detach', sha],
                           check=True)
    else:
        subprocess.run(['git', '-C', str(ROOT), 'worktree', 'add', '-f', '--detach', str(path),
                        sha], check=True, stdout=subprocess.DEVNULL)
    print(f'base {sha[:10]} in {path}: make setup ...', flush=True)
    t0 = time.perf_counter()
    subprocess.run(['make', 'setup'], cwd=path, check=True, stdout=subprocess.DEVNULL)
    print(f'  ready ({time.perf_counter() - t0:.0f} s)', flush=True)
    return path, temp


def run_module(tree: Path, name: str, quick: bool) -> dict:
    """``benchmarks/NAME.py``'s ``run(quick)`` in a fresh subprocess of ``tree``'s venv."""
    proc = _run([str(tree / '.venv/bin/python'), '-c', CHILD,
                 str(tree / 'benchmarks' / f'{name}.py'), '1' if quick else '0',
                 str(RUN_ALL)],
                tree, _env(tree), timeout=3600)
    marker = [x for x in proc.stdout.splitlines() if x.startswith('COMPARE_RESULT ')]
    if proc.returncode != 0 or not marker:
        raise RuntimeError(f'{tree.name} {name}: exit {proc.returncode}\n{proc.stderr[-2000:]}')
    return json.loads(marker[-1][len('COMPARE_RESULT '):])


def run_demo(tree: Path, out: Path) -> tuple[str, dict | None]:
    """``make demo OUT=out`` in ``tree``; its stdout and the analysis' metrics.json."""
    shutil.rmtree(out, ignore_errors=True)
    proc = _run(['make', 'demo', f'OUT={out}'], tree, _env(tree), timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f'{tree.name} make demo: exit {proc.returncode}\n'
                           f'{proc.stdout[-1500:]}\n{proc.stderr[-1500:]}')
    metrics = out / 'demo' / 'analysis' / 'metrics.json'
    return proc.stdout, json.loads(metrics.read_text()) if metrics.is_file() else None


def common_modules(base_tree: Path) -> list[str]:
    """The ``bench_*.py`` modules present in both revisions, sorted."""
    def names(tree: Path) -> set[str]:
        return {p.stem for p in (tree / 'benchmarks').glob('bench_*.py')}
    return sorted(names(base_tree) & names(ROOT))


def figures_of(job: str, result: dict) -> list[Figure]:
    """The figures of one stored run (``raw`` of compare.json) of ``job``."""
    if job == 'demo':
        return demo_figures(result.get('stdout', ''), result.get('metrics'))
    return EXTRACTORS.get(job, _generic)(result)


def retable(path: Path) -> int:
    """Print the table again from a compare.json's raw results (after changing the figure
    logic, without re-running anything) and rewrite its rows."""
    doc = json.loads(path.read_text())
    figures = {side: {key: figures_of(key.rsplit('#', 1)[0], res) for key, res in runs.items()}
               for side, runs in doc['raw'].items()}
    doc['rows'] = compare_rows(figures['base'], figures['current'])
    print(f"$ {doc['command']}\nbase {doc['base']}, current {doc['current']}, "
          f"{doc['repeats']} interleaved repeat(s), quick={doc['quick']}, load average "
          f"{doc['load_average'][0]:.1f} (re-tabled from {path})\n")
    print(format_table(doc['rows']))
    for job in doc['jobs']:
        if job in NOTES:
            print('note: ' + NOTES[job])
    path.write_text(json.dumps(jsonable(doc), indent=2, default=str) + '\n')
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--base', default=DEFAULT_BASE, help=f'base revision (default {DEFAULT_BASE})')
    ap.add_argument('--base-dir', type=Path, default=None,
                    help='keep the base worktree and venv here and reuse them next time')
    ap.add_argument('--quick', action='store_true', help='run(quick=True), one repeat: a smoke run')
    ap.add_argument('--repeats', type=int, default=None,
                    help='interleaved repeats per revision (default 2, 1 when --quick)')
    ap.add_argument('--only', default=None,
                    help='comma-separated subset of the modules and "demo" (default: all)')
    ap.add_argument('--out', type=Path, default=Path('out/bench/compare.json'))
    ap.add_argument('--retable', type=Path, default=None, metavar='JSON',
                    help='only print the table again from this compare.json (no runs)')
    args = ap.parse_args(argv)
    if args.retable:
        return retable(args.retable)
    repeats = args.repeats or (1 if args.quick else 2)
    subprocess.run(['make', 'setup'], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    base_tree, temp = prepare_base(args.base, args.base_dir.resolve() if args.base_dir else None)
    jobs = [*common_modules(base_tree), 'demo']
    if args.only:
        wanted = set(args.only.split(','))
        jobs = [j for j in jobs if j in wanted]
    sides = {'base': base_tree, 'current': ROOT}
    figures: dict[str, dict[str, list[Figure]]] = {'base': {}, 'current': {}}
    raw: dict[str, dict[str, Any]] = {'base': {}, 'current': {}}
    errors: list[str] = []
    scratch = Path(tempfile.mkdtemp(prefix='compare_demo_'))
    t_start = time.perf_counter()
    try:
        for job in jobs:
            for k in range(repeats):
                for side in (('base', 'current') if k % 2 == 0 else ('current', 'base')):
                    tree = sides[side]
                    t0 = time.perf_counter()
                    try:
                        if job == 'demo':
                            stdout, metrics = run_demo(tree, scratch / f'{side}_{k}')
                            res = dict(stdout=stdout, metrics=metrics)
                        else:
                            res = run_module(tree, job, args.quick)
                            res.pop('table', None)
                        figs = figures_of(job, res)
                        raw[side][f'{job}#{k}'] = res
                    except (RuntimeError, subprocess.TimeoutExpired) as exc:
                        errors.append(str(exc).splitlines()[0])
                        print(f'  {job} {side} #{k}: FAILED {str(exc).splitlines()[0]}',
                              file=sys.stderr, flush=True)
                        continue
                    figures[side][f'{job}#{k}'] = figs
                    print(f'  {job:<16} {side:<7} #{k}  {time.perf_counter() - t0:6.1f} s',
                          flush=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        if temp:
            subprocess.run(['git', '-C', str(ROOT), 'worktree', 'remove', '--force',
                            str(base_tree)], check=False)
            shutil.rmtree(base_tree.parent, ignore_errors=True)
    rows = compare_rows(figures['base'], figures['current'])
    head = subprocess.check_output(['git', '-C', str(ROOT), 'rev-parse', '--short', 'HEAD'],
                                   text=True).strip()
    dirty = bool(subprocess.check_output(['git', '-C', str(ROOT), 'status', '--porcelain',
                                          '--untracked-files=no'], text=True).strip())
    command = 'python tools/compare_revisions.py ' + ' '.join(argv or sys.argv[1:])
    changes = ' (+ uncommitted changes)' if dirty else ''
    print(f'\n$ {command.strip()}\nbase {args.base}, current {head}{changes}'
          f', {repeats} interleaved repeat(s), quick={args.quick}, load average '
          f'{os.getloadavg()[0]:.1f}, {time.perf_counter() - t_start:.0f} s\n')
    print(format_table(rows))
    for job in jobs:
        if job in NOTES:
            print('note: ' + NOTES[job])
    doc = dict(command=command.strip(), base=args.base, current=head, current_dirty=dirty,
               quick=args.quick, repeats=repeats, jobs=jobs, errors=errors,
               timing_tolerance=TIMING_TOL, started=time.strftime('%Y-%m-%dT%H:%M:%S%z'),
               load_average=os.getloadavg(), rows=rows, raw=raw)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(jsonable(doc), indent=2, default=str) + '\n')
    print(f'wrote {args.out}')
    return 1 if errors else 0


if __name__ == '__main__':
    sys.exit(main())
