"""Cost of the recorder's flush bound: ``auv-servo run`` on sim time recording every topic
with the wall-clock-only flush (1 s of wall time, the old policy) and with the default bound
(also every 1 s of message time / 1 MiB), interleaved side by side.

Usage: ``.venv/bin/python benchmarks/bench_flush.py`` (or via ``make bench``).
"""

from __future__ import annotations

import os
import sys


os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import shutil
import statistics
import tempfile
from pathlib import Path

import auv_msgs_util.recorder as recorder_mod
from auv_msgs_util.rosbag2_mcap import read_bag_info
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.graph.run import run_scenario

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only

COMMAND = '.venv/bin/python benchmarks/bench_flush.py'
POLICIES = {'wall 1 s only': dict(flush_log_period_s=None, flush_bytes=None),
            'default (1 s msg time, 1 MiB, 1 s wall)': {}}


def run(quick: bool = False) -> dict:
    """Alternate the two policies ``repeats`` times over the default 60 s scenario."""
    scenario = load_scenario('paper_step')
    repeats = 1 if quick else 3
    rows: dict[str, list[dict]] = {k: [] for k in POLICIES}
    tmp = Path(tempfile.mkdtemp(prefix='bench_flush_'))
    real = recorder_mod.Rosbag2Writer
    try:
        for i in range(repeats):
            for name, kw in POLICIES.items():
                recorder_mod.Rosbag2Writer = lambda *a, _kw=kw, **k: real(*a, **{**k, **_kw})
                bag = tmp / f'{i}_{len(rows[name])}_{abs(hash(name))}'
                m = run_scenario(scenario, record_dir=bag).metrics
                info = read_bag_info(bag)
                chunks = sum(1 for _ in _chunks(bag))
                rows[name].append(dict(rtf=m['real_time_factor'],
                                       bytes=(bag / f'{bag.name}_0.mcap').stat().st_size,
                                       messages=sum(t.message_count
                                                    for t in info.topics.values()),
                                       chunks=chunks))
    finally:
        recorder_mod.Rosbag2Writer = real
        shutil.rmtree(tmp, ignore_errors=True)
    summary = {name: dict(rtf_median=statistics.median(r['rtf'] for r in rs),
                          bytes=rs[-1]['bytes'], chunks=rs[-1]['chunks'],
                          messages=rs[-1]['messages'])
               for name, rs in rows.items()}
    base = summary['wall 1 s only']['rtf_median']
    lines = [f'command: {COMMAND}' + (' (quick)' if quick else ''),
             f'{"flush policy":<40} {"RTF":>6} {"ratio":>6} {"chunks":>6} {"bag B":>8}']
    for name, s in summary.items():
        lines.append(f'{name:<40} {s["rtf_median"]:6.1f} {s["rtf_median"] / base:6.2f} '
                     f'{s["chunks"]:6d} {s["bytes"]:8d}')
    return dict(summary=summary, runs=rows, table='\n'.join(lines))


def _chunks(bag: Path):
    from mcap.reader import make_reader
    with open(next(bag.glob('*.mcap')), 'rb') as fh:
        yield from make_reader(fh).get_summary().chunk_indexes


if __name__ == '__main__':
    print(run('--quick' in sys.argv)['table'])
