"""The default scenario through the whole node graph on sim time: wall time and real-time
factor with rclpy's SingleThreadedExecutor and the experimental EventsExecutor, side by side,
without a bag, recording on the graph's executor (same) and from a recorder thread (thread).

Usage: ``.venv/bin/python benchmarks/bench_graph.py`` (or via ``make bench``).
"""

from __future__ import annotations

import os
import sys

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import shutil  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

from auv_plant_sim.closed_loop import load_scenario  # noqa: E402
from auv_plant_sim import graph  # noqa: E402
from auv_plant_sim.run_graph import run_scenario  # noqa: E402

COMMAND = '.venv/bin/python benchmarks/bench_graph.py'


def run(quick: bool = False) -> dict:
    """Run the default 60 s scenario (20 s when quick) per executor, with and without a bag."""
    scenario = load_scenario('paper_step')
    duration = 20.0 if quick else scenario.duration_s
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix='bench_graph_'))
    try:
        # recording 'same': on the graph's executor (the default); 'thread': on its own
        # executor in a thread (graph.SIDE_NODES_THREAD). 3 interleaved rounds (1 when
        # quick), the fastest of each configuration kept: the machine's load changes quickly
        best: dict = {}
        for k in range(1 if quick else 3):
            for executor in ('single', 'events'):
                for record in (False, 'same', 'thread'):
                    bag = tmp / f'{executor}_{record}_{k}' if record else None
                    graph.SIDE_NODES_THREAD = record == 'thread'
                    try:
                        result = run_scenario(scenario, duration_s=duration,
                                              executor=executor, record_dir=bag)
                    finally:
                        graph.SIDE_NODES_THREAD = False
                    m = result.metrics
                    row = dict(executor=executor, recording=record, sim_s=m['duration_s'],
                               wall_s=m['wall_time_s'], real_time_factor=m['real_time_factor'],
                               final_error_m=m['final_error_m'])
                    key = (executor, record)
                    if key not in best or row['wall_s'] < best[key]['wall_s']:
                        best[key] = row
        rows = list(best.values())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    base = {(r['executor'], r['recording']): r for r in rows}
    lines = [f'command: {COMMAND}' + (' (quick)' if quick else ''),
             f'{"executor":<8} {"bag":<7} {"sim s":>6} {"wall s":>7} {"RTF":>7} '
             f'{"vs single":>9} {"final err m":>12}']
    for r in rows:
        ratio = base[('single', r['recording'])]['wall_s'] / r['wall_s']
        lines.append(f'{r["executor"]:<8} {r["recording"] or "no":<7} '
                     f'{r["sim_s"]:6.1f} {r["wall_s"]:7.2f} {r["real_time_factor"]:6.1f}x '
                     f'{ratio:8.2f}x {r["final_error_m"]:+12.6f}')
    same = len({round(r['final_error_m'], 9) for r in rows}) == 1
    lines.append(f'identical trajectories across executors and recording: {same}')
    return dict(rows=rows, identical=same, target_rtf=50.0, table='\n'.join(lines))


if __name__ == '__main__':
    print(run(quick='--quick' in sys.argv)['table'])
