"""The setpoint the controller uses is the one ``ros2 param get`` and /diagnostics show.

Before, a message on ``/setpoint`` replaced the setpoint in use while the ``setpoint``
parameter kept its old value: ``ros2 param get /sliding_mode_controller setpoint`` showed a
value the controller no longer used. Now an accepted ``/setpoint`` sets the parameter (one
parameter event, validated by the same stand-off rule), so a later ``ros2 param set`` still
works, and /diagnostics says where the setpoint in use came from (``setpoint_source``).
"""

from __future__ import annotations

from typing import Callable

import pytest
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import ParameterEvent
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy

pytestmark = pytest.mark.graph
MAX_SPINS = 200                 # spin_once calls a wait may take (each at most 0.05 s)
_RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class _Rig:
    """The controller (on sim time, so its loop stays idle), a tester node publishing
    ``/setpoint`` and a parameter client on it, as ``ros2 param get/set`` uses."""

    def __init__(self, context) -> None:
        from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode
        self.ctl = SlidingModeControllerNode(
            context=context, parameter_overrides=[Parameter('use_sim_time', value=True)])
        self.tester = Node('setpoint_tester', context=context)
        self.pub = self.tester.create_publisher(PointStamped, '/setpoint', _RELIABLE)
        self.events: list[float] = []      # setpoint values in /parameter_events
        self.tester.create_subscription(ParameterEvent, '/parameter_events', self._on_event,
                                        QoSProfile(depth=100))
        self.client = AsyncParameterClient(self.tester, 'sliding_mode_controller')
        self.executor = SingleThreadedExecutor(context=context)
        for n in (self.ctl, self.tester):
            self.executor.add_node(n)
        self.until(lambda: self.client.services_are_ready()
                   and self.pub.get_subscription_count() > 0, 'the controller')

    def _on_event(self, msg: ParameterEvent) -> None:
        if msg.node == self.ctl.get_fully_qualified_name():
            self.events += [p.value.double_value for p in msg.changed_parameters
                            if p.name == 'setpoint']

    def until(self, condition: Callable[[], bool], what: str) -> None:
        for _ in range(MAX_SPINS):
            if condition():
                return
            self.executor.spin_once(timeout_sec=0.05)
        assert condition(), f'gave up waiting for {what}'

    def send(self, x: float, frame_id: str = '') -> None:
        before = (self.ctl.setpoint, self.ctl.setpoints_refused, self.ctl.refusal_burst)
        msg = PointStamped()
        msg.header.frame_id = frame_id
        msg.point.x = x
        self.pub.publish(msg)
        self.until(lambda: (self.ctl.setpoint, self.ctl.setpoints_refused,
                            self.ctl.refusal_burst) != before or self.ctl.setpoint == x,
                   f'/setpoint {x}')

    def get(self) -> float:
        future = self.client.get_parameters(['setpoint'])
        self.until(future.done, 'get_parameters')
        return future.result().values[0].double_value

    def set(self, name: str, value: float) -> tuple[bool, str]:
        future = self.client.set_parameters([Parameter(name, value=value)])
        self.until(future.done, 'set_parameters')
        result = future.result().results[0]
        return result.successful, result.reason

    def diagnostics(self) -> dict[str, str]:
        return {kv.key: kv.value for kv in self.ctl.diagnostic_status().values}

    def close(self) -> None:
        self.executor.shutdown()
        self.tester.destroy_node()
        self.ctl.destroy_node()


def test_a_setpoint_message_is_what_param_get_and_diagnostics_show(context):
    rig = _Rig(context)
    try:
        assert rig.get() == -2.0 and rig.diagnostics()['setpoint_source'] == 'parameter'
        rig.send(-3.0)
        assert rig.ctl.setpoint == -3.0
        assert rig.get() == -3.0                          # ros2 param get: the value in use
        d = rig.diagnostics()
        assert d['setpoint_m'] == '-3' and d['setpoint_source'] == 'topic'
        rig.until(lambda: rig.events == [-3.0], 'the parameter event')
        rig.send(-3.0)                                    # the same again: no second event
        rig.send(-3.5)
        rig.until(lambda: len(rig.events) == 2, 'the second parameter event')
        assert rig.events == [-3.0, -3.5]                 # one event each, no feedback loop
        # a later ros2 param set still works, and says so
        assert rig.set('setpoint', -4.0) == (True, '')
        assert rig.ctl.setpoint == -4.0 and rig.get() == -4.0
        assert rig.diagnostics()['setpoint_source'] == 'parameter'
    finally:
        rig.close()


def test_a_refused_setpoint_message_leaves_the_parameter_and_the_standoff_rule_applies(context):
    rig = _Rig(context)
    try:
        rig.send(-3.0)
        assert rig.get() == -3.0
        rig.send(-0.5)                                    # closer than min_standoff 1 m
        rig.send(-5.0, frame_id='odom')                   # not the target frame
        assert rig.ctl.setpoints_refused == 2 and rig.ctl.setpoint == -3.0
        assert rig.get() == -3.0
        assert rig.diagnostics()['setpoint_source'] == 'topic'
        # the stand-off interval still guards the setpoint in use, as for a parameter
        ok, reason = rig.set('min_standoff', 5.0)
        assert not ok and reason.startswith('setpoint (in use) = -3 is not allowed')
        rig.send(-6.0)                                    # accepted: the refusals end
        assert rig.get() == -6.0 and rig.ctl.refusal_burst == 0
    finally:
        rig.close()
