"""Real-time latency of the servo loop with one process per node (Fast DDS over localhost).

Starts ``plant_sim`` (wall clock, sonar at RATE Hz), ``range_estimator`` and
``sliding_mode_controller`` (control at RATE Hz) as separate processes, and a probe in this
process that takes the DDS source / receive timestamps of every message (``MessageInfo``).
For each command it measures, matched by header stamps (a command carries the stamp of the
estimate it used, which carries the stamp of its sonar return):

* sonar stamp -> estimate sent: filtering latency, transport from the plant included;
* estimate sent -> command sent: controller latency, one transport hop included;
* age of the newest sonar data in each command when it reaches the plant side (probe);
* control-period jitter: deviation of command send intervals from the nominal period.

Usage:
``.venv/bin/python benchmarks/bench_latency.py [--cycles N] [--rate HZ] [--trigger estimate|timer]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from auv_msgs_util.ros_domain import isolate_process

DOMAIN_LEASE = isolate_process()  # a ROS domain no other process uses, localhost only
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests'))   # the test helpers (one copy, in tests/)
from process_helpers import stop_processes  # noqa: E402

BIN = Path(sys.executable).parent
COMMAND = '.venv/bin/python benchmarks/bench_latency.py'


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float('nan')


def measure(cycles: int, rate: float, trigger: str) -> dict:
    """Run the three processes until ``cycles`` commands were seen; return latency figures."""
    common = ['-p', 'use_sim_time:=false']
    procs = [
        subprocess.Popen([str(BIN / 'plant_sim'), '--ros-args', '--params-file',
                          str(ROOT / 'config/plant_sim.yaml'), '-p', 'publish_clock:=false',
                          '-p', f'sonar_rate_hz:={rate}', '-p', 'truth_rate_hz:=20.0'],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen([str(BIN / 'range_estimator'), '--ros-args', '--params-file',
                          str(ROOT / 'config/range_estimator.yaml'), *common],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen([str(BIN / 'sliding_mode_controller'), '--ros-args', '--params-file',
                          str(ROOT / 'config/sliding_mode_controller.yaml'), *common,
                          '-p', f'control_rate_hz:={rate}', '-p', f'trigger:={trigger}'],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    ]
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('latency_probe', context=ctx)
    estimate_sent: dict[int, int] = {}          # sonar stamp -> estimate source timestamp
    hop1: list[float] = []
    hop2: list[float] = []
    age: list[float] = []
    sends: list[int] = []

    def on_estimate(msg: Odometry, info) -> None:
        stamp = _ns(msg.header.stamp)
        estimate_sent[stamp] = info['source_timestamp']
        hop1.append((info['source_timestamp'] - stamp) * 1e-6)

    def on_command(msg: JointState, info) -> None:
        stamp = _ns(msg.header.stamp)
        sent = estimate_sent.pop(stamp, None)
        if sent is None:
            return                               # failsafe or start-up command
        hop2.append((info['source_timestamp'] - sent) * 1e-6)
        age.append((info['received_timestamp'] - stamp) * 1e-6)
        sends.append(info['source_timestamp'])

    node.create_subscription(Odometry, '/range_estimate', on_estimate, 100)
    node.create_subscription(JointState, '/thruster/command', on_command, 100)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    warmup = 2.0
    deadline = time.monotonic() + warmup + 3.0 * cycles / rate + 30.0
    try:
        t_start = time.monotonic()
        while time.monotonic() < deadline and len(sends) < cycles:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - t_start < warmup:
                hop1.clear(); hop2.clear(); age.clear(); sends.clear()  # noqa: E702
            if any(p.poll() is not None for p in procs):
                raise RuntimeError('a node process died during the latency run')
    finally:
        stop_processes(procs)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    periods = np.diff(np.asarray(sends)) * 1e-6
    jitter = np.abs(periods - 1000.0 / rate)
    return dict(trigger=trigger, rate_hz=rate, cycles=len(sends),
                hop1_p50_ms=_pct(hop1, 50), hop1_p99_ms=_pct(hop1, 99),
                hop2_p50_ms=_pct(hop2, 50), hop2_p99_ms=_pct(hop2, 99),
                age_p50_ms=_pct(age, 50), age_p99_ms=_pct(age, 99),
                jitter_p99_ms=float(np.percentile(jitter, 99)) if jitter.size else float('nan'),
                missed_1p5=int(np.sum(periods > 1.5 * 1000.0 / rate)))


def _table(rows: list[dict], command: str) -> str:
    lines = [f'command: {command}',
             f'{"trigger":<9}{"Hz":>5}{"cycles":>8}  {"sonar->est p50/p99 ms":>22}  '
             f'{"est->cmd p50/p99 ms":>20}  {"data age p50/p99 ms":>20}  {"jitter p99 ms":>13}'
             f'{"periods>1.5x":>13}']
    for r in rows:
        lines.append(f'{r["trigger"]:<9}{r["rate_hz"]:>5.0f}{r["cycles"]:>8}  '
                     f'{r["hop1_p50_ms"]:>10.3f} / {r["hop1_p99_ms"]:<9.3f}  '
                     f'{r["hop2_p50_ms"]:>9.3f} / {r["hop2_p99_ms"]:<8.3f}  '
                     f'{r["age_p50_ms"]:>9.3f} / {r["age_p99_ms"]:<8.3f}  '
                     f'{r["jitter_p99_ms"]:>13.3f}{r["missed_1p5"]:>13}')
    return '\n'.join(lines)


def run(quick: bool = False) -> dict:
    """10,000 cycles at 100 Hz with trigger=estimate, and 2,000 with trigger=timer (quick: 10x
    fewer)."""
    scale = 10 if quick else 1
    rows = [measure(10000 // scale, 100.0, 'estimate'), measure(2000 // scale, 100.0, 'timer')]
    return dict(rows=rows, table=_table(rows, COMMAND + (' --quick' if quick else '')))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--cycles', type=int, default=None, help='control cycles to measure')
    ap.add_argument('--rate', type=float, default=100.0, help='sonar and control rate [Hz]')
    ap.add_argument('--trigger', choices=('estimate', 'timer'), default=None)
    ap.add_argument('--quick', action='store_true')
    args = ap.parse_args()
    if args.cycles is None and args.trigger is None:
        print(run(quick=args.quick)['table'])
        return 0
    row = measure(args.cycles or 10000, args.rate, args.trigger or 'estimate')
    print(_table([row], ' '.join([COMMAND] + sys.argv[1:])))
    return 0


if __name__ == '__main__':
    sys.exit(main())
