"""Hostile publishers on /sonar/range: garbage and floods are screened, control is kept.

In process: the graph on sim time (lockstep, deterministic) plus a "hostile" node in the same
executor publishing on /sonar/range between the plant's steps; after each burst the executor
is drained so the lockstep of the real loop is unchanged. Cross process: a real-time flood
publisher subprocess against a real-time plant and estimator. Each test has its own rclpy
Context (see conftest.py for the domain isolation); every wait is bounded.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Range

from auv_msgs_util.ros_params import ns_to_stamp, stamp_to_ns
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.graph.graph import Graph
from auv_sonar_servo.estimator_pipeline import ScreeningParams
from process_helpers import exit_ok

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def rss_kb() -> int:
    with open('/proc/self/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    raise RuntimeError('no VmRSS')


class Hostile:
    """A node in the graph's executor publishing on /sonar/range and listening to /diagnostics."""

    def __init__(self, graph: Graph) -> None:
        self.graph = graph
        self.node = rclpy.create_node('hostile_sonar', context=graph.context)
        self.pub = self.node.create_publisher(Range, '/sonar/range', RELIABLE)
        self.diagnostics: list[DiagnosticStatus] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
        graph.executor.add_node(self.node)
        self.sent = 0
        graph.spin_until(lambda: self.pub.get_subscription_count() >= 1, 'the estimator '
                         'subscription matched by the hostile publisher')

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.diagnostics.extend(s for s in msg.status if s.name == 'range_estimator')

    def send(self, rng: float, stamp_ns: int, frame: str = 'sonar',
             radiation: int = Range.ULTRASOUND) -> None:
        msg = Range(radiation_type=radiation, min_range=0.1, max_range=50.0, range=rng,
                    field_of_view=0.1, variance=0.0)
        msg.header.frame_id = frame
        msg.header.stamp = ns_to_stamp(max(stamp_ns, 0))
        self.pub.publish(msg)
        self.sent += 1

    def drain(self, timeout_s: float = 5.0) -> None:
        """Spin until the estimator takes no more messages (bounded)."""
        est, ctl = self.graph.estimator, self.graph.controller
        deadline = time.monotonic() + timeout_s
        idle = 0
        last = est.received
        while idle < 3:
            assert time.monotonic() < deadline, 'hostile messages not drained'
            self.graph.executor.spin_once(timeout_sec=0.001)
            if est.received == last and ctl.estimates_received >= est.published:
                idle += 1
            else:
                idle, last = 0, est.received


def run_hostile(scenario: Any, attack: Callable[[Hostile, int], None], *,
                context: Context) -> dict[str, Any]:
    """Run ``scenario`` in lockstep, calling ``attack(hostile, step)`` after every plant step."""
    graph = Graph(scenario, context=context)
    plant, est, ctl = graph.plant, graph.estimator, graph.controller
    commands = [0]
    orig = ctl.command_pub.publish

    def count(msg: Any) -> None:
        commands[0] += 1
        orig(msg)

    ctl.command_pub.publish = count
    t, x = [], []
    rss = {}
    try:
        hostile = Hostile(graph)
        steps = int(round(scenario.duration_s * scenario.plant_rate_hz))
        plant.publish_clock_now()
        for k in range(steps):
            t.append(plant.sim_time_s)
            x.append(plant.position - plant.sonar.params.target_position)
            graph.step_sim()
            attack(hostile, k)
            if k == int(2.0 * scenario.plant_rate_hz):
                rss['start'] = rss_kb()
        rss['end'] = rss_kb()
        hostile.drain()
        result = dict(t=np.array(t), x=np.array(x), setpoint=scenario.setpoint_m,
                      counts={k: int(v) for k, v in est.estimator.counts.items()},
                      screened=dict(est.screened), received=est.received,
                      processed=est.processed, sonar_published=plant.published['/sonar/range'],
                      hostile_sent=hostile.sent, commands=commands[0],
                      ticks=int(round(scenario.duration_s * scenario.control_rate_hz)),
                      diagnostics=list(hostile.diagnostics), rss_kb=rss,
                      failsafe_cycles=ctl.failsafe_cycles,
                      final_status=est.diagnostic_status())
    finally:
        graph.close()
        hostile.node.destroy_node()
    return result


def _context() -> Context:
    ctx = Context()
    rclpy.init(context=ctx)
    return ctx


