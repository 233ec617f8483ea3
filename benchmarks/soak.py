"""Soak test: the three nodes and the recorder as separate processes on real time, for minutes.

Not part of CI or ``make bench``. Usage::

    .venv/bin/python benchmarks/soak.py [--minutes M] [--out out/soak]

Starts ``plant_sim`` (``sim_speed:=1.0``, the plant owns ``/clock`` paced at real time),
``range_estimator``, ``sliding_mode_controller`` (each with its ``config/*.yaml``) and
``record -o OUT/bag`` of the graph topics, plus an in-process probe node that receives
``/thruster/command``, ``/sonar/range`` and the other graph topics with their DDS source
timestamps. For ``M`` minutes (the first 30 s are warm-up) it samples each process's resident
memory (``/proc/PID/status`` VmRSS) every few seconds. At the end everything gets SIGINT and
the script reports:

* RSS per process after warm-up and at the end, and the growth (target <= 5 MB);
* control periods (differences of the publisher's source timestamps of ``/thruster/command``):
  p50, p99, max, and missed deadlines = periods > 1.5 x 50 ms (target 0);
* recorded vs received messages per topic: the bag's publish times are the publisher's source
  timestamps, so the probe's set and the bag's set are compared exactly over their common
  window (a message the probe saw but the bag lacks is a recorder drop), plus the recorded
  ``/sonar/range`` count against bag duration x 20 Hz (+-1 %);
* each process's exit status after SIGINT.

Prints a table and writes ``OUT/results.json``.
"""

from __future__ import annotations

import os
import sys

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
NOMINAL_PERIOD_S = 0.05           # control_rate_hz 20 in config/sliding_mode_controller.yaml
SONAR_RATE_HZ = 20.0              # sonar_rate_hz in config/plant_sim.yaml
RSS_TARGET_MB = 5.0
PROBED = {
    '/thruster/command': 'sensor_msgs.msg.JointState',
    '/sonar/range': 'sensor_msgs.msg.Range',
    '/range_estimate': 'nav_msgs.msg.Odometry',
    '/truth/odom': 'nav_msgs.msg.Odometry',
    '/thruster/thrust': 'geometry_msgs.msg.WrenchStamped',
    '/controller/state': 'sensor_msgs.msg.JointState',
}
RECORDED = list(PROBED) + ['/diagnostics', '/clock']


