"""The estimator and the controller as managed (lifecycle) nodes, driven through the standard
``/<node>/change_state`` and ``/<node>/get_state`` services (what ``ros2 lifecycle set/get``
calls), with the thrust and the estimate checked around every transition.

The controller runs on sim time: the test publishes each estimate, then moves /clock one
control period, so every timer tick computes exactly one command (as ``auv-servo run`` does).
"""

from __future__ import annotations

import math

import pytest

from auv_sonar_servo.sliding_mode import control_law
from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode
from lifecycle_harness import SETPOINT, X, ControllerRig, EstimatorRig

pytestmark = pytest.mark.graph


def _law(ctl: SlidingModeControllerNode, z: float) -> float:
    return float(control_law(ctl.controller.params, X, 0.0, z, x_com=SETPOINT).n)


def test_controller_deactivate_sends_one_zero_then_nothing_and_resumes_without_jump(context):
    rig = ControllerRig(context)
    ctl, drv = rig.ctl, rig.drv
    try:
        assert drv.get_state('sliding_mode_controller') == 'active'   # autostart
        for _ in range(40):
            rig.tick()
        assert ctl.failsafe_cycles == 0 and ctl.last_output is not None
        assert abs(float(ctl.last_output.sigma)) < float(ctl.controller.params.phi)
        n_before = drv.commands[-1]
        z_held = float(ctl.controller.z)
        assert z_held == pytest.approx(40 * 0.05 * (X - SETPOINT), rel=1e-9)
        assert n_before != 0.0

        before = len(drv.commands)
        assert drv.change_state('sliding_mode_controller', 'deactivate')
        assert drv.get_state('sliding_mode_controller') == 'inactive'
        drv.spin_until(lambda: len(drv.commands) > before, 'the zero command')
        cycles = ctl.cycles
        for _ in range(20):            # 1 s inactive, estimates still arriving
            rig.tick()
        assert ctl.cycles == cycles, 'an inactive controller must not run its law'
        assert float(ctl.controller.z) == z_held, 'the integrator is held while inactive'

        assert drv.change_state('sliding_mode_controller', 'activate')
        assert drv.get_state('sliding_mode_controller') == 'active'
        rig.zero_commands = 1
        rig.tick()
        # exactly one zero command after deactivation, then nothing until the resumed one
        assert drv.commands[before:] == [0.0, pytest.approx(_law(ctl, z_held), abs=1e-9)]
        n_after = drv.commands[-1]
        # no jump: the held integrator gives the command of the last active cycle (the law
        # with z reset to 0 would differ by more than 20x as much)
        assert abs(n_after - n_before) < 0.05 * abs(_law(ctl, 0.0) - n_before)
        assert abs(n_after - n_before) < 2.0
    finally:
        rig.close()


def test_controller_inactive_past_the_estimate_timeout_resumes_through_failsafe(context):
    rig = ControllerRig(context)
    ctl, drv = rig.ctl, rig.drv
    try:
        for _ in range(20):
            rig.tick()
        z_held = float(ctl.controller.z)
        assert drv.change_state('sliding_mode_controller', 'deactivate')
        rig.zero_commands = 1
        for _ in range(20):            # 1 s without estimates: the held one is too old
            rig.tick(estimate=False)
        assert drv.change_state('sliding_mode_controller', 'activate')
        rig.tick(estimate=False)
        assert ctl.failsafe_reason is not None and 'old' in ctl.failsafe_reason
        assert drv.commands[-1] == 0.0
        assert float(ctl.controller.z) == z_held
        rig.tick()                     # a fresh estimate: resumes from the held integrator
        assert ctl.failsafe_reason is None
        assert drv.commands[-1] == pytest.approx(_law(ctl, z_held), abs=1e-9)
    finally:
        rig.close()


def test_controller_cleanup_zeroes_the_integrator(context):
    rig = ControllerRig(context)
    ctl, drv = rig.ctl, rig.drv
    try:
        for _ in range(20):
            rig.tick()
        assert float(ctl.controller.z) > 0.05
        assert drv.change_state('sliding_mode_controller', 'deactivate')
        rig.zero_commands = 1
        assert drv.change_state('sliding_mode_controller', 'cleanup')
        assert drv.get_state('sliding_mode_controller') == 'unconfigured'
        assert float(ctl.controller.z) == 0.0
        # activate is not a transition of unconfigured: refused, and the node keeps serving
        # (rclpy alone raises inside the executor for such an id)
        assert not drv.change_state('sliding_mode_controller', 'activate')
        assert drv.get_state('sliding_mode_controller') == 'unconfigured'
        assert drv.change_state('sliding_mode_controller', 'configure')
        assert drv.change_state('sliding_mode_controller', 'activate')
        rig.tick()
        assert drv.commands[-1] == pytest.approx(_law(ctl, 0.0), abs=1e-9)
    finally:
        rig.close()


