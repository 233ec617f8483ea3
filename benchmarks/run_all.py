"""Run every ``benchmarks/bench_*.py`` module's ``run(quick)`` in turn, print each table and
write all results to ``out/bench/results.json``.

Usage: ``.venv/bin/python benchmarks/run_all.py [--quick] [--out DIR]``.
Each module must define ``run(quick: bool = False) -> dict``; a ``table`` entry (str) is printed.
A module that raises is reported and makes the exit status 1; the others still run.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import platform
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent


def jsonable(obj):
    """``obj`` as JSON-ready values: numpy to lists/numbers, non-finite floats as strings
    ('inf', 'nan', so the JSON is strict), anything else unknown as its repr."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, 'tolist'):                     # numpy scalars and arrays
        return jsonable(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return repr(obj)


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(f'_bench_{path.stem}', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description='Run all benchmarks/bench_*.py modules.')
    ap.add_argument('--quick', action='store_true', help='pass quick=True to every run()')
    ap.add_argument('--out', default='out/bench', help='output directory (default out/bench)')
    args = ap.parse_args(argv)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    command = 'python benchmarks/run_all.py' + (' --quick' if args.quick else '')
    doc = dict(command=command, quick=args.quick, python=platform.python_version(),
               machine=platform.machine(), started=time.strftime('%Y-%m-%dT%H:%M:%S%z'),
               benchmarks={})
    status = 0
    for path in sorted(HERE.glob('bench_*.py')):
        print(f'== {path.name} ==', flush=True)
        t0 = time.perf_counter()
        try:
            result = _load(path).run(quick=args.quick)
        except Exception:  # report and go on with the others
            status = 1
            err = traceback.format_exc()
            print(err, file=sys.stderr)
            doc['benchmarks'][path.stem] = dict(error=err.strip().splitlines()[-1])
            continue
        elapsed = time.perf_counter() - t0
        if isinstance(result, dict) and isinstance(result.get('table'), str):
            print(result['table'])
        else:
            print(json.dumps(jsonable(result), indent=2))
        print(f'({elapsed:.1f} s)\n', flush=True)
        doc['benchmarks'][path.stem] = dict(elapsed_s=elapsed, result=jsonable(result))
    target = out_dir / 'results.json'
    target.write_text(json.dumps(doc, indent=2) + '\n')
    print(f'wrote {target} ({command})')
    return status


if __name__ == '__main__':
    sys.exit(main())
