"""The controller's /diagnostics of a tick report the state after that tick's control cycle,
whichever of its two timers the executor runs first when both fall due on the same sim-time
tick (every diagnostics tick: 1 Hz against 20 Hz). Before, a run reported 19 or 20 cycles at
t = 1 s from run to run."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from auv_plant_sim.graph.setup import direct_time_source
from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode

pytestmark = pytest.mark.graph
PERIOD_NS = 50_000_000


def _value(msg, key: str) -> str:
    return {kv.key: kv.value for kv in msg.status[0].values}[key]


def test_diagnostics_include_the_cycle_of_their_tick_in_either_timer_order():
    ctx = Context()
    rclpy.init(context=ctx)
    node = None
    try:
        node = SlidingModeControllerNode(
            context=ctx, parameter_overrides=[Parameter('use_sim_time', value=True)])
        set_time = direct_time_source(node)
        sent: list = []
        node.diag_pub.publish = sent.append

        def at(t_ns: int) -> None:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            set_time(msg)
        for k in range(1, 20):
            at(k * PERIOD_NS)
            node._on_timer()
        at(20 * PERIOD_NS)
        node._on_diagnostics_timer()        # the diagnostics timer first: held for the cycle
        assert sent == []
        node._on_timer()
        assert len(sent) == 1 and _value(sent[0], 'cycles') == '20'
        for k in range(21, 40):
            at(k * PERIOD_NS)
            node._on_timer()
        at(40 * PERIOD_NS)
        node._on_timer()                    # the control timer first: published at once
        node._on_diagnostics_timer()
        assert len(sent) == 2 and _value(sent[1], 'cycles') == '40'
        assert [m.header.stamp.sec for m in sent] == [1, 2]
        # between cycles (no cycle due on this tick) the report goes out at once
        at(40 * PERIOD_NS + PERIOD_NS // 2)
        node._on_diagnostics_timer()
        assert len(sent) == 3 and _value(sent[2], 'cycles') == '40'
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