@pytest.mark.graph
def test_garbage_interleaved_with_the_real_sonar_is_screened_and_control_converges():
    sc = load_scenario('paper_step').replace(duration_s=30.0)
    rng = np.random.default_rng(7)
    sonar_div = sc.sonar_div
    ms = 1_000_000
    ticks = []

    def attack(h: Hostile, k: int) -> None:
        # right after the real return at t_k (step k) was filtered, 8 hostile messages:
        if k % sonar_div or k < 50:
            return
        last = stamp_to_ns(h.graph.plant._range_msg.header.stamp)      # t_k on the wire
        r = lambda: float(rng.uniform(0.1, 50.0))                       # noqa: E731
        h.send(r(), last + 30 * ms, frame='evil_sonar')                 # foreign frame
        h.send(r(), last + 30 * ms, radiation=Range.INFRARED)           # foreign type
        h.send(r(), last)                                               # duplicate stamp
        h.send(r(), last - 1000 * ms)                                   # backwards
        h.send(r(), last + 1 * ms)                                      # flood (< 5 ms)
        h.send(float('nan'), last + 10 * ms)                            # invalid value
        h.send(r(), last + 20 * ms)                                     # plausible: gate
        h.send(r(), last + 22 * ms)                                     # flood again
        ticks.append(k)
        h.drain()

    ctx = _context()
    try:
        res = run_hostile(sc, attack, context=ctx)
    finally:
        rclpy.try_shutdown(context=ctx)
    n = len(ticks)
    s, c = res['screened'], res['counts']
    assert n > 500
    assert res['received'] == res['sonar_published'] + res['hostile_sent'] == \
        res['sonar_published'] + 8 * n
    assert s['foreign'] == 2 * n
    assert s['out_of_order'] == 2 * n
    assert s['flood'] == 2 * n
    assert c['invalid'] == n                                   # the NaNs, and nothing else
    # the plausible-looking random ranges reach the gate: almost all rejected
    hostile_gated = c['rejected'] + c['accepted'] + c['initialized'] + c['reacquired'] \
        - res['sonar_published']
    assert hostile_gated == n
    assert c['rejected'] >= 0.9 * n
    assert c['reacquired'] == 0
    # every real return was processed (never displaced by the hostile ones)
    assert res['processed'] == res['sonar_published'] + 2 * n
    # visible on /diagnostics
    warned = [d for d in res['diagnostics'] if d.level == DiagnosticStatus.WARN
              and 'dropped returns' in d.message]
    assert warned and all(k in warned[-1].message for k in ('foreign', 'out_of_order', 'flood'))
    last = {kv.key: kv.value for kv in res['diagnostics'][-1].values}
    assert int(last['foreign']) > 0 and int(last['out_of_order']) > 0
    assert int(last['flood']) > 0 and int(last['invalid']) > 0
    # control still converges, commands at every control tick
    e = res['x'] - res['setpoint']
    assert abs(e[-1]) < 0.05
    assert np.max(np.abs(e[res['t'] > 20.0])) < 0.15
    assert abs(res['commands'] - res['ticks']) <= 1
    # only 'no estimate yet' at the start, while the first estimate is confirmed
    assert res['failsafe_cycles'] <= ScreeningParams().confirm_count - 1


FLOOD_BURST = 100                  # hostile messages per 10 ms plant step: 10 kHz equivalent
FLOOD_MAX_RATE_NS = int(1e9 / 200.0)    # the estimator's default max_rate_hz