def test_controller_without_autostart_publishes_nothing_until_activated(context):
    rig = ControllerRig(context, autostart=False)
    ctl, drv = rig.ctl, rig.drv
    try:
        assert drv.get_state('sliding_mode_controller') == 'unconfigured'
        for _ in range(10):
            rig.tick()
        assert drv.change_state('sliding_mode_controller', 'configure')
        assert drv.get_state('sliding_mode_controller') == 'inactive'
        for _ in range(5):
            rig.tick()
        assert ctl.cycles == 0
        assert drv.change_state('sliding_mode_controller', 'activate')
        rig.tick()
        assert drv.commands == [pytest.approx(_law(ctl, 0.0), abs=1e-9)]
    finally:
        rig.close()


def _r(k: int) -> float:
    return 5.0 + 0.01 * math.sin(0.7 * k)     # a slightly moving target, never frozen


def test_estimator_lifecycle_gates_output_holds_filter_and_cleanup_resets_it(context):
    rig = EstimatorRig(context, autostart=False)
    est, drv = rig.est, rig.drv
    try:
        assert drv.get_state('range_estimator') == 'unconfigured'
        for _ in range(5):
            rig.ret(_r(rig.k))
        assert est.processed == 0 and not bool(est.estimator.initialized)

        assert drv.change_state('range_estimator', 'configure')
        assert drv.get_state('range_estimator') == 'inactive'
        rig.ret(_r(rig.k))
        assert est.processed == 0
        assert drv.change_state('range_estimator', 'activate')
        assert drv.get_state('range_estimator') == 'active'
        confirm = est.pipeline.screening.confirm_count
        first = _r(rig.k + 1)
        for _ in range(20):
            rig.ret(_r(rig.k + 1))
        # the first return (float32 in sensor_msgs/Range) initialises the filter; its estimate
        # is withheld until confirm_count returns confirm it
        assert len(drv.estimates) == 20 - confirm + 1
        assert abs(drv.estimates[0] + first) < 0.05
        held = float(est.estimator.range)
        accepted = int(est.estimator.counts['accepted'])

        # inactive for one return (0.1 s, shorter than coast_timeout_s): the filter is held
        # and goes on from its state
        assert drv.change_state('range_estimator', 'deactivate')
        assert drv.get_state('range_estimator') == 'inactive'
        rig.ret(_r(rig.k + 1))
        assert float(est.estimator.range) == held, 'an inactive estimator holds its filter'
        assert drv.change_state('range_estimator', 'activate')
        published = len(drv.estimates)
        rig.ret(_r(rig.k + 1))
        assert len(drv.estimates) == published + 1
        assert int(est.estimator.counts['accepted']) == accepted + 1
        assert int(est.estimator.counts['initialized']) == 1

        # inactive for 10 returns (0.55 s without a return, longer than coast_timeout_s): the
        # held filter's rate is stale, the first return starts a fresh one, withheld again
        assert drv.change_state('range_estimator', 'deactivate')
        for _ in range(10):
            rig.ret(_r(rig.k + 1))
        assert drv.change_state('range_estimator', 'activate')
        published = len(drv.estimates)
        for _ in range(confirm - 1):
            rig.ret(_r(rig.k + 1))
        assert len(drv.estimates) == published, 'withheld until confirmed'
        assert int(est.estimator.counts['initialized']) == 2
        rig.ret(_r(rig.k + 1))
        assert len(drv.estimates) == published + 1
        assert abs(drv.estimates[-1] + _r(rig.k)) < 0.05

        assert drv.change_state('range_estimator', 'deactivate')
        assert drv.change_state('range_estimator', 'cleanup')
        assert drv.get_state('range_estimator') == 'unconfigured'
        assert not bool(est.estimator.initialized)
        assert all(int(c) == 0 for c in est.estimator.counts.values())
        assert drv.change_state('range_estimator', 'configure')
        assert drv.change_state('range_estimator', 'activate')
        rig.published_before = len(drv.estimates)
        for _ in range(confirm):
            rig.ret(8.0)
        # a fresh filter initialises on the new return; the held one would have gated a 3 m jump
        assert abs(drv.estimates[-1] + 8.0) < 1e-6
        assert int(est.estimator.counts['initialized']) == 1
        assert int(est.estimator.counts['rejected']) == 0
    finally:
        rig.close()


