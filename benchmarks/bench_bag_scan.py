"""Reading a 1,000,000-message bag: the hand-written scanner vs the ``mcap`` package's readers.

Same bag, same run, side by side (the bag of ``bench_analysis.py``):

- ``mcap_scan`` strict, streamed to per-topic handlers (what ``auv-servo analyze`` and
  ``bag info`` use: every CRC, record bound, statistics and chunk-index check);
- ``mcap.stream_reader.StreamReader(validate_crcs=True)``: every record in file order, chunk
  CRCs checked (no data-section CRC, statistics or chunk-index checks);
- ``iter_messages``: this package's streamed, validating, log-time-ordered reader
  (``play``, ``reestimate``);
- ``mcap.reader.make_reader(validate_crcs=True).iter_messages()``: log-time order by the
  chunk index.

Run::

    AMENT_PREFIX_PATH=.venv .venv/bin/python benchmarks/bench_bag_scan.py [--quick]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
HERE = Path(__file__).resolve().parent
for sub in ('auv_msgs_util', 'auv_sonar_servo', 'auv_plant_sim'):
    sys.path.insert(0, str(HERE.parent / 'src' / sub))

COMMAND = 'AMENT_PREFIX_PATH=.venv .venv/bin/python benchmarks/bench_bag_scan.py'
TARGET_S = 10.0


def _make_bag(path: Path, n: int) -> int:
    spec = importlib.util.spec_from_file_location('_bench_analysis', HERE / 'bench_analysis.py')
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return int(mod.make_bag(path, n))


def _ours_strict(f: Path) -> int:
    from auv_msgs_util.mcap_scan import scan_mcap
    n = [0]

    def handler(_data: bytes, _t: int) -> None:
        n[0] += 1

    scan_mcap(f, strict=True, on_channel=lambda _ch, _sch: handler)
    return n[0]


def _mcap_stream(f: Path) -> int:
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    n = 0
    with open(f, 'rb') as fh:
        for rec in StreamReader(fh, validate_crcs=True).records:
            if isinstance(rec, Message):
                n += 1
    return n


def _ours_ordered(bag: Path) -> int:
    from auv_msgs_util.bag_reader import iter_messages
    return sum(1 for _ in iter_messages(bag))


def _mcap_ordered(f: Path) -> int:
    from mcap.reader import make_reader
    with open(f, 'rb') as fh:
        return sum(1 for _ in make_reader(fh, validate_crcs=True).iter_messages())


def run(quick: bool = False) -> dict:
    """Time the four readers on one synthetic bag."""
    n = 100_000 if quick else 1_000_000
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bench_bag'
        count = _make_bag(bag, n)
        (f,) = bag.glob('*.mcap')
        rows = []
        for name, fn, arg in (
                ('mcap_scan strict, streamed (analyze, bag info)', _ours_strict, f),
                ('mcap StreamReader(validate_crcs=True)', _mcap_stream, f),
                ('iter_messages, log-time order (play, reestimate)', _ours_ordered, bag),
                ('mcap make_reader(validate_crcs=True).iter_messages()', _mcap_ordered, f)):
            t0 = time.perf_counter()
            got = fn(arg)
            rows.append((name, time.perf_counter() - t0))
            assert got == count, (name, got, count)
    scale = 1_000_000 / count
    lines = [f'reading a synthetic {count:,}-message bag (same bag, same run)']
    lines += [f'  {name:<56} {t:7.2f} s  ({t * scale:6.2f} s per 1 M; target <= '
              f'{TARGET_S:.0f} s)' for name, t in rows]
    lines.append(f'  ratio StreamReader / mcap_scan: {rows[1][1] / rows[0][1]:.2f}x; '
                 f'make_reader / iter_messages: {rows[3][1] / rows[2][1]:.2f}x')
    lines.append(f'  command: {COMMAND}' + (' --quick' if quick else ''))
    return {'messages': count, 'seconds': {name: t for name, t in rows}, 'quick': quick,
            'table': '\n'.join(lines)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='100,000 messages instead of 1 M')
    args = ap.parse_args()
    print(run(quick=args.quick)['table'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