def rss_kb(pid: int) -> int | None:
    """VmRSS of ``pid`` [kB], or None if the process is gone."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def _import(dotted: str):
    module, name = dotted.rsplit('.', 1)
    return getattr(__import__(module, fromlist=[name]), name)


class Probe:
    """Subscriptions (raw, with MessageInfo) that log source and receive timestamps."""

    def __init__(self, context: Context) -> None:
        self.node = rclpy.create_node('soak_probe', context=context)
        self.source_ns: dict[str, list[int]] = {t: [] for t in PROBED}
        self.recv_ns: dict[str, list[int]] = {t: [] for t in PROBED}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, type_name in PROBED.items():
            self.node.create_subscription(_import(type_name), topic, self._callback(topic),
                                          qos, raw=True)

    def _callback(self, topic: str):
        src, recv = self.source_ns[topic], self.recv_ns[topic]

        def on_message(data, info):   # exactly two parameters: rclpy passes MessageInfo
            src.append(int(info.get('source_timestamp') or 0))
            recv.append(time.time_ns())
        return on_message


def _start(name: str, cmd: list[str], log_dir: Path) -> dict:
    log = open(log_dir / f'{name}.log', 'wb')
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT,
                            env=dict(os.environ), start_new_session=True)
    return {'name': name, 'cmd': cmd, 'proc': proc, 'log': log, 'rss': []}


def _period_stats(src_ns: list[int], t_from_ns: int) -> dict:
    t = np.array([s for s in src_ns if s >= t_from_ns], dtype=np.int64)
    if t.size < 3:
        return {'samples': int(t.size)}
    periods = np.diff(np.sort(t)) * 1e-9
    return {'samples': int(periods.size),
            'p50_ms': float(np.percentile(periods, 50) * 1e3),
            'p99_ms': float(np.percentile(periods, 99) * 1e3),
            'max_ms': float(periods.max() * 1e3),
            'min_ms': float(periods.min() * 1e3),
            'missed_deadlines': int(np.sum(periods > 1.5 * NOMINAL_PERIOD_S)),
            'missed_threshold_ms': 1.5 * NOMINAL_PERIOD_S * 1e3}


def _compare_counts(bag: Path, probe: Probe) -> dict:
    from auv_msgs_util.rosbag2_mcap import iter_messages, read_bag_info
    info = read_bag_info(bag)
    pub: dict[str, list[int]] = {}
    log: dict[str, list[int]] = {}
    for m in iter_messages(bag):
        pub.setdefault(m.topic, []).append(m.publish_time_ns)
        log.setdefault(m.topic, []).append(m.log_time_ns)
    rows = {}
    for topic in sorted(set(RECORDED) | set(info.topics)):
        recorded = info.topics[topic].message_count if topic in info.topics else 0
        row = {'recorded': recorded}
        if topic in PROBED:
            seen = set(probe.source_ns[topic])
            in_bag = set(pub.get(topic, []))
            row['probe_received'] = len(probe.source_ns[topic])
            if seen and in_bag:
                lo = max(min(seen), min(in_bag))
                hi = min(max(seen), max(in_bag))
                seen_w = {s for s in seen if lo <= s <= hi}
                bag_w = {s for s in in_bag if lo <= s <= hi}
                row.update(window_s=(hi - lo) * 1e-9, probe_in_window=len(seen_w),
                           recorded_in_window=len(bag_w),
                           missing_from_bag=len(seen_w - bag_w),
                           missing_at_probe=len(bag_w - seen_w))
        if topic == '/sonar/range' and len(log.get(topic, [])) > 1:
            span = (max(log[topic]) - min(log[topic])) * 1e-9
            expected = span * SONAR_RATE_HZ + 1
            row.update(bag_span_s=span, expected=expected,
                       deviation_pct=100.0 * (recorded - expected) / expected,
                       within_1pct=abs(recorded - expected) <= 0.01 * expected)
        rows[topic] = row
    return {'complete': bool(info.complete), 'message_count': info.message_count,
            'duration_s': info.duration_ns * 1e-9, 'topics': rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--minutes', type=float, default=10.0,
                    help='total run time in minutes, warm-up included (default 10)')
    ap.add_argument('--warmup', type=float, default=30.0, metavar='S',
                    help='warm-up before the RSS baseline and the period statistics [s]')
    ap.add_argument('--sample-period', type=float, default=5.0, metavar='S',
                    help='RSS sampling period [s] (default 5)')
    ap.add_argument('--out', type=Path, default=ROOT / 'out' / 'soak')
    args = ap.parse_args(argv)
    total_s = args.minutes * 60.0
    warmup_s = min(args.warmup, 0.5 * total_s)
    command = ' '.join([os.path.relpath(sys.executable, ROOT) if sys.executable.startswith(
        str(ROOT)) else sys.executable, 'benchmarks/soak.py'] + (argv or sys.argv[1:]))
    out: Path = args.out
    bag = out / 'bag'
    if bag.exists():
        shutil.rmtree(bag)
    out.mkdir(parents=True, exist_ok=True)
    cfg = ROOT / 'config'
    specs = [
        ('plant_sim', [str(BIN / 'plant_sim'), '--ros-args', '--params-file',
                       str(cfg / 'plant_sim.yaml'), '-p', 'sim_speed:=1.0']),
        ('range_estimator', [str(BIN / 'range_estimator'), '--ros-args', '--params-file',
                             str(cfg / 'range_estimator.yaml')]),
        ('sliding_mode_controller', [str(BIN / 'sliding_mode_controller'), '--ros-args',
                                     '--params-file',
                                     str(cfg / 'sliding_mode_controller.yaml')]),
        ('record', [str(BIN / 'record'), '-o', str(bag), *RECORDED]),
    ]
    procs = [_start(name, cmd, out) for name, cmd in specs]
    ctx = Context()
    rclpy.init(context=ctx)
    probe = Probe(ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe.node)
    print(f'soak: {args.minutes:g} min, domain {os.environ["ROS_DOMAIN_ID"]}, '
          f'pids ' + ', '.join(f'{p["name"]}={p["proc"].pid}' for p in procs), flush=True)
    t0 = time.monotonic()
    wall0_ns = time.time_ns()
    next_sample = t0
    died = None
    try:
        while True:
            now = time.monotonic()
            if now - t0 >= total_s:
                break
            executor.spin_once(timeout_sec=0.02)
            if now >= next_sample:
                next_sample += args.sample_period
                for p in procs:
                    p['rss'].append((now - t0, rss_kb(p['proc'].pid)))
                for p in procs:
                    if p['proc'].poll() is not None:
                        died = p
                if died:
                    print(f'soak: {died["name"]} exited early with {died["proc"].returncode}',
                          file=sys.stderr)
                    break
                elapsed = now - t0
                if int(elapsed) % 60 < args.sample_period and elapsed > 1:
                    print(f'  {elapsed / 60:5.1f} min: commands '
                          f'{len(probe.source_ns["/thruster/command"])}', flush=True)
        end_wall_ns = time.time_ns()
        for p in procs:
            p['rss_end'] = rss_kb(p['proc'].pid)
        # stop the publishers first, then the recorder, so the bag holds all that was sent
        for p in procs:
            if p['proc'].poll() is None:
                p['proc'].send_signal(signal.SIGINT)
        for p in procs:
            try:
                p['returncode'] = p['proc'].wait(timeout=20)
            except subprocess.TimeoutExpired:
                p['proc'].kill()
                p['returncode'] = f'hung after SIGINT (killed, {p["proc"].wait()})'
        # drain what was in flight to the probe
        drain = time.monotonic() + 0.5
        while time.monotonic() < drain:
            executor.spin_once(timeout_sec=0.02)
    finally:
        for p in procs:
            if p['proc'].poll() is None:
                p['proc'].kill()
                p['proc'].wait()
            p['log'].close()
        executor.shutdown()
        probe.node.destroy_node()
        rclpy.try_shutdown(context=ctx)

    warm_ns = wall0_ns + int(warmup_s * 1e9)
    rss_rows = {}
    for p in procs:
        samples = [(t, kb) for t, kb in p['rss'] if kb is not None]
        after = [kb for t, kb in samples if t >= warmup_s]
        start = after[0] if after else None
        end = p.get('rss_end') or (samples[-1][1] if samples else None)
        peak = max((kb for _, kb in samples), default=None)
        growth = None if start is None or end is None else (end - start) / 1024.0
        rss_rows[p['name']] = {
            'pid': p['proc'].pid, 'rss_start_mb': None if start is None else start / 1024.0,
            'rss_end_mb': None if end is None else end / 1024.0,
            'rss_peak_mb': None if peak is None else peak / 1024.0,
            'growth_mb': growth,
            'growth_ok': growth is not None and growth <= RSS_TARGET_MB,
            'samples': [[round(t, 1), kb] for t, kb in samples],
            'exit_code': p.get('returncode'),
        }
    periods = _period_stats(probe.source_ns['/thruster/command'], warm_ns)
    try:
        counts = _compare_counts(bag, probe)
    except Exception as exc:  # report, do not hide the RSS figures
        counts = {'error': f'{type(exc).__name__}: {exc}'}
    results = {
        'command': command,
        'minutes': args.minutes, 'warmup_s': warmup_s,
        'wall_s': (end_wall_ns - wall0_ns) * 1e-9,
        'ros_domain_id': os.environ['ROS_DOMAIN_ID'],
        'early_exit': died['name'] if died else None,
        'rss': rss_rows, 'control_period': periods, 'counts': counts,
        'targets': {'rss_growth_mb': RSS_TARGET_MB, 'missed_deadlines': 0,
                    'sonar_count_tolerance_pct': 1.0},
    }
    (out / 'results.json').write_text(json.dumps(results, indent=2) + '\n')
    _print(results)
    return 0 if died is None else 1


def _print(r: dict) -> None:
    print(f"\ncommand: {r['command']}")
    print(f"wall time {r['wall_s']:.1f} s, warm-up {r['warmup_s']:.0f} s")
    print(f"\n{'process':<24} {'RSS start MB':>12} {'RSS end MB':>11} {'growth MB':>10} "
          f"{'peak MB':>8}  exit")
    for name, row in r['rss'].items():
        def f(v):
            return '   n/a' if v is None else f'{v:.2f}'
        print(f"{name:<24} {f(row['rss_start_mb']):>12} {f(row['rss_end_mb']):>11} "
              f"{f(row['growth_mb']):>10} {f(row['rss_peak_mb']):>8}  {row['exit_code']}")
    cp = r['control_period']
    if 'p50_ms' in cp:
        print(f"\ncontrol period (/thruster/command source stamps, after warm-up): "
              f"p50 {cp['p50_ms']:.2f} ms, p99 {cp['p99_ms']:.2f} ms, max {cp['max_ms']:.2f} ms,"
              f" min {cp['min_ms']:.2f} ms over {cp['samples']} periods; missed deadlines "
              f"(> {cp['missed_threshold_ms']:.0f} ms): {cp['missed_deadlines']}")
    else:
        print(f'\ncontrol period: too few samples ({cp})')
    c = r['counts']
    if 'error' in c:
        print(f"\nbag: {c['error']}")
        return
    print(f"\nbag: {c['message_count']} messages, {c['duration_s']:.1f} s, "
          f"complete {c['complete']}")
    print(f"{'topic':<20} {'recorded':>9} {'probe':>7} {'window rec/probe':>17} "
          f"{'missing in bag':>15}  expected")
    for topic, row in c['topics'].items():
        win = (f"{row['recorded_in_window']}/{row['probe_in_window']}"
               if 'probe_in_window' in row else '')
        miss = str(row.get('missing_from_bag', ''))
        exp = (f"{row['expected']:.0f} ({row['deviation_pct']:+.2f} %)"
               if 'expected' in row else '')
        print(f"{topic:<20} {row['recorded']:>9} {row.get('probe_received', ''):>7} "
              f"{win:>17} {miss:>15}  {exp}")


if __name__ == '__main__':
    sys.exit(main())
