"""The default scenario through the whole node graph on sim time: wall time and real-time
factor with rclpy's SingleThreadedExecutor and the experimental EventsExecutor, side by side,
without a bag, recording drained by the lockstep loop (drain, shipped: graph.RECORDER_DRAIN),
on the graph's executor (same) and from a recorder thread (thread); with the EventsExecutor
also on the path before issue 13's changes (old) beside the shipped one (new), ratio new/old in
wall time, and each recording's wall time against the run without a bag of the same round.

Usage: ``.venv/bin/python benchmarks/bench_graph.py`` (or via ``make bench``).
"""

from __future__ import annotations

import os
import sys

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import contextlib  # noqa: E402
import functools  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Iterator  # noqa: E402

from auv_plant_sim.scenario.model import load_scenario  # noqa: E402
from auv_msgs_util import recorder  # noqa: E402
from auv_plant_sim.graph import graph  # noqa: E402
from auv_plant_sim.graph.run import run_scenario  # noqa: E402

COMMAND = '.venv/bin/python benchmarks/bench_graph.py'


@contextlib.contextmanager
def path(name: str) -> Iterator[None]:
    """``old``: the graph and recorder as before this change (every node follows /clock
    through its own subscription, graph.DIRECT_TIME off; mcap's own add_message and the
    fsync in the executor's thread in the recorder's writer, stock_mcap); ``new``: as
    shipped."""
    if name == 'new':
        yield
        return
    stock = functools.partial(recorder.Rosbag2Writer, stock_mcap=True)
    graph.DIRECT_TIME = False
    recorder.Rosbag2Writer = stock   # type: ignore[misc]
    try:
        yield
    finally:
        graph.DIRECT_TIME = True
        recorder.Rosbag2Writer = stock.func   # type: ignore[misc]


CONFIGS = ([('single', 'new', rec) for rec in (False, 'drain', 'same')]
           + [('events', p, rec) for rec in (False, 'drain', 'same', 'thread')
              for p in ('old', 'new') if not (rec == 'drain' and p == 'old')])


def run(quick: bool = False) -> dict:
    """Run the default 60 s scenario (20 s when quick) per executor and path, with and without
    a bag."""
    scenario = load_scenario('paper_step')
    duration = 20.0 if quick else scenario.duration_s
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix='bench_graph_'))
    try:
        # recording 'same': on the graph's executor (the default); 'thread': on its own
        # executor in a thread (graph.SIDE_NODES_THREAD). 3 interleaved rounds (1 when
        # quick), the fastest of each configuration kept: the machine's load changes quickly
        best: dict = {}
        cost: dict = {}    # (executor, path, recording) -> wall / wall without a bag, per round
        for k in range(1 if quick else 3):
            walls: dict = {}
            for executor, p, record in CONFIGS:
                bag = tmp / f'{executor}_{p}_{record}_{k}' if record else None
                graph.SIDE_NODES_THREAD = record == 'thread'
                graph.RECORDER_DRAIN = record == 'drain'
                try:
                    with path(p):
                        result = run_scenario(scenario, duration_s=duration,
                                              executor=executor, record_dir=bag)
                finally:
                    graph.SIDE_NODES_THREAD = False
                    graph.RECORDER_DRAIN = True
                walls[(executor, p, record)] = result.metrics['wall_time_s']
                if record:
                    cost.setdefault((executor, p, record), []).append(
                        walls[(executor, p, record)] / walls[(executor, p, False)])
                m = result.metrics
                row = dict(executor=executor, path=p, recording=record,
                           shipped_recording=record == 'drain', sim_s=m['duration_s'],
                           wall_s=m['wall_time_s'], real_time_factor=m['real_time_factor'],
                           final_error_m=m['final_error_m'])
                key = (executor, p, record)
                if key not in best or row['wall_s'] < best[key]['wall_s']:
                    best[key] = row
        rows = list(best.values())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    base = {(r['executor'], r['path'], r['recording']): r for r in rows}
    lines = [f'command: {COMMAND}' + (' (quick)' if quick else ''),
             f'{"executor":<8} {"path":<5} {"bag":<7} {"sim s":>6} {"wall s":>7} {"RTF":>7} '
             f'{"new/old":>8} {"final err m":>12}']
    for r in rows:
        old = base.get((r['executor'], 'old', r['recording']))
        ratio = f'{old["wall_s"] / r["wall_s"]:7.2f}x' if old and r['path'] == 'new' else ''
        lines.append(f'{r["executor"]:<8} {r["path"]:<5} {r["recording"] or "no":<7} '
                     f'{r["sim_s"]:6.1f} {r["wall_s"]:7.2f} {r["real_time_factor"]:6.1f}x '
                     f'{ratio:>8} {r["final_error_m"]:+12.6f}')
    lines.append('recording wall time / the same round without a bag (median of rounds): '
                 + ', '.join(f'{e} {p} {r} {statistics.median(v):.3f}'
                             for (e, p, r), v in cost.items()))
    same = len({round(r['final_error_m'], 9) for r in rows}) == 1
    rec = base[('events', 'new', 'drain')]['real_time_factor']
    lines.append(f'identical trajectories across executors, paths and recording: {same}; '
                 f'events, new path, recording (drain): {rec:.1f}x (target >= 100x): '
                 f'{rec >= 100}')
    return dict(rows=rows, identical=same, target_rtf=100.0,
                recording_cost={f'{e} {p} {r}': statistics.median(v)
                                for (e, p, r), v in cost.items()},
                table='\n'.join(lines))


if __name__ == '__main__':
    print(run(quick='--quick' in sys.argv)['table'])
