"""``analyze_bag`` throughput: a synthetic 1,000,000-message bag (target <= 10 s).

The bag mixes the graph's topics at its real ratios (per 50 ms tick: /sonar/range Range,
/truth/odom and /range_estimate Odometry, /thruster/command and /controller/state JointState;
/diagnostics at 2 Hz), serialized with ``rclpy.serialization.serialize_message`` (one template
per type, stamps and values patched per message) and written with ``Rosbag2Writer``. Run::

    AMENT_PREFIX_PATH=.venv .venv/bin/python benchmarks/bench_analysis.py [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import struct
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')
for sub in ('auv_msgs_util', 'auv_sonar_servo', 'auv_plant_sim'):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / sub))

COMMAND = 'AMENT_PREFIX_PATH=.venv .venv/bin/python benchmarks/bench_analysis.py'
TARGET_S = 10.0


def _templates() -> dict[str, tuple[bytes, int]]:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState, Range
    r = Range(radiation_type=0, field_of_view=0.2, min_range=0.1, max_range=50.0, range=5.0)
    r.header.frame_id = 'sonar'
    truth = Odometry(child_frame_id='base_link')
    truth.header.frame_id = 'odom'
    est = Odometry(child_frame_id='base_link')
    est.header.frame_id = 'sonar_target'
    est.pose.covariance = [0.003] + [0.0] * 35
    est.twist.covariance = [0.15] + [0.0] * 35
    cmd = JointState(name=['propeller'], velocity=[100.0])
    state = JointState(name=['sigma', 'lambda1_x_err', 'lambda2_z', 'z', 'switching', 'x_err',
                             'xdot_err', 'n_unlimited'], position=[0.1] * 8)
    diag = DiagnosticArray(status=[
        DiagnosticStatus(name='range_estimator', values=[
            KeyValue(key='nis', value='0.5'), KeyValue(key='gate_threshold', value='10.83'),
            KeyValue(key='accepted', value='1'), KeyValue(key='rejected', value='0'),
            KeyValue(key='invalid', value='0')]),
        DiagnosticStatus(name='sliding_mode_controller', values=[
            KeyValue(key='setpoint_m', value='-2.0'),
            KeyValue(key='failsafe_cycles', value='0')])])
    # value offsets (in the CDR bytes) patched per message
    return {'range': (serialize_message(r), 36), 'truth': (serialize_message(truth), 40),
            'est': (serialize_message(est), 48), 'cmd': (serialize_message(cmd), 48),
            'state': (serialize_message(state), None), 'diag': (serialize_message(diag), None)}


def make_bag(path: Path, n_messages: int) -> int:
    """Write a synthetic bag of about ``n_messages`` messages; returns the exact count."""
    from auv_msgs_util.rosbag2_mcap import Rosbag2Writer
    tpl = _templates()
    topics = [('/sonar/range', 'sensor_msgs/msg/Range', 'range'),
              ('/truth/odom', 'nav_msgs/msg/Odometry', 'truth'),
              ('/range_estimate', 'nav_msgs/msg/Odometry', 'est'),
              ('/thruster/command', 'sensor_msgs/msg/JointState', 'cmd'),
              ('/controller/state', 'sensor_msgs/msg/JointState', 'state')]
    stamp = struct.Struct('<iI')
    f32, f64 = struct.Struct('<f'), struct.Struct('<d')
    count = 0
    with Rosbag2Writer(path, flush_period_s=1e9) as w:
        for topic, type_name, _ in topics:
            w.add_topic(topic, type_name)
        w.add_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray')
        ticks = int(math.ceil(n_messages / 5.1))
        for k in range(ticks):
            ns = k * 50_000_000
            sec, nsec = divmod(ns, 10**9)
            x = -2.0 - 3.0 * math.exp(-k / 200.0) + 0.01 * math.sin(k)
            for topic, _type, key in topics:
                data, off = tpl[key]
                b = bytearray(data)
                stamp.pack_into(b, 4, sec, nsec)
                if key == 'range':
                    f32.pack_into(b, off, -x + 0.005 * math.sin(7 * k))
                elif key == 'truth':
                    # position.x: after the two frame ids (offset found from the template)
                    f64.pack_into(b, _odom_x_offset(data), x + 5.0)
                elif key == 'est':
                    f64.pack_into(b, _odom_x_offset(data), x + 0.003 * math.cos(3 * k))
                w.write(topic, bytes(b), ns)
                count += 1
                if count >= n_messages:
                    return count
            if k % 10 == 0:
                b = bytearray(tpl['diag'][0])
                stamp.pack_into(b, 4, sec, nsec)
                w.write('/diagnostics', bytes(b), ns)
                count += 1
                if count >= n_messages:
                    return count
    return count


_ODOM_X: dict[bytes, int] = {}


def _odom_x_offset(data: bytes) -> int:
    key = data[:64]
    if key not in _ODOM_X:
        (n,) = struct.unpack_from('<I', data, 12)
        p = 12 + n
        p = (p + 3) & ~3
        (m,) = struct.unpack_from('<I', data, p + 4)
        p = (p + 4 + m + 7) & ~7
        _ODOM_X[key] = p + 4
    return _ODOM_X[key]


def run(quick: bool = False) -> dict:
    """Synthesise the bag and time ``analyze_bag`` (metrics only, then with plots)."""
    from auv_plant_sim.analysis.cli import analyze_bag
    n = 100_000 if quick else 1_000_000
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bench_bag'
        t0 = time.perf_counter()
        count = make_bag(bag, n)
        t_make = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in bag.iterdir())
        t0 = time.perf_counter()
        m = analyze_bag(bag, progress=False)
        t_metrics = time.perf_counter() - t0
        t0 = time.perf_counter()
        analyze_bag(bag, out_dir=Path(tmp) / 'out', progress=False)
        t_plots = time.perf_counter() - t0
    assert m['message_count'] == count
    rate = count / t_metrics
    table = '\n'.join([
        f'analyze_bag on a synthetic {count:,}-message bag ({size / 1e6:.1f} MB zstd MCAP)',
        f'  write bag (serialize_message templates + Rosbag2Writer)  {t_make:7.2f} s',
        f'  analyze_bag, metrics only                                {t_metrics:7.2f} s'
        f'  ({rate / 1e3:.0f} k msg/s; target <= {TARGET_S:.0f} s for 1 M)',
        f'  analyze_bag, metrics + 5 PNG plots                       {t_plots:7.2f} s',
        f'  command: {COMMAND}' + (' --quick' if quick else '')])
    return {'messages': count, 'bag_bytes': size, 'write_s': t_make,
            'analyze_s': t_metrics, 'analyze_with_plots_s': t_plots,
            'messages_per_s': rate, 'target_s': TARGET_S, 'quick': quick,
            'meets_target': (t_metrics * 1_000_000 / count) <= TARGET_S, 'table': table}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='100,000 messages instead of 1 M')
    args = ap.parse_args()
    r = run(quick=args.quick)
    print(r['table'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
