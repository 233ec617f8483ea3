"""CPU and memory of the estimator and controller processes beside the bare-rclpy floor.

For each clock mode (``wall``: the system clock; ``sim``: ``use_sim_time`` with ``/clock`` at
100 Hz, every step of a plant started alone; ``sim20``: ``/clock`` at 20 Hz, the control rate,
as the plant of ``auv-servo up`` / ``sim.launch.py`` publishes it, ``clock_rate_hz``) one run
starts, side by side on the same machine:

- a feeder publishing ``sonar/range`` at 20 Hz into each namespace below (and ``/clock``);
- the real ``range_estimator`` and ``sliding_mode_controller`` executables (shipped parameter
  files, nominal rates: sonar 20 Hz, control 20 Hz) in ``/real``;
- the floor: per node a bare ``rclpy.node.Node`` with the same subscriptions, publishers and
  timers (read from the real node classes), publishing a prebuilt message where the node
  publishes (the estimator per sonar return, the controller per control tick, diagnostics per
  diagnostics tick) and doing nothing else, once spun by ``SingleThreadedExecutor`` (waiting
  on a future that never completes, as ``spin()`` does; ``/floor_single``) and once by the
  nodes' own loop (``auv_msgs_util.node_main``: ``EventsExecutor.spin_once(0.1)``,
  ``/floor_events``).

Each process's CPU is its ``utime + stime`` (``/proc/<pid>/stat``) over the window divided by
the window's wall time (% of one core), RSS its ``VmRSS`` at the end. Targets: each node at most
1.2x its floor, and on sim time at most 1.2x its own wall-time figure. Run::

    .venv/bin/python benchmarks/bench_node_cpu.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
BIN = Path(sys.executable).parent
NODES = ('range_estimator', 'sliding_mode_controller')
FLOORS = ('single', 'events')
PLANT_HZ, SONAR_HZ = 100.0, 20.0
#: the clock modes: /clock rate [Hz] (None: the system clock)
MODES = {'wall': None, 'sim': 100.0, 'sim20': 20.0}
TARGET_RATIO = 1.2
#: per node: what it publishes on each message of a subscription / each tick of a timer
#: (relative topic names; the timers by period [s])
PUBLISHES: dict[str, dict[str, Any]] = {
    'range_estimator': {'on_message': {'sonar/range': ['range_estimate',
                                                       'range_estimator/return_status']},
                        'on_timer': {0.5: ['/diagnostics']}},
    'sliding_mode_controller': {'on_message': {},
                                'on_timer': {0.05: ['thruster/command', 'controller/state'],
                                             0.5: ['/diagnostics']}},
}


# -- the node's entities -------------------------------------------------------------------
def node_entities(node: str, sim_time: bool) -> dict[str, Any]:
    """The subscriptions, publishers and timers of the real ``node`` in namespace ``/x``
    (relative names), read from an instance in a throwaway context."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    if node == 'range_estimator':
        from auv_sonar_servo.range_estimator_node import RangeEstimatorNode as cls
    else:
        from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode as cls

    def rel(topic: str) -> str:
        return topic[len('/x/'):] if topic.startswith('/x/') else topic

    def type_name(t: Any) -> str:
        return f'{t.__module__.split(".")[0]}/msg/{t.__name__}'

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        n = cls(context=ctx, namespace='/x',
                parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
        try:
            return dict(
                subscriptions=sorted((rel(s.topic_name), type_name(s.msg_type))
                                     for s in n.subscriptions if s.topic_name != '/clock'),
                publishers=sorted((rel(p.topic_name), type_name(p.msg_type))
                                  for p in n.publishers if p.topic_name != '/parameter_events'),
                timers=sorted((t.timer_period_ns * 1e-9, t.clock.clock_type.name)
                              for t in n.timers))
        finally:
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


# -- child processes -----------------------------------------------------------------------
def _msg_class(type_name: str) -> Any:
    import importlib
    pkg, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def floor_main(spec: dict[str, Any], role: str, namespace: str, executor_kind: str,
               sim_time: bool) -> int:
    """The floor process of ``role``."""
    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    stop = []
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    node = Node(role, namespace=namespace,
                parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
    pubs = {topic: (node.create_publisher(_msg_class(t), topic, qos), _msg_class(t)())
            for topic, t in spec['publishers']}
    todo = PUBLISHES[role]

    def publisher(topics: list[str]) -> Any:
        chosen = [pubs[t] for t in topics]

        def publish(*_: Any) -> None:
            for pub, msg in chosen:
                pub.publish(msg)
        return publish

    for topic, t in spec['subscriptions']:
        node.create_subscription(_msg_class(t), topic,
                                 publisher(todo['on_message'].get(topic, [])), qos)
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    for period, clock_type in spec['timers']:
        topics = next((v for k, v in todo['on_timer'].items() if abs(k - period) < 1e-9), [])
        node.create_timer(period, publisher(topics),
                          clock=steady if clock_type == 'STEADY_TIME' else None)
    if executor_kind == 'single':
        from rclpy.executors import SingleThreadedExecutor
        executor: Any = SingleThreadedExecutor()
        executor.add_node(node)
        from rclpy.task import Future
        never = Future()
        while not stop:
            executor.spin_until_future_complete(never, timeout_sec=0.5)
    else:
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
        executor.add_node(node)
        while not stop:
            executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def feeder_main(namespaces: list[str], clock_hz: float | None) -> int:
    """Publish ``sonar/range`` at 20 Hz into each namespace (stamped with the feeder's time)
    and, on sim time, ``/clock`` at ``clock_hz`` (plant steps of 10 ms), until SIGINT."""
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Range

    stop = []
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('feeder')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    sonar = [node.create_publisher(Range, f'{ns}/sonar/range', qos) for ns in namespaces]
    clock_pub = node.create_publisher(Clock, '/clock', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    rng = np.random.default_rng(1)
    msg = Range(radiation_type=Range.ULTRASOUND, field_of_view=0.1, min_range=0.1,
                max_range=50.0, variance=0.00774)
    msg.header.frame_id = 'sonar'
    clock_msg = Clock()
    state = {'tick': 0}
    sonar_div = int(round(PLANT_HZ / SONAR_HZ))
    clock_div = int(round(PLANT_HZ / clock_hz)) if clock_hz else 0

    def tick() -> None:
        k = state['tick']
        state['tick'] += 1
        if clock_div:
            ns = k * int(1e9 / PLANT_HZ)
            if k % clock_div == 0:
                clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(ns, 1_000_000_000)
                clock_pub.publish(clock_msg)
        else:
            ns = node.get_clock().now().nanoseconds
        if k % sonar_div == 0:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            msg.range = float(5.0 + rng.uniform(-0.15, 0.15))
            for pub in sonar:
                pub.publish(msg)

    node.create_timer(1.0 / PLANT_HZ, tick)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while not stop:
        executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# -- measurement ---------------------------------------------------------------------------
def cpu_seconds(pid: int) -> float:
    """``utime + stime`` of ``pid`` [s]."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def rss_mb(pid: int) -> float:
    """``VmRSS`` of ``pid`` [MB]."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def measure_mode(clock_hz: float | None, warmup_s: float, window_s: float) -> dict[str, dict]:
    """One clock mode (/clock at ``clock_hz``, None: the system clock): every process side by
    side; CPU [% of a core] and RSS [MB] of each."""
    sim_time = clock_hz is not None
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    procs: dict[str, subprocess.Popen] = {}
    namespaces = ['/real'] + [f'/floor_{k}' for k in FLOORS]
    try:
        procs['feeder'] = subprocess.Popen(
            [sys.executable, str(HERE), '--child', 'feeder', '--clock-hz', str(clock_hz or 0),
             '--namespaces', ','.join(namespaces)], env=env, stderr=subprocess.DEVNULL)
        for node in NODES:
            procs[f'{node}'] = subprocess.Popen(
                [str(BIN / node), '--ros-args', '-r', '__ns:=/real', '--params-file',
                 str(ROOT / 'config' / f'{node}.yaml'), '-p',
                 f'use_sim_time:={"true" if sim_time else "false"}'],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            spec = json.dumps(node_entities(node, sim_time))
            for kind in FLOORS:
                procs[f'{node}/floor_{kind}'] = subprocess.Popen(
                    [sys.executable, str(HERE), '--child', 'floor', '--role', node,
                     '--namespaces', f'/floor_{kind}', '--executor', kind,
                     '--clock-hz', str(clock_hz or 0), '--spec', spec], env=env,
                    stderr=subprocess.DEVNULL)
        time.sleep(warmup_s)
        for name, p in procs.items():
            if p.poll() is not None:
                raise RuntimeError(f'{name} exited with status {p.returncode} during warm-up')
        pids = {k: p.pid for k, p in procs.items() if k != 'feeder'}
        t0, c0 = time.monotonic(), {k: cpu_seconds(pid) for k, pid in pids.items()}
        time.sleep(window_s)
        t1, c1 = time.monotonic(), {k: cpu_seconds(pid) for k, pid in pids.items()}
        return {k: dict(cpu_pct=100.0 * (c1[k] - c0[k]) / (t1 - t0), rss_mb=rss_mb(pid))
                for k, pid in pids.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def run(quick: bool = False) -> dict:
    """Both clock modes, each process measured side by side; ratios against the floors."""
    from auv_msgs_util.ros_domain import isolate_process
    lease = isolate_process()   # a ROS domain no other process uses, localhost only
    warmup_s, window_s = (4.0, 6.0) if quick else (6.0, 20.0)
    try:
        modes = {mode: measure_mode(hz, warmup_s, window_s) for mode, hz in MODES.items()}
    finally:
        lease.release()
    rows = []
    out: dict[str, Any] = dict(window_s=window_s, modes=modes, nodes={})
    for node in NODES:
        for mode in MODES:
            m = modes[mode]
            cpu = m[node]['cpu_pct']
            floors = {k: m[f'{node}/floor_{k}']['cpu_pct'] for k in FLOORS}
            ratio = cpu / floors['single'] if floors['single'] > 0 else float('inf')
            events = cpu / floors['events'] if floors['events'] > 0 else float('inf')
            entry = dict(cpu_pct=cpu, rss_mb=m[node]['rss_mb'],
                         floor_single_pct=floors['single'], floor_events_pct=floors['events'],
                         floor_rss_mb=m[f'{node}/floor_single']['rss_mb'],
                         ratio_to_floor=ratio, meets_floor_target=ratio <= TARGET_RATIO,
                         ratio_to_events_floor=events)
            if MODES[mode] is not None:
                wall = modes['wall'][node]['cpu_pct']
                entry['sim_over_wall'] = cpu / wall if wall > 0 else float('inf')
                entry['meets_sim_target'] = entry['sim_over_wall'] <= TARGET_RATIO
            out['nodes'][f'{node}/{mode}'] = entry
            rows.append((node, mode, entry))
    head = (f"{'node':<24} {'clock':<5} {'CPU %':>6} {'RSS MB':>7} {'floor %':>8} "
            f"{'floor MB':>8} {'events %':>9} {'x floor':>8} {'x events':>9} {'sim/wall':>9}")
    lines = [f'node CPU (% of one core over {window_s:g} s) beside the bare-rclpy floor '
             '(SingleThreadedExecutor; events = the nodes\' EventsExecutor loop), side by side',
             head, '-' * len(head)]
    for node, mode, e in rows:
        sim_wall = f"{e['sim_over_wall']:.2f}" if 'sim_over_wall' in e else ''
        lines.append(f"{node:<24} {mode:<5} {e['cpu_pct']:>6.2f} {e['rss_mb']:>7.1f} "
                     f"{e['floor_single_pct']:>8.2f} {e['floor_rss_mb']:>8.1f} "
                     f"{e['floor_events_pct']:>9.2f} {e['ratio_to_floor']:>8.2f} "
                     f"{e['ratio_to_events_floor']:>9.2f} {sim_wall:>9}")
    lines.append(f'targets: x floor <= {TARGET_RATIO}, sim/wall <= {TARGET_RATIO} (sim: /clock '
                 'at 100 Hz, every plant step; sim20: at 20 Hz, as auv-servo up runs the plant)')
    out['table'] = '\n'.join(lines)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true')
    ap.add_argument('--child', choices=('feeder', 'floor'), help=argparse.SUPPRESS)
    ap.add_argument('--role', help=argparse.SUPPRESS)
    ap.add_argument('--namespaces', default='', help=argparse.SUPPRESS)
    ap.add_argument('--executor', default='single', help=argparse.SUPPRESS)
    ap.add_argument('--clock-hz', type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument('--spec', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child == 'feeder':
        return feeder_main(args.namespaces.split(','), args.clock_hz or None)
    if args.child == 'floor':
        return floor_main(json.loads(args.spec), args.role, args.namespaces, args.executor,
                          args.clock_hz > 0)
    result = run(quick=args.quick)
    print(result['table'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