def test_shutdown_of_an_active_controller_sends_a_last_zero_command(context):
    # what node_main does on SIGINT / SIGTERM
    from auv_msgs_util.node_lifecycle import shutdown
    rig = ControllerRig(context)
    ctl, drv = rig.ctl, rig.drv
    try:
        for _ in range(5):
            rig.tick()
        assert drv.commands[-1] != 0.0
        shutdown(ctl, 'test')
        assert drv.get_state('sliding_mode_controller') == 'finalized'
        drv.spin_until(lambda: len(drv.commands) == 6, 'the last command')
        assert drv.commands[-1] == 0.0
        assert not ctl.active
    finally:
        rig.close()


def test_lifecycle_services_and_topics_follow_the_namespace(context):
    """Under ``-r __ns:=/auv1`` the lifecycle services are /auv1/<node>/change_state and
    get_state, and the zero command of a deactivation goes out on /auv1/thruster/command."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from lifecycle_harness import Driver
    ctl = SlidingModeControllerNode(context=context, namespace='/auv1')
    drv = Driver(context, [ctl])
    ns_commands: list[float] = []
    drv.node.create_subscription(
        JointState, '/auv1/thruster/command', lambda m: ns_commands.append(m.velocity[0]),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    try:
        assert ctl.command_pub.topic_name == '/auv1/thruster/command'
        assert drv.get_state('auv1/sliding_mode_controller') == 'active'
        assert drv.change_state('auv1/sliding_mode_controller', 'deactivate')
        assert drv.get_state('auv1/sliding_mode_controller') == 'inactive'
        drv.spin_until(lambda: len(ns_commands) >= 1, 'the zero command under /auv1')
        assert ns_commands[-1] == 0.0
        assert drv.commands == []      # nothing on the global /thruster/command
        assert drv.change_state('auv1/sliding_mode_controller', 'activate')
        assert drv.get_state('auv1/sliding_mode_controller') == 'active'
    finally:
        drv.close()
        ctl.destroy_node()


def test_destroyed_lifecycle_nodes_leave_the_graph_at_once(context):
    # rclpy's LifecycleNode.destroy_node kept the state machine, and with it the node and its
    # lifecycle services, until the garbage collector ran: a later node of the same name then
    # met a dead change_state server (a 60 s wait in 1 of 5 full suite runs). gc is off here,
    # so only an explicit destruction can remove them.
    import gc

    import rclpy

    from auv_sonar_servo.range_estimator_node import RangeEstimatorNode
    probe = rclpy.create_node('graph_probe', context=context)
    names = {'sliding_mode_controller', 'range_estimator'}
    services = [f'/{n}/{s}' for n in names for s in ('change_state', 'get_state')]

    def listed() -> set[str]:
        return {n for n, _ in probe.get_node_names_and_namespaces()} & names

    gc.disable()
    try:
        nodes = [SlidingModeControllerNode(context=context), RangeEstimatorNode(context=context)]
        assert listed() == names
        assert all(probe.count_services(s) == 1 for s in services)
        for node in nodes:
            node.destroy_node()
        nodes[0].destroy_node()    # a second call is harmless
        del nodes, node
        assert listed() == set()
        assert [probe.count_services(s) for s in services] == [0] * len(services)
    finally:
        gc.enable()
        probe.destroy_node()


def test_a_call_the_rmw_calls_not_ready_is_sent_after_the_wait_and_answered(context, monkeypatch):
    # the harness's fallback (lifecycle_harness.Driver._call): a request sent while the
    # client reports the service not ready still reaches a live server, with a warning
    import lifecycle_harness
    from rclpy.client import Client
    monkeypatch.setattr(lifecycle_harness, 'READY_WAIT_S', 0.2)
    monkeypatch.setattr(Client, 'service_is_ready', lambda self: False)
    rig = ControllerRig(context)
    try:
        with pytest.warns(UserWarning, match='/sliding_mode_controller/get_state not ready '
                                             'after 0.2 s, called anyway: request readers of'):
            assert rig.drv.get_state('sliding_mode_controller') == 'active'
    finally:
        rig.close()
