"""``iter_messages`` (or ``analyze_bag``) of checkouts on one bag: time and peak RSS (not in CI).

Writes a synthetic bag (the mix of ``bench_analysis.py``) once, then reads it in a fresh
process per checkout, so the peak RSS is the reader's own. Run::

    git archive <commit> src | tar -x -C /tmp/before
    AMENT_PREFIX_PATH=.venv .venv/bin/python tools/compare_iter_messages.py /tmp/before/src src
        [--analyze] [--messages N] [--repeat K]

Checkouts alternate ``--repeat`` times, so a loaded machine affects them alike.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _read(src: str, bag: str, what: str) -> None:
    for sub in ('auv_msgs_util', 'auv_plant_sim'):   # analysis.py is in auv_plant_sim
        sys.path.insert(0, str(Path(src) / sub))
    t0 = time.perf_counter()
    if what == 'analyze':
        from auv_plant_sim.analysis.cli import analyze_bag
        n = analyze_bag(bag, progress=False)['message_count']
    else:
        from auv_msgs_util.rosbag2_mcap import iter_messages
        n = sum(1 for _ in iter_messages(bag))
    t = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f'  {src:<40} {n:,} messages  {t:6.2f} s  peak RSS {rss:5.0f} MB')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('src', nargs='+', help='src/ folders to compare')
    ap.add_argument('--messages', type=int, default=300_000)
    ap.add_argument('--analyze', action='store_true', help='time analyze_bag (metrics only)')
    ap.add_argument('--repeat', type=int, default=1)
    ap.add_argument('--_read', nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    if args._read:
        _read(*args._read)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        bag = str(Path(tmp) / 'bag')
        spec = importlib.util.spec_from_file_location(
            '_ba', HERE.parent / 'benchmarks' / 'bench_analysis.py')
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        mod.make_bag(Path(bag), args.messages)
        what = 'analyze' if args.analyze else 'iter'
        print(f'{"analyze_bag" if args.analyze else "iter_messages"} over a '
              f'{args.messages:,}-message bag, one process each')
        for _ in range(args.repeat):
            for src in args.src:
                subprocess.run([sys.executable, __file__, 'x', '--_read', src, bag, what],
                               check=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
