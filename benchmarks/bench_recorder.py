"""Recorder throughput benchmark: sensor_msgs/Range-sized CDR into zstd MCAP.

Measures (1) :class:`Rosbag2Writer` alone, (2) an in-process rclpy publisher -> raw
subscription -> writer path through :class:`BagRecorder`, and (3) drops at 100 Hz
(recorded == published). Run::

    AMENT_PREFIX_PATH=.venv PYTHONPATH=src/auv_msgs_util .venv/bin/python \
        benchmarks/bench_recorder.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / 'auv_msgs_util'))

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import Range  # noqa: E402

from auv_msgs_util.recorder import BagRecorder  # noqa: E402
from auv_msgs_util.rosbag2_mcap import (Rosbag2Writer, qos_profile_to_yaml,  # noqa: E402
                                        read_bag_info)

TARGET_MSG_PER_S = 50_000


def _range_cdr() -> bytes:
    m = Range()
    m.header.frame_id = 'sonar'
    m.range = 3.0
    return bytes(serialize_message(m))


def bench_writer(n: int, tmp: Path) -> dict[str, float]:
    """Write ``n`` Range-sized messages with the default 1 s flush period."""
    data = _range_cdr()
    bag = tmp / 'writer'
    t_start = time.perf_counter()
    with Rosbag2Writer(bag) as w:
        w.add_topic('/sonar/range', 'sensor_msgs/msg/Range',
                    qos_profiles_yaml=qos_profile_to_yaml([QoSProfile(depth=10)]))
        t = 1_700_000_000_000_000_000
        for i in range(n):
            w.write('/sonar/range', data, t + i * 1000, t + i * 1000)
    elapsed = time.perf_counter() - t_start
    assert read_bag_info(bag).message_count == n
    size = (bag / 'writer_0.mcap').stat().st_size
    return {'messages': n, 'seconds': elapsed, 'msg_per_s': n / elapsed,
            'bytes_per_msg_on_disk': size / n, 'cdr_bytes': len(data)}


def _ros_path(n: int, tmp: Path, period_s: float, name: str) -> dict[str, float]:
    """Publish ``n`` Range messages (every ``period_s`` s, 0 = back to back) in-process."""
    ctx = Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    try:
        node = rclpy.create_node(f'bench_pub_{name}', context=ctx)
        pub = node.create_publisher(Range, '/bench/range', 10)
        rec = BagRecorder(tmp / name, ['/bench/range'], context=ctx, queue_depth=1000)
        ex.add_node(node)
        ex.add_node(rec)
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        msg = Range()
        msg.header.frame_id = 'sonar'
        t_start = time.perf_counter()
        for i in range(n):
            msg.range = float(i)
            pub.publish(msg)
            if period_s > 0:
                target = t_start + (i + 1) * period_s
                while time.perf_counter() < target:
                    ex.spin_once(timeout_sec=max(0.0, min(0.002, target - time.perf_counter())))
            elif i % 50 == 49:  # let the executor drain so keep-last 1000 never overflows
                while rec.recorded_counts().get('/bench/range', 0) < i - 200:
                    ex.spin_once(timeout_sec=0.01)
        deadline = time.monotonic() + 10
        while rec.recorded_counts().get('/bench/range', 0) < n and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        elapsed = time.perf_counter() - t_start
        recorded = rec.recorded_counts().get('/bench/range', 0)
        ex.remove_node(rec)
        rec.close()
        node.destroy_node()
    finally:
        ex.shutdown(timeout_sec=1.0)
        rclpy.shutdown(context=ctx)
    return {'messages': n, 'recorded': recorded, 'dropped': n - recorded,
            'seconds': elapsed, 'msg_per_s': recorded / elapsed}


def run(quick: bool = False) -> dict:
    """Run all measurements; return their figures (``msg_per_s``, ``dropped``, ...)."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        writer = bench_writer(50_000 if quick else 300_000, tmp)
        ros = _ros_path(2_000 if quick else 10_000, tmp, 0.0, 'ros_path')
        at_100hz = _ros_path(200 if quick else 1_000, tmp, 0.01, 'at_100hz')
    res = {'writer': writer, 'ros_path': ros, 'at_100hz': at_100hz,
           'target_msg_per_s': TARGET_MSG_PER_S,
           'writer_meets_target': writer['msg_per_s'] >= TARGET_MSG_PER_S,
           'zero_drops_at_100hz': at_100hz['dropped'] == 0}
    res['table'] = format_table(res, '.venv/bin/python benchmarks/bench_recorder.py'
                                + (' --quick' if quick else ''))
    return res


def format_table(res: dict, command: str) -> str:
    """The results of :func:`run` as a small table with the command that produced them."""
    w = res['writer']
    lines = [f'command: {command}',
             f'{"path":<34} {"messages":>9} {"recorded":>9} {"dropped":>8} {"msg/s":>10}',
             f'{"Rosbag2Writer (zstd, 1 s flush)":<34} {w["messages"]:>9} {w["messages"]:>9} '
             f'{0:>8} {w["msg_per_s"]:>10.0f}']
    for key, label in (('ros_path', 'rclpy pub -> raw sub -> writer'),
                       ('at_100hz', 'same, paced at 100 Hz')):
        r = res[key]
        lines.append(f'{label:<34} {r["messages"]:>9} {r["recorded"]:>9} {r["dropped"]:>8} '
                     f'{r["msg_per_s"]:>10.0f}')
    lines.append(f'CDR {w["cdr_bytes"]} B/msg, {w["bytes_per_msg_on_disk"]:.1f} B/msg on disk; '
                 f'writer target {TARGET_MSG_PER_S} msg/s met: {res["writer_meets_target"]}; '
                 f'zero drops at 100 Hz: {res["zero_drops_at_100hz"]}')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print a table of :func:`run` results and the command that produced it."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer messages')
    args = ap.parse_args(argv)
    res = run(quick=args.quick)
    print(res['table'])
    return 0 if res['writer_meets_target'] and res['zero_drops_at_100hz'] else 1


if __name__ == '__main__':
    sys.exit(main())
