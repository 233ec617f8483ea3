"""A flood of hostile /sonar/range messages through the graph in lockstep: the test process's
memory growth and wall time, side by side with the same run without a flood.

The behaviour (every real return processed, every flood message counted, the control period
kept) is asserted in ``tests/test_hostile.py``; the numbers that depend on the machine (RSS
growth from t = 2 s to the end, wall time) are measured here, in one process, flood and no
flood interleaved.

Usage: ``.venv/bin/python benchmarks/bench_hostile.py`` (or via ``make bench``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import time  # noqa: E402

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests'))   # the test's lockstep harness (one copy, in tests/)
from test_hostile import Hostile, flood_attack, run_hostile  # noqa: E402

from auv_plant_sim.scenario.model import load_scenario  # noqa: E402

COMMAND = '.venv/bin/python benchmarks/bench_hostile.py'


def _quiet(h: Hostile, k: int) -> None:
    pass


def _once(duration_s: float, attack) -> dict:
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        t0 = time.perf_counter()
        res = run_hostile(load_scenario('paper_step').replace(duration_s=duration_s), attack,
                          context=ctx)
        wall = time.perf_counter() - t0
    finally:
        rclpy.try_shutdown(context=ctx)
    return dict(hostile_sent=res['hostile_sent'], processed=res['processed'], wall_s=wall,
                rss_growth_mb=(res['rss_kb']['end'] - res['rss_kb']['start']) / 1024.0)


def run(quick: bool = False) -> dict:
    """Flood and no flood, interleaved (1 round of 6 s when quick, else 2 of 12 s)."""
    duration = 6.0 if quick else 12.0
    rows: dict[str, list[dict]] = {'no flood': [], 'flood': []}
    for _ in range(1 if quick else 2):
        rows['no flood'].append(_once(duration, _quiet))
        rows['flood'].append(_once(duration, flood_attack))
    best = {k: min(v, key=lambda r: r['wall_s']) for k, v in rows.items()}
    growth = {k: max(r['rss_growth_mb'] for r in v) for k, v in rows.items()}
    lines = [f'hostile flood, {duration:.0f} s sim in lockstep ({COMMAND})',
             f'{"case":<10} {"sent":>8} {"processed":>9} {"wall s":>7} {"RSS growth MB":>14}']
    for k, r in best.items():
        lines.append(f'{k:<10} {r["hostile_sent"]:>8} {r["processed"]:>9} {r["wall_s"]:>7.2f} '
                     f'{growth[k]:>14.1f}')
    ratio = best['flood']['wall_s'] / max(best['no flood']['wall_s'], 1e-9)
    lines.append(f'flood / no flood wall time: {ratio:.1f}x; RSS growth is the largest of the '
                 'rounds (bounded: the depth-10 queues shed the excess)')
    return dict(rows=rows, wall_ratio=ratio, rss_growth_mb=growth, table='\n'.join(lines))


if __name__ == '__main__':
    print(run(quick='--quick' in sys.argv)['table'])
