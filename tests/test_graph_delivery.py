"""In-process delivery of the lockstep graph (auv_plant_sim.graph.delivery, graph.LockstepTimer):
a late subscriber still gets every topic, the graph's own nodes see what the wire would have
carried, and the runner's timers keep rcl's schedule. Each test has its own rclpy Context."""

from __future__ import annotations

import time

import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Range

from auv_plant_sim.graph import graph as graph_module
from auv_plant_sim.graph.delivery import deliver_in_process, wire_rounding
from auv_plant_sim.graph.graph import Graph, LockstepTimer
from auv_plant_sim.graph.run import run_scenario
from auv_plant_sim.scenario.model import load_scenario

pytestmark = pytest.mark.graph
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def test_a_late_subscriber_gets_every_message_from_then_on(context):
    """Nothing is published on the middleware while only the graph listens; a subscriber that
    joins mid-run receives each later message of the topic, and the loop is unchanged."""
    sc = load_scenario('paper_step').replace(duration_s=4.0)
    graph = Graph(sc, context=context)
    plant = graph.plant
    listener = rclpy.create_node('late_listener', context=context)
    got: list[float] = []
    try:
        steps = int(round(sc.duration_s * sc.plant_rate_hz))
        plant.publish_clock_now()
        for _ in range(steps // 2):
            graph.step_sim()
        sub = listener.create_subscription(Odometry, '/truth/odom',
                                           lambda m: got.append(m.pose.pose.position.x),
                                           RELIABLE)
        graph.executor.add_node(listener)
        pub = plant.odom_pub
        deadline = time.monotonic() + 5.0
        while pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, 'the late subscription never matched'
            graph.executor.spin_once(timeout_sec=0.01)
        sent_before = plant.published['/truth/odom']
        for _ in range(steps - steps // 2):
            graph.step_sim()
        sent = plant.published['/truth/odom'] - sent_before
        deadline = time.monotonic() + 5.0
        while len(got) < sent:
            assert time.monotonic() < deadline, f'{len(got)} of {sent} messages arrived'
            graph.executor.spin_once(timeout_sec=0.01)
        assert sent > 0 and len(got) == sent
        assert got[-1] == pytest.approx(plant.position, abs=0.5)
        listener.destroy_subscription(sub)
    finally:
        graph.close()
        listener.destroy_node()


def test_direct_delivery_gives_the_metrics_of_the_middleware_path(context, monkeypatch):
    """The same run, every message through the middleware (DIRECT_DELIVERY off) and delivered
    in-process: the histories and the metrics are the same to the bit."""
    sc = load_scenario('sonar_spikes').replace(duration_s=6.0)
    shipped = run_scenario(sc, context=context)
    monkeypatch.setattr(graph_module, 'DIRECT_DELIVERY', False)
    before = run_scenario(sc, context=context)
    assert shipped.x.tobytes() == before.x.tobytes()
    assert shipped.n.tobytes() == before.n.tobytes()
    skip = {'wall_time_s', 'real_time_factor'}
    assert ({k: v for k, v in shipped.metrics.items() if k not in skip}
            == {k: v for k, v in before.metrics.items() if k not in skip})


def test_a_range_reaches_its_subscriber_as_the_wire_carries_it(context):
    """sensor_msgs/Range has 32-bit float fields: the callback sees them rounded as a
    subscription would, and the recorder's bytes decode to the same message."""
    assert wire_rounding(Range) == ('field_of_view', 'min_range', 'max_range', 'range',
                                    'variance')
    assert wire_rounding(Odometry) == ()
    node = rclpy.create_node('direct_range', context=context)
    got: list[Range] = []
    queue: list[tuple[bytes, int]] = []
    try:
        pub = node.create_publisher(Range, '/direct/range', RELIABLE)
        node.create_subscription(Range, '/direct/range', got.append, RELIABLE)
        assert deliver_in_process([node], {'/direct/range'}, lambda t: queue) == [
            '/direct/range']
        sent = Range(range=0.1, min_range=0.3, max_range=50.7, field_of_view=0.2,
                     variance=1e-3)
        wire = deserialize_message(serialize_message(sent), Range)
        pub.publish(sent)
        assert len(got) == 1 and len(queue) == 1
        assert got[0] == wire and got[0].range != 0.1
        assert deserialize_message(queue[0][0], Range) == wire
    finally:
        node.destroy_node()


def test_lockstep_timer_keeps_rcls_schedule():
    """Due at next_ns, then one period later; a skipped period is called once and the next
    call moves past now, as rcl_timer_call does."""
    calls: list[int] = []
    timer = LockstepTimer(50, 50, lambda: calls.append(1))
    timer.run_due(49)
    assert calls == [] and timer.next_ns == 50
    timer.run_due(50)
    assert calls == [1] and timer.next_ns == 100
    timer.run_due(260)                 # 100, 150, 200, 250 missed: one call
    assert calls == [1, 1] and timer.next_ns == 300


def test_the_struct_encoders_give_what_rclpy_serializes():
    """Each graph type's encoder (graph.encode) decodes to the message rclpy's own
    serialization decodes to, over varied strings, stamps, sequences and special floats."""
    import math
    import random

    from geometry_msgs.msg import WrenchStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from auv_plant_sim.graph.encode import encoder_for

    rng = random.Random(7)

    def text() -> str:
        return ''.join(rng.choice('ab_/z9') for _ in range(rng.randint(0, 9)))

    def header(h) -> None:
        h.stamp.sec, h.stamp.nanosec = rng.randint(-2**31, 2**31 - 1), rng.randint(0, 2**32 - 1)
        h.frame_id = text()

    for _ in range(300):
        js = JointState(name=[text() for _ in range(rng.randint(0, 9))],
                        position=[rng.uniform(-1e3, 1e3) for _ in range(rng.randint(0, 9))],
                        velocity=[rng.random() for _ in range(rng.randint(0, 2))],
                        effort=[math.inf, -0.0][:rng.randint(0, 2)])
        od = Odometry(child_frame_id=text())
        od.pose.pose.position.x, od.twist.twist.angular.z = rng.uniform(-9, 9), rng.random()
        od.pose.covariance[rng.randint(0, 35)] = rng.random()
        ws = WrenchStamped()
        ws.wrench.force.x = rng.uniform(-500, 500)
        rg = Range(radiation_type=rng.randint(0, 1), range=rng.choice([rng.uniform(0, 60),
                                                                       math.inf, -math.inf]),
                   min_range=0.1, max_range=50.0, field_of_view=rng.random())
        for msg in (js, od, ws, rg):
            header(msg.header)
        ck = Clock()
        ck.clock.sec, ck.clock.nanosec = rng.randint(0, 2**31 - 1), rng.randint(0, 10**9 - 1)
        for msg in (js, od, ws, rg, ck):
            kind = type(msg)
            encode = encoder_for(kind)
            assert encode is not None
            assert (deserialize_message(encode(msg), kind)
                    == deserialize_message(serialize_message(msg), kind))


@pytest.mark.parametrize('shared', [False, True])
def test_outside_callers_are_served_every_tick_on_a_shared_domain(context, shared):
    """The lockstep spins its executor for what comes from outside (parameter sets, lifecycle
    calls, /setpoint) every control tick on a shared domain (``--visible``, ``--domain``), once
    a simulated second in a private one: the control ticks of paper_step (20 Hz) up to and
    including t = 2 s spin 40 or 2 times outside the waits."""
    sc = load_scenario('paper_step').replace(duration_s=2.0)
    graph = Graph(sc, context=context, shared_domain=shared)
    spins: list[float] = []

    class Counted:      # the executor, its non-waiting spins counted
        def __init__(self, real):
            self.real = real

        def spin_once(self, timeout_sec=None):
            if timeout_sec == 0.0:
                spins.append(graph.plant.sim_time_ns)
            self.real.spin_once(timeout_sec=timeout_sec)

        def __getattr__(self, name):
            return getattr(self.real, name)
    try:
        graph.executor = Counted(graph.executor)
        graph.plant.publish_clock_now()
        for _ in range(int(round(sc.duration_s * sc.plant_rate_hz)) + 1):   # to t = 2 s
            graph.step_sim()
        ticks = int(round(sc.duration_s * sc.control_rate_hz))
        assert len(spins) == (ticks if shared else int(sc.duration_s))
    finally:
        graph.close()
