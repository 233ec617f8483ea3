"""A driver node for the lifecycle and logging tests: /clock, estimates, sonar returns and
the standard lifecycle services (what ``ros2 lifecycle set/get`` calls), on one executor with
bounded spin loops; and the parser of the nodes' console log lines."""

from __future__ import annotations

import re
import time
import warnings
from typing import Any, Callable

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Range

from auv_msgs_util.ros_params import ns_to_stamp
from auv_sonar_servo.range_estimator_node import RangeEstimatorNode
from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode

TRANSITIONS = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP}
_RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
_LOG_LINE = re.compile(r'^\[(\w+)\] \[[\d.]+\] \[([\w.]+)\]: (.*)$')


def log_lines(stderr: str, logger: str) -> list[tuple[str, str]]:
    """(severity, message) of each console log line of ``logger`` (rcutils' default format
    ``[SEVERITY] [stamp] [logger]: message``, written synchronously to stderr)."""
    out = []
    for line in stderr.splitlines():
        m = _LOG_LINE.match(line)
        if m and m.group(2) == logger:
            out.append((m.group(1), m.group(3)))
    return out


PERIOD_NS = 50_000_000          # 20 Hz control
READY_WAIT_S = 10.0             # how long a service call waits for readiness (Driver._call)
SETPOINT = -2.0
X = SETPOINT + 0.1              # 0.1 m too close: the integrator winds, sigma inside the layer


