"""``auv-servo run`` recording every topic against the same run without a bag, side by side,
and where a simulated second's time goes.

Usage: ``.venv/bin/python benchmarks/bench_run_record.py [--quick] [--base-dir DIR]
[--rounds R] [--duration S]`` (or via ``make bench``, the base tree from
``$AUV_BENCH_BASE_DIR``: a checkout of the previous revision with its own ``.venv``).

* ``auv-servo run --duration S`` (paper_step) as typed, recording (``--out``: every topic to
  ``OUT/bag``, zstd MCAP) and with ``--no-record``, in each tree, interleaved, the order
  reversed every other round: ``metrics.json``'s real-time factor (median of the rounds),
  recording / no bag in the same tree, and the current tree against the base;
* the same two runs in one process of this tree on the lockstep path before in-process
  delivery (``graph.DIRECT_DELIVERY`` off: every message through the middleware and the
  executor) and as shipped, interleaved: real-time factor and CPU per simulated second;
* messages per simulated second per topic (the current tree's bag);
* microseconds per message of each stage (one process, this tree): serialize
  (``serialize_message``; and :mod:`auv_plant_sim.graph.encode`'s encoder), publish
  through the middleware to a matched subscriber, take
  (``take_message``, raw), executor dispatch (publish to callback through the
  EventsExecutor, less the publish), the in-process delivery of the shipped path, and the
  recorder's write (``Rosbag2Writer.write_many``); and per tick, an EventsExecutor
  ``spin_once`` with nothing to do, a sim-time timer dispatched by the executor after a
  clock jump, and the same callback from the lockstep runner (``graph.LockstepTimer``).

Target (issue 33): >= 100x real time while recording, on the same machine as the no-bag
figure. Wall-clock figures on a shared machine compare only side by side: the table gives
the load average; CPU per simulated second is the steadier figure.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
COMMAND = '.venv/bin/python benchmarks/bench_run_record.py'
SCENARIO = 'paper_step'


def _auv_servo_run(tree: Path, out: Path, duration: float, record: bool) -> dict[str, Any]:
    cmd = [str(tree / '.venv' / 'bin' / 'auv-servo'), 'run', '--scenario', SCENARIO,
           '--duration', f'{duration:g}', '--out', str(out)] + ([] if record else ['--no-record'])
    proc = subprocess.run(cmd, cwd=tree, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f'{" ".join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}')
    metrics = json.loads((out / 'metrics.json').read_text())
    return dict(rtf=float(metrics['real_time_factor']), wall_s=float(metrics['wall_time_s']))


def _child(*args: str) -> dict[str, Any]:
    proc = subprocess.run([sys.executable, __file__, '--child', *args], cwd=ROOT,
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f'bench child {args} failed:\n{proc.stderr[-3000:]}')
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


# -- children (one fresh process each) -----------------------------------------------------
def _paths(duration: float, rounds: int) -> dict[str, Any]:
    """The lockstep path before in-process delivery and the shipped one, with and without a
    bag, interleaved in this process: real-time factors and CPU ms per simulated second."""
    from auv_msgs_util.ros_domain import isolate_process
    lease = isolate_process()
    from auv_plant_sim.graph import graph
    from auv_plant_sim.graph.run import run_scenario
    from auv_plant_sim.scenario.model import load_scenario
    scenario = load_scenario(SCENARIO)
    tmp = Path(tempfile.mkdtemp(prefix='bench_run_record_'))
    out: dict[str, list[dict[str, float]]] = {}
    try:
        run_scenario(scenario, duration_s=2.0)     # imports and first-use costs
        for r in range(rounds):
            order = [(p, rec) for p in ('before', 'shipped') for rec in (True, False)]
            for path, record in (order if r % 2 == 0 else order[::-1]):
                graph.DIRECT_DELIVERY = path == 'shipped'
                bag = tmp / f'bag_{r}_{path}_{record}'
                c0 = time.process_time()
                m = run_scenario(scenario, duration_s=duration,
                                 record_dir=bag if record else None).metrics
                cpu = time.process_time() - c0
                key = f"{path} {'recording' if record else 'no bag'}"
                out.setdefault(key, []).append(dict(rtf=m['real_time_factor'],
                                                    cpu_ms_per_sim_s=cpu / duration * 1e3))
                shutil.rmtree(bag, ignore_errors=True)
    finally:
        graph.DIRECT_DELIVERY = True
        shutil.rmtree(tmp, ignore_errors=True)
        lease.release()
    return out


def _per_call(fn: Any, n: int) -> tuple[float, float]:
    """Wall and CPU microseconds per call of ``fn()`` over ``n`` calls."""
    w, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    return (time.perf_counter() - w) / n * 1e6, (time.process_time() - c) / n * 1e6


def _stages(n: int) -> dict[str, Any]:
    """Microseconds per message of each stage and per tick of the executor (module
    docstring), on the graph's message types."""
    from auv_msgs_util.ros_domain import isolate_process
    lease = isolate_process()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock as ClockMsg
    from sensor_msgs.msg import JointState, Range

    from auv_msgs_util.rosbag2_mcap import Rosbag2Writer
    from auv_plant_sim.graph.delivery import deliver_in_process
    from auv_plant_sim.graph.encode import encoder_for
    from auv_plant_sim.graph.graph import LockstepTimer, lockstep_timers

    qos = QoSProfile(depth=n + 10, reliability=ReliabilityPolicy.RELIABLE)
    context = Context()
    rclpy.init(context=context)
    tmp = Path(tempfile.mkdtemp(prefix='bench_run_record_'))
    status = DiagnosticStatus(name='x', values=[KeyValue(key=f'k{i}', value='1.25')
                                                for i in range(16)])
    messages = {'sensor_msgs/Range': Range(range=5.0), 'nav_msgs/Odometry': Odometry(),
                'sensor_msgs/JointState': JointState(name=['p'] * 9, position=[1.0] * 9),
                'geometry_msgs/WrenchStamped': WrenchStamped(),
                'rosgraph_msgs/Clock': ClockMsg(),
                'diagnostic_msgs/DiagnosticArray': DiagnosticArray(status=[status])}
    rows: dict[str, dict[str, float]] = {}
    ticks: dict[str, float] = {}
    try:
        sender = rclpy.create_node('bench_sender', context=context)
        receiver = rclpy.create_node('bench_receiver', context=context)
        executor = EventsExecutor(context=context)
        executor.add_node(receiver)
        writer = Rosbag2Writer(tmp / 'bag')
        for i, (name, msg) in enumerate(messages.items()):
            kind = type(msg)
            topic = f'/bench_{i}'
            got = [0]
            pub = sender.create_publisher(kind, topic, qos)
            sub = receiver.create_subscription(
                kind, topic, lambda m, got=got: got.__setitem__(0, got[0] + 1), qos)
            deadline = time.monotonic() + 5.0
            while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.01)
            data = serialize_message(msg)
            ser = _per_call(lambda: serialize_message(msg), n)[1]
            encode = encoder_for(kind)
            enc = _per_call(lambda: encode(msg), n)[1] if encode is not None else float('nan')
            # publish (the subscriber matched, nothing taken), then take each raw
            publish = _per_call(lambda: pub.publish(msg), n)[1]
            time.sleep(0.05)
            c0, taken = time.process_time(), 0
            while sub.handle.take_message(kind, True) is not None:
                taken += 1
            take = (time.process_time() - c0) / max(taken, 1) * 1e6

            def one(pub: Any = pub, msg: Any = msg, got: list[int] = got) -> None:
                before = got[0]
                pub.publish(msg)
                while got[0] == before:
                    executor.spin_once(timeout_sec=0.1)

            dispatch_w, dispatch_c = _per_call(one, n)
            writer.add_topic(topic, name.replace('/', '/msg/'))
            batch = [(data, 0)] * 20
            write = _per_call(lambda: writer.write_many(topic, batch, 1), max(1, n // 20))[1] / 20
            # the shipped in-process delivery: to one callback of the same process
            node = rclpy.create_node(f'bench_direct_{i}', context=context)
            dpub = node.create_publisher(kind, topic + '_direct', qos)
            node.create_subscription(kind, topic + '_direct', lambda m: None, qos)
            deliver_in_process([node], {topic + '_direct'}, lambda t: None)
            direct = _per_call(lambda: dpub.publish(msg), n)[1]
            node.destroy_node()
            rows[name] = dict(bytes=len(data), serialize_us=ser, encode_us=enc,
                              publish_us=publish,
                              take_us=take, dispatch_us=dispatch_c - publish,
                              publish_to_callback_wall_us=dispatch_w, direct_us=direct,
                              write_us=write)
        writer.close()
        ticks['spin_once_idle_wall_us'], ticks['spin_once_idle_cpu_us'] = _per_call(
            lambda: executor.spin_once(timeout_sec=0.0), n)
        # a sim-time timer: the executor's dispatch after a clock jump, and the runner's call
        timed = rclpy.create_node('bench_timer', context=context,
                                  parameter_overrides=[Parameter('use_sim_time', value=True)])
        calls = [0]
        timed.create_timer(0.05, lambda: calls.__setitem__(0, calls[0] + 1))
        executor.add_node(timed)
        from rclpy.time import Time
        clock = timed.get_clock()
        t_ns = [0]

        def jump_and_dispatch() -> None:
            before = calls[0]
            t_ns[0] += 50_000_000
            clock.set_ros_time_override(Time(nanoseconds=t_ns[0], clock_type=clock.clock_type))
            while calls[0] == before:
                executor.spin_once(timeout_sec=0.1)

        ticks['timer_executor_wall_us'], ticks['timer_executor_cpu_us'] = _per_call(
            jump_and_dispatch, n)
        executor.remove_node(timed)
        [lockstep] = lockstep_timers([timed])

        def runner_call(timer: LockstepTimer = lockstep) -> None:
            t_ns[0] += 50_000_000
            timer.run_due(t_ns[0])

        ticks['timer_lockstep_wall_us'], ticks['timer_lockstep_cpu_us'] = _per_call(
            runner_call, n)
        executor.shutdown()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        rclpy.try_shutdown(context=context)
        lease.release()
    return dict(messages=rows, ticks=ticks)


def _topic_rates(bag: Path, duration: float) -> dict[str, float]:
    from auv_msgs_util.rosbag2_mcap import read_bag_info
    info = read_bag_info(bag)
    return {name: t.message_count / duration for name, t in sorted(info.topics.items())}


# -- the benchmark --------------------------------------------------------------------------
def run(quick: bool = False, base_dir: str | None = None, rounds: int = 3,
        duration: float | None = None) -> dict:
    """The figures of the module docstring; a dict with a ``table``."""
    base_dir = base_dir if base_dir is not None else os.environ.get('AUV_BENCH_BASE_DIR')
    base = Path(base_dir).resolve() if base_dir else None
    if base is not None and not (base / '.venv' / 'bin' / 'auv-servo').is_file():
        raise RuntimeError(f'--base-dir {base}: no .venv/bin/auv-servo there')
    duration = duration if duration is not None else (30.0 if quick else 120.0)
    rounds = 1 if quick else rounds
    trees = {'current': ROOT} | ({'base': base} if base is not None else {})
    load0 = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix='bench_run_record_'))
    runs: dict[str, dict[str, list[dict[str, float]]]] = {
        k: {'recording': [], 'no bag': []} for k in trees}
    rates: dict[str, float] = {}
    try:
        for r in range(rounds):
            order = [(t, rec) for t in trees for rec in (True, False)]
            for tree, record in (order if r % 2 == 0 else order[::-1]):
                out = tmp / f'{tree}_{r}_{record}'
                runs[tree]['recording' if record else 'no bag'].append(
                    _auv_servo_run(trees[tree], out, duration, record))
                if record and tree == 'current' and not rates:
                    rates = _topic_rates(out / 'bag', duration)
                shutil.rmtree(out, ignore_errors=True)
        paths = _child('paths', f'{duration:g}', str(max(1, rounds - 1) if not quick else 1))
        stages = _child('stages', '300' if quick else '2000')
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load1 = os.getloadavg()[0]

    def median(rs: list[dict[str, float]], key: str) -> float:
        return float(statistics.median(x[key] for x in rs))

    rtf = {t: {k: median(v, 'rtf') for k, v in kinds.items()} for t, kinds in runs.items()}
    lines = [f'command: {COMMAND}' + (' --quick' if quick else '')
             + (f' --base-dir {base}' if base else ''),
             f'1-min load average: {load0:.1f} at the start, {load1:.1f} at the end, on '
             f'{os.cpu_count()} cores (other processes share them: compare ratios)',
             f'auv-servo run --scenario {SCENARIO} --duration {duration:g} [--no-record], '
             f'{rounds} round(s) per tree and kind, interleaved; median real-time factor '
             '(metrics.json)', '',
             '| tree | recording | no bag | recording / no bag |', '|---|---|---|---|']
    for tree, v in rtf.items():
        lines.append(f"| {tree} | {v['recording']:.1f}x | {v['no bag']:.1f}x | "
                     f"{v['recording'] / v['no bag']:.2f} |")
    if 'base' in rtf:
        cur, bas = rtf['current'], rtf['base']
        lines.append(f"| current / base | {cur['recording'] / bas['recording']:.2f} | "
                     f"{cur['no bag'] / bas['no bag']:.2f} | |")
    lines += ['', 'one process of this tree, the lockstep path before in-process delivery '
              '(graph.DIRECT_DELIVERY off) and as shipped, interleaved:', '',
              '| path | real-time factor | CPU ms per simulated s |', '|---|---|---|']
    for key, v in paths.items():
        lines.append(f'| {key} | {median(v, "rtf"):.1f}x | {median(v, "cpu_ms_per_sim_s"):.2f} |')
    shipped = median(paths['shipped recording'], 'cpu_ms_per_sim_s')
    before = median(paths['before recording'], 'cpu_ms_per_sim_s')
    lines.append(f'CPU per simulated second while recording: {before / shipped:.2f}x less '
                 'than before')
    lines += ['', 'messages per simulated second: ' + ', '.join(
        f'{t} {r:g}' for t, r in rates.items()) + f' (total {sum(rates.values()):g})', '',
              'CPU microseconds per message (serialize: rclpy\'s serialize_message; encode: '
              'graph.encode\'s struct encoder; dispatch: publish to callback through the '
              'EventsExecutor less the publish; direct: the shipped in-process delivery to '
              'one callback):', '',
              '| type | bytes | serialize | encode | publish | take | dispatch | direct | write |',
              '|---|---|---|---|---|---|---|---|---|']
    for name, s in stages['messages'].items():
        lines.append(f"| {name} | {s['bytes']} | {s['serialize_us']:.1f} | "
                     f"{s['encode_us']:.1f} | {s['publish_us']:.1f} | {s['take_us']:.1f} | "
                     f"{s['dispatch_us']:.1f} | "
                     f"{s['direct_us']:.1f} | {s['write_us']:.1f} |")
    t = stages['ticks']
    lines += ['', f"per tick: EventsExecutor spin_once with nothing to do "
              f"{t['spin_once_idle_cpu_us']:.1f} us CPU ({t['spin_once_idle_wall_us']:.1f} "
              f"wall); a sim-time timer after a clock jump through the executor "
              f"{t['timer_executor_cpu_us']:.1f} us CPU ({t['timer_executor_wall_us']:.1f} "
              f"wall), from the lockstep runner {t['timer_lockstep_cpu_us']:.1f} us CPU"]
    return dict(runs=runs, real_time_factor=rtf, paths=paths, topic_rates=rates,
                stages=stages, load_average=[load0, load1], table='\n'.join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='30 s runs, one round')
    ap.add_argument('--base-dir', help='base tree with its .venv (default $AUV_BENCH_BASE_DIR)')
    ap.add_argument('--rounds', type=int, default=3, help='runs per tree and kind (default 3)')
    ap.add_argument('--duration', type=float, default=None,
                    help='simulated seconds per run (default 120; --quick 30)')
    ap.add_argument('--child', nargs='+', help=argparse.SUPPRESS)   # internal: one measurement
    args = ap.parse_args(argv)
    if args.child:
        mode, *rest = args.child
        result = (_paths(float(rest[0]), int(rest[1])) if mode == 'paths'
                  else _stages(int(rest[0])))
        print(json.dumps(result))
        return 0
    if args.rounds < 1:
        ap.error(f'--rounds {args.rounds}: must be >= 1')
    if args.duration is not None and not args.duration > 0:
        ap.error(f'--duration {args.duration}: must be > 0')
    print(run(quick=args.quick, base_dir=args.base_dir, rounds=args.rounds,
              duration=args.duration)['table'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
