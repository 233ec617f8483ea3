"""Recorder end to end: an rclpy publisher in another process -> BagRecorder -> zstd MCAP.

Side by side in one run: the writer alone, then the recorder as ``record`` spun it before
(SingleThreadedExecutor, MessageInfo for the publish time) and with rclpy's EventsExecutor
(``record --executor events``, the default now), each fed Range-sized messages by a publisher
process paced at ``RATE`` msg/s. Counts drops and checks that the bag holds every message
in the published order. Usage: ``.venv/bin/python benchmarks/bench_recorder_e2e.py [--quick]``.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.task import Future
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Range

from auv_msgs_util import recorder
from auv_msgs_util.recorder import BagRecorder
from auv_msgs_util.rosbag2_mcap import (Rosbag2Writer, iter_messages,
                                        qos_profile_to_yaml)

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only

COMMAND = '.venv/bin/python benchmarks/bench_recorder_e2e.py'
TARGET_MSG_PER_S = 30_000
TOPIC = '/bench/e2e_range'
DEPTH = recorder.DEFAULT_QUEUE_DEPTH   # record's default --queue-depth

PUBLISHER = textwrap.dedent('''
    import sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
    from sensor_msgs.msg import Range
    n, rate = int(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node('bench_e2e_publisher')
    qos = QoSProfile(depth=int(sys.argv[4]), history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Range, sys.argv[3], qos)
    while pub.get_subscription_count() < 1:
        time.sleep(0.01)
    time.sleep(0.5)
    msg = Range()
    msg.header.frame_id = 'sonar'
    burst = 50
    t0 = time.perf_counter()
    for i in range(n):
        msg.range = float(i)
        pub.publish(msg)
        if i % burst == burst - 1:
            target = t0 + (i + 1) / rate
            while time.perf_counter() < target:
                pass
    print(f'{n / (time.perf_counter() - t0):.0f}', flush=True)
    time.sleep(3.0)
    node.destroy_node()
    rclpy.shutdown()
''')


def bench_writer(n: int, tmp: Path, stock: bool = False) -> dict:
    """The writer alone: ``n`` Range-sized messages into zstd MCAP (``stock``: through mcap's
    own ``add_message``, the path before ``mcap_chunks.FastWriter``)."""
    m = Range()
    m.header.frame_id = 'sonar'
    data = bytes(serialize_message(m))
    t0 = time.perf_counter()
    with Rosbag2Writer(tmp / f'writer_{stock}', stock_mcap=stock) as w:
        w.add_topic(TOPIC, 'sensor_msgs/msg/Range',
                    qos_profiles_yaml=qos_profile_to_yaml([QoSProfile(depth=10)]))
        for i in range(n):
            w.write(TOPIC, data, 1_000 * i, 1_000 * i)
    return {'messages': n, 'msg_per_s': n / (time.perf_counter() - t0)}


def bench_e2e(n: int, rate: float, executor: str, tmp: Path, stock: bool = False,
              depth: int = DEPTH, tag: str = '', publisher_depth: int = 1000) -> dict:
    """Publisher process at ``rate`` msg/s -> recorder spun by ``executor`` -> bag
    (``stock``: the recorder's writer through mcap's own ``add_message``)."""
    ctx = Context()
    rclpy.init(context=ctx)
    if executor == 'events':
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor(context=ctx)
    else:
        ex = SingleThreadedExecutor(context=ctx)
    bag = tmp / f'e2e_{executor}_{rate:.0f}_{stock}_{depth}_{publisher_depth}{tag}'
    proc = None
    try:
        if stock:
            recorder.Rosbag2Writer = functools.partial(Rosbag2Writer,  # type: ignore[misc]
                                                       stock_mcap=True)
        try:
            rec = BagRecorder(bag, [TOPIC], context=ctx, discovery_period_s=0.05,
                              queue_depth=depth, message_info=(executor != 'events'))
        finally:
            recorder.Rosbag2Writer = Rosbag2Writer   # type: ignore[misc]
        ex.add_node(rec)
        proc = subprocess.Popen([sys.executable, '-c', PUBLISHER, str(n), str(rate), TOPIC,
                                 str(publisher_depth)],
                                stdout=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        # the executor serves callbacks without returning to Python between messages (as
        # `record` spins it); every 5 ms the loop looks at the count
        never = Future()
        t_first = t_last = None
        count = 0
        while time.monotonic() < deadline:
            ex.spin_until_future_complete(never, timeout_sec=0.005)
            now = rec.recorded_counts().get(TOPIC, 0)
            if now and t_first is None:
                t_first, first_count = time.perf_counter(), now
            if now != count:
                t_last, count = time.perf_counter(), now
            if count >= n or (t_first is not None and proc.poll() is not None):
                break
        ex.remove_node(rec)
        rec.close()
        sent_rate = float(proc.communicate(timeout=30)[0].strip() or 0)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        ex.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=ctx)
    values = [deserialize_message(m.data, Range).range for m in iter_messages(bag, [TOPIC])]
    in_order = values == sorted(values) and len(set(values)) == len(values)
    return {'executor': executor, 'stock': stock, 'rate': rate, 'messages': n, 'depth': depth,
            'publisher_depth': publisher_depth,
            'recorded': count, 'dropped': n - count,
            'publisher_msg_per_s': sent_rate, 'in_order': in_order,
            'msg_per_s': ((count - first_count) / (t_last - t_first)
                          if t_first and t_last > t_first else 0.0)}


def run(quick: bool = False) -> dict:
    """Writer alone (old and new message path) and the recorder end to end, side by side:
    SingleThreadedExecutor, EventsExecutor with the old and the new writer path at 32,000
    msg/s, and the new path at 48,000 msg/s (the margin over the target)."""
    n = 20_000 if quick else 100_000
    rate = 32_000.0
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        writers = [bench_writer(n, tmp, stock=True), bench_writer(n, tmp)]
        rows = [bench_e2e(n, rate, 'single', tmp), bench_e2e(n, rate, 'events', tmp, stock=True),
                bench_e2e(n, rate, 'events', tmp), bench_e2e(n, 1.5 * rate, 'events', tmp)]
    writer = writers[1]
    lines = [f'command: {COMMAND}' + (' --quick' if quick else ''),
             f'{"path":<52} {"sent":>7} {"recorded":>9} {"dropped":>8} {"in order":>9} '
             f'{"msg/s":>8}']
    for w, label in zip(writers, ('mcap add_message, old', 'FastWriter, new')):
        lines.append(f'{"Rosbag2Writer alone (zstd), " + label:<52} {n:>7} {n:>9} {0:>8} '
                     f'{"yes":>9} {w["msg_per_s"]:>8.0f}')
    lines.append(f'  writer new/old: {writers[1]["msg_per_s"] / writers[0]["msg_per_s"]:.2f}x')
    for r in rows:
        label = (f'publisher {r["publisher_msg_per_s"]:.0f}/s -> record ({r["executor"]}, '
                 f'{"old" if r["stock"] else "new"} writer)')
        lines.append(f'{label:<52} {r["messages"]:>7} {r["recorded"]:>9} {r["dropped"]:>8} '
                     f'{"yes" if r["in_order"] else "NO":>9} {r["msg_per_s"]:>8.0f}')
    best = rows[2]
    ok = best['dropped'] == 0 and best['in_order'] and best['msg_per_s'] >= TARGET_MSG_PER_S
    fast = rows[3]
    lines.append(f'target >= {TARGET_MSG_PER_S} msg/s with zero drops (events, new writer): '
                 f'{ok}; at {fast["rate"]:.0f}/s: {fast["msg_per_s"]:.0f} msg/s, '
                 f'{fast["dropped"]} dropped')
    return {'writer': writer, 'writers': writers, 'e2e': rows, 'meets_target': ok,
            'table': '\n'.join(lines)}


def depth_study(runs: int, n: int = 100_000, rate: float = 32_000.0) -> dict:
    """Drops per run against the queue depths, ``runs`` runs per case interleaved
    (EventsExecutor, new writer): the recorder's and the publisher's keep-last depths, each
    1000 or 10,000 (0.31 s at 32,000 msg/s). A reliable writer drops a sample when its
    history wraps before the reader acknowledged it, a keep-last reader when its history
    wraps before the recorder took it: which depth bounds the stall the pair survives."""
    cases = [(1000, 1000), (10_000, 1000), (1000, 10_000), (10_000, 10_000)]  # (rec., pub.)
    drops: dict[tuple[int, int], list[int]] = {c: [] for c in cases}
    rates: dict[tuple[int, int], list[float]] = {c: [] for c in cases}
    with tempfile.TemporaryDirectory() as tmpdir:
        for i in range(runs):
            for c in cases:
                r = bench_e2e(n, rate, 'events', Path(tmpdir), depth=c[0], tag=f'_{i}',
                              publisher_depth=c[1])
                assert r['in_order'], r
                drops[c].append(r['dropped'])
                rates[c].append(r['msg_per_s'])
    lines = [f'command: {COMMAND} --depth-study {runs}',
             f'{"recorder depth":>14} {"publisher depth":>16} {"runs, 0 drops":>14}  '
             f'{"drops per run":<36} {"msg/s (median)":>14}']
    for c in cases:
        lines.append(f'{c[0]:>14} {c[1]:>16} {sum(x == 0 for x in drops[c]):>9}/{runs:<4}  '
                     f'{str(drops[c]):<36} {sorted(rates[c])[len(rates[c]) // 2]:>14.0f}')
    return {'cases': cases, 'drops': {str(c): d for c, d in drops.items()},
            'msg_per_s': {str(c): r for c, r in rates.items()}, 'table': '\n'.join(lines)}


if __name__ == '__main__':
    if '--depth-study' in sys.argv:
        print(depth_study(int(sys.argv[sys.argv.index('--depth-study') + 1]))['table'])
    else:
        print(run(quick='--quick' in sys.argv)['table'])