def flood_attack(h: Hostile, k: int) -> None:
    """Each plant step, FLOOD_BURST returns of the right frame and type stamped within
    1/max_rate_hz of the last real return (also benchmarks/bench_hostile.py's flood)."""
    last = stamp_to_ns(h.graph.plant._range_msg.header.stamp)
    for j in range(FLOOD_BURST):
        h.send(3.0, last + 1 + (j * (FLOOD_MAX_RATE_NS - 2)) // FLOOD_BURST)
    h.drain()


@pytest.mark.graph
def test_flood_keeps_estimator_rate_memory_and_control_period():
    sc = load_scenario('paper_step').replace(duration_s=12.0)
    ctx = _context()
    try:
        res = run_hostile(sc, flood_attack, context=ctx)
    finally:
        rclpy.try_shutdown(context=ctx)
    s, c = res['screened'], res['counts']
    sonar = res['sonar_published']
    assert res['hostile_sent'] == FLOOD_BURST * int(sc.duration_s * sc.plant_rate_hz)
    # the estimator keeps its rate: exactly the real returns were processed
    assert res['processed'] == sonar == int(sc.duration_s * sc.sonar_rate_hz)
    assert sum(c.values()) == sonar and c['rejected'] == 0
    # every flood message that arrived was counted; QoS depth 10 bounds what is queued
    assert s['flood'] > 0
    assert s['flood'] == res['received'] - sonar
    assert s['foreign'] == 0 and s['out_of_order'] == 0
    # (memory growth over the ~120,000 hostile messages: benchmarks/bench_hostile.py)
    # the controller keeps its period
    assert abs(res['commands'] - res['ticks']) <= 1
    assert res['failsafe_cycles'] <= ScreeningParams().confirm_count - 1
    e = res['x'] - res['setpoint']
    assert abs(e[-1]) < 0.1
    # and the event is on /diagnostics
    warned = [d for d in res['diagnostics'] if d.level == DiagnosticStatus.WARN
              and 'dropped returns' in d.message and 'flood' in d.message]
    assert len(warned) >= 0.8 * len(res['diagnostics']) - 2
    assert int({kv.key: kv.value for kv in res['diagnostics'][-1].values}['flood']) > 0


# -- cross process -----------------------------------------------------------------------
FLOOD_SCRIPT = r'''
import sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Range
duration = float(sys.argv[1])
rate = float(sys.argv[2])          # messages/s, 0 = as fast as possible
rclpy.init()
node = rclpy.create_node('flood_sonar')
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(Range, '/sonar/range', qos)
latest = {}
def on_range(m):
    if m.header.frame_id == 'sonar' and m.range != 3.0:
        latest['ns'] = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
node.create_subscription(Range, '/sonar/range', on_range, qos)
msg = Range(radiation_type=Range.ULTRASOUND, min_range=0.1, max_range=50.0, range=3.0)
msg.header.frame_id = 'sonar'
sent, j = 0, 0
t_end = None
while True:
    rclpy.spin_once(node, timeout_sec=0.0)
    if 'ns' not in latest:
        time.sleep(0.01)
        continue
    if t_end is None:
        # wait (bounded) until the estimator (and our own subscription) matched the publisher
        wait_end = time.monotonic() + 10.0
        while pub.get_subscription_count() < 2 and time.monotonic() < wait_end:
            rclpy.spin_once(node, timeout_sec=0.05)
        time.sleep(0.3)
        t_end = time.monotonic() + duration
        print('FLOODING', flush=True)
    if time.monotonic() > t_end:
        break
    for _ in range(10):
        j = (j + 1) % 4000
        ns = latest['ns'] + 1000 * (j + 1)        # within 5 ms of the newest real return
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 10**9)
        pub.publish(msg)
        sent += 1
    if rate > 0:
        ahead = sent / rate - (time.monotonic() - (t_end - duration))
        if ahead > 0:
            time.sleep(ahead)
print('SENT', sent, flush=True)
node.destroy_node()
rclpy.shutdown()
'''


def _start(spawn, exe: str, params: str, *extra: str):
    return spawn([BIN / exe, '--ros-args', '--params-file', ROOT / 'config' / params, *extra])


@pytest.mark.process
def test_cross_process_realtime_flood_is_survived(spawn):
    procs = [
        _start(spawn, 'plant_sim', 'plant_sim.yaml', '-p', 'publish_clock:=false', '-p',
               'current:=0.0', '-p', 'noise_model:=none'),
        # coast 0.5 s: this test judges the screening of a flood, not the re-initialisation
        # after a gap; with the default 0.2 s a loaded machine's delivery stall of 0.3 s
        # starts a fresh filter whose 10 confirming returns (0.5 s) the estimate rate counts
        _start(spawn, 'range_estimator', 'range_estimator.yaml', '-p', 'use_sim_time:=false',
               '-p', 'coast_timeout_s:=0.5'),
    ]
    ctx = _context()
    node = rclpy.create_node('flood_probe', context=ctx)
    est_times: list[float] = []
    diags: list[tuple[float, dict[str, str]]] = []
    est_stamps: list[float] = []      # header stamps: the plant's wall clock
    truth_stamps: list[float] = []

    def stamp_s(m: Odometry) -> float:
        return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9

    def on_estimate(m: Odometry) -> None:
        est_times.append(time.monotonic())
        est_stamps.append(stamp_s(m))

    node.create_subscription(Odometry, '/range_estimate', on_estimate, 100)
    # the plant publishes /truth/odom with each sonar return (both 20 Hz, the same stamp): the
    # reference the estimate rate is compared with, counted by the messages' own stamps, so
    # neither a loaded machine slowing every process nor delivery jitter moves the ratio
    node.create_subscription(Odometry, '/truth/odom',
                             lambda m: truth_stamps.append(stamp_s(m)), 100)
    windows: dict[str, tuple[float, float]] = {}     # wall-clock (time.time) windows

    def ratio(window: str) -> float:
        # the fraction of the plant's returns in the window (by the truth stamps this probe
        # received) that got an estimate with the same stamp: a truth message the probe lost
        # under load, or an estimate of a flood message, does not move it
        t_start, t_end = windows[window]
        estimated = set(est_stamps)
        truth = [t for t in truth_stamps if t_start <= t < t_end]
        return sum(t in estimated for t in truth) / max(len(truth), 1)

    def on_diag(msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name == 'range_estimator':
                diags.append((time.monotonic(), {kv.key: kv.value for kv in s.values}))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    flood = None
    phases: dict[str, dict[str, float]] = {}

    def spin_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
            for p in procs:
                assert p.poll() is None, p.stderr_text(2000)

    try:
        deadline = time.monotonic() + 30.0
        while len(est_times) < 20:
            assert time.monotonic() < deadline, 'no estimates from the estimator process'
            spin_for(0.1)
        spin_for(1.0)
        t0 = time.time()
        spin_for(2.0)
        windows['before'] = (t0, time.time())
        for name, rate in (('paced', 2000.0), ('unlimited', 0.0)):
            flood = spawn([sys.executable, '-c', FLOOD_SCRIPT, '4.0', str(rate)],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            assert flood.stdout.readline().strip() == 'FLOODING', flood.stderr.read()[-2000:]
            spin_for(0.5)
            t1 = time.time()
            spin_for(3.0)
            windows[name + ' during'] = (t1, time.time())
            out, errs = flood.communicate(timeout=30)
            assert flood.returncode == 0, errs[-2000:]
            sent = int(out.split('SENT')[1].split()[0])
            spin_for(1.0)
            t2 = time.time()
            spin_for(2.0)
            windows[name + ' after'] = (t2, time.time())
            phases[name] = dict(sent=sent,
                                flood=int(diags[-1][1]['flood']),
                                out_of_order=int(diags[-1][1]['out_of_order']))
        spin_for(0.5)    # the last window's messages arrive
        assert all(p.poll() is None for p in procs), 'the estimator or plant died'
    finally:
        if flood is not None:
            spawn.stop(flood, sig=signal.SIGKILL)
        # the test's participant is deleted first, while the processes' stay up: one deleted
        # as others leave can livelock in Fast DDS 2.14 (README, Stopping a node)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        spawn.stop(*procs, sig=signal.SIGTERM)
    rate_before = ratio('before')
    for name in phases:
        phases[name].update(during=ratio(name + ' during'), after=ratio(name + ' after'))
    print(f'plant returns with an estimate before {rate_before:.2f}; {phases}')
    paced, unlimited = phases['paced'], phases['unlimited']
    # the fraction of the plant's returns in each wall window with an estimate (1.0 = every one)
    assert 0.75 <= rate_before <= 1.25, rate_before
    # a 2 kHz flood (100x the sonar rate): screened, the real sonar is processed at its rate
    # (the flooder's throughput, and how many real returns the estimator keeps up with during
    # the flood, depend on the machine's load: printed above, not asserted)
    assert paced['sent'] > 0, paced
    # (not every message reaches the estimator: keep-last 10 queues shed the excess)
    # the flooder stamps relative to the newest real return it saw; its own messages delay
    # that in its queue, so most stamps are already stale at the estimator and are counted as
    # out_of_order, the rest (within 1/max_rate_hz of the newest real one) as flood
    assert paced['flood'] + paced['out_of_order'] > 0.1 * paced['sent'], paced
    assert 0.75 <= paced['after'] <= 1.25, paced
    # flooding as fast as Python can (~30 kHz on a 2-core machine): the estimator survives
    # and counts it, but the depth-10 queue evicts real returns, so the processed rate drops
    # during the flood (measured, not asserted); it recovers as soon as the flood stops
    # screened as flood or, when its stamps are already stale on arrival (a loaded machine),
    # as out of order: which of the two depends on the queueing delay, not on the rule
    assert unlimited['sent'] > 0, unlimited
    assert unlimited['flood'] + unlimited['out_of_order'] > 0.1 * unlimited['sent'], unlimited
    assert 0.75 <= unlimited['after'] <= 1.25, unlimited
    assert all(exit_ok(p.returncode, p.stderr_text(None)) for p in procs), [
        (p.returncode, p.stderr_text(1500)) for p in procs]