class Driver:
    """Publishes inputs to the nodes under test and records what they publish and log."""

    def __init__(self, context: Context, nodes: list[Any]) -> None:
        self.node = rclpy.create_node('lifecycle_driver', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        for n in nodes + [self.node]:
            self.executor.add_node(n)
        self.commands: list[float] = []
        self.estimates: list[float] = []
        self.clock_pub = self.node.create_publisher(
            Clock, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.estimate_pub = self.node.create_publisher(Odometry, '/range_estimate', _RELIABLE)
        self.range_pub = self.node.create_publisher(Range, '/sonar/range', _RELIABLE)
        self.command_pub = self.node.create_publisher(JointState, '/thruster/command',
                                                      _RELIABLE)
        self.node.create_subscription(JointState, '/thruster/command',
                                      lambda m: self.commands.append(float(m.velocity[0])),
                                      _RELIABLE)
        self.node.create_subscription(Odometry, '/range_estimate',
                                      lambda m: self.estimates.append(m.pose.pose.position.x),
                                      _RELIABLE)
        self._clients: dict[tuple[Any, str], Any] = {}

    def spin_until(self, condition: Callable[[], bool], what: str,
                   timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def _call(self, srv_type: Any, name: str, request: Any) -> Any:
        key = (srv_type, name)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, name)
        client = self._clients[key]
        # 1 of 5 full suite runs waited 60 s here for a service whose node was alive. The
        # suspected cause: rmw_fastrtps calls a service ready only when the graph's counts of
        # request readers and reply writers under its name are equal, and dead servers of the
        # same name (destroyed but uncollected lifecycle nodes, before
        # node_lifecycle.destroy_state_machine) were in the graph. After 10 s the request is
        # sent anyway, with a warning naming what the graph holds; a server that does not
        # answer still fails the response wait below.
        deadline = time.monotonic() + READY_WAIT_S
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                warnings.warn(f'{name} not ready after {READY_WAIT_S} s, called anyway: '
                              f'{self._graph_report(name)}', stacklevel=2)
                break
            self.executor.spin_once(timeout_sec=0.01)
        future = client.call_async(request)
        self.spin_until(future.done, f'the response of {name}')
        return future.result()

    def _graph_report(self, name: str) -> str:
        """What this participant's graph holds for ``name`` (for a failing wait)."""
        node = self.node
        listed = any(s == name for s, _ in node.get_service_names_and_types())
        nodes = sorted(ns.rstrip('/') + '/' + n for n, ns in node.get_node_names_and_namespaces())
        readers = node.get_subscriptions_info_by_topic(f'rq{name}Request', no_mangle=True)
        writers = node.get_publishers_info_by_topic(f'rr{name}Reply', no_mangle=True)
        return (f'request readers of {sorted(i.node_name for i in readers)}, reply writers of '
                f'{sorted(i.node_name for i in writers)}; '
                f'{node.count_services(name)} server(s), {node.count_clients(name)} '
                f'client(s), listed: {listed}; nodes: {nodes}')

    def change_state(self, node_name: str, transition: str) -> bool:
        """Request a transition through ``/<node>/change_state``; True on success."""
        request = ChangeState.Request()
        request.transition.id = TRANSITIONS[transition]
        return bool(self._call(ChangeState, f'/{node_name}/change_state', request).success)

    def get_state(self, node_name: str) -> str:
        """The label ``/<node>/get_state`` reports."""
        return self._call(GetState, f'/{node_name}/get_state',
                          GetState.Request()).current_state.label

    def publish_clock(self, t_ns: int) -> None:
        self.clock_pub.publish(Clock(clock=ns_to_stamp(t_ns)))

    def publish_estimate(self, t_ns: int, x: float, xdot: float = 0.0) -> None:
        msg = Odometry()
        msg.header.stamp = ns_to_stamp(t_ns)
        msg.header.frame_id = 'sonar_target'
        msg.pose.pose.position.x = x
        msg.twist.twist.linear.x = xdot
        self.estimate_pub.publish(msg)

    def publish_range(self, t_ns: int, r: float) -> None:
        msg = Range(radiation_type=Range.ULTRASOUND, min_range=0.0, max_range=100.0, range=r)
        msg.header.stamp = ns_to_stamp(t_ns)
        msg.header.frame_id = 'sonar'
        self.range_pub.publish(msg)

    def publish_command(self, t_ns: int, n: float) -> None:
        msg = JointState(name=['propeller'], velocity=[n])
        msg.header.stamp = ns_to_stamp(t_ns)
        self.command_pub.publish(msg)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


class ControllerRig:
    """The controller node fed a constant estimate, one control period per tick."""

    def __init__(self, context: Context, **params: object) -> None:
        overrides = [Parameter('use_sim_time', value=True),
                     Parameter('setpoint', value=SETPOINT)]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        self.ctl = SlidingModeControllerNode(parameter_overrides=overrides, context=context)
        self.drv = Driver(context, [self.ctl])
        self.k = 0
        self.drv.publish_clock(0)
        self.drv.spin_until(lambda: self.ctl.get_clock().now().nanoseconds == 0
                            and self.ctl.get_clock().ros_time_is_active, 'sim time')

    def tick(self, estimate: bool = True, x: float = X) -> None:
        """Send the estimate at t_k (optionally), then move /clock to t_k + one period."""
        drv, ctl = self.drv, self.ctl
        t_ns = self.k * PERIOD_NS
        if estimate:
            received = ctl.estimates_received + 1
            drv.publish_estimate(t_ns, x)
            drv.spin_until(lambda: ctl.estimates_received >= received, 'the estimate')
        self.k += 1
        now = self.k * PERIOD_NS
        if ctl.active:
            cycles = ctl.cycles + 1
            drv.publish_clock(now)
            drv.spin_until(lambda: ctl.cycles >= cycles, 'the control cycle')
            # every cycle publishes one command, each deactivation one zero command
            drv.spin_until(lambda: len(drv.commands) >= ctl.cycles + self.zero_commands,
                           'the command')
        else:
            drv.publish_clock(now)
            drv.spin_until(lambda: ctl.get_clock().now().nanoseconds >= now, 'the clock')
            drv.spin_for(0.02)

    zero_commands = 0

    def close(self) -> None:
        self.drv.close()
        self.ctl.destroy_node()


class EstimatorRig:
    """The estimator node fed sonar returns 50 ms apart; with ``sim_time`` /clock follows the
    stamps (so its diagnostics timer ticks every 10 returns)."""

    def __init__(self, context: Context, sim_time: bool = False, **params: object) -> None:
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        overrides.append(Parameter('use_sim_time', value=sim_time))
        self.sim_time = sim_time
        self.est = RangeEstimatorNode(parameter_overrides=overrides, context=context)
        self.drv = Driver(context, [self.est])
        self.k = 0
        self.published_before = 0

    def _clock(self, t_ns: int) -> None:
        if self.sim_time:
            self.drv.publish_clock(t_ns)
            self.drv.spin_until(lambda: self.est.get_clock().now().nanoseconds >= t_ns,
                                'the clock')

    def ret(self, r: float | None) -> None:
        """One period: the return ``r`` (None: none), then wait until the node took it and,
        if it published, for the estimate."""
        est, drv = self.est, self.drv
        self.k += 1
        self._clock(self.k * PERIOD_NS)
        if r is None:
            drv.spin_for(0.01)
            return
        received = est.received + 1
        drv.publish_range(self.k * PERIOD_NS, r)
        drv.spin_until(lambda: est.received >= received, 'the return')
        drv.spin_until(lambda: len(drv.estimates) >= self.expected, 'the estimate')

    def flood(self, count: int, r: float) -> None:
        """``count`` returns 1 ms apart after the last stamp (faster than max_rate_hz)."""
        received = self.est.received + count
        for i in range(count):
            self.drv.publish_range(self.k * PERIOD_NS + (i + 1) * 1_000_000, r)
        self.drv.spin_until(lambda: self.est.received >= received, 'the flood')

    @property
    def expected(self) -> int:
        return self.published_before + self.est.published

    def close(self) -> None:
        self.drv.close()
        self.est.destroy_node()
