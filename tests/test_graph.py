"""The node graph on sim time, in one process: closed loop, live tuning, failsafe.

Each test runs the three nodes on an rclpy executor in its own Context (see conftest.py for
the domain isolation). Runs are short (tens of simulated seconds) and deterministic: the plant
owns /clock and the runner steps the graph in lockstep.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.graph.graph import Graph
from auv_plant_sim.graph.run import run_scenario
from auv_sonar_servo.estimator_pipeline import ScreeningParams
from scenario_helpers import quiet_scenario

pytestmark = pytest.mark.graph


def test_closed_loop_reaches_setpoint_and_matches_core(context):
    sc = load_scenario('paper_step').replace(duration_s=25.0)
    result = run_scenario(sc, context=context)
    core = simulate(sc)
    # Reaches the setpoint under a -4 ft/s current with noisy sonar ...
    assert abs(result.x[-1] - sc.setpoint_m) < 0.05
    assert result.metrics['settling_time_s'] is not None
    # ... and follows the pure-core simulation of the same scenario sample by sample.
    assert result.x.shape == core.x.shape
    assert np.max(np.abs(result.x - core.x)) < 1e-4


def test_live_lambda2_zero_leaves_the_predicted_offset(context):
    sc = quiet_scenario(duration_s=90.0, events=({'t': 20.0, 'controller': {'lambda2': 0.0}},))
    result = run_scenario(sc, context=context)
    c, p = sc.controller, sc.plant
    u, u_hat = -p.current, -c.current_hat          # water-relative speeds at rest
    delta_f = p.alpha * u * abs(u) - c.alpha_hat * u_hat * abs(u_hat)
    # dsigma/dt = -delta_f - eta sigma/phi = 0 inside the boundary layer, sigma = lambda1 x~.
    predicted = -c.phi * delta_f / (c.eta * c.lambda1)
    offset = result.x[-1] - sc.setpoint_m
    before = result.x[np.searchsorted(result.t, 19.9)] - sc.setpoint_m
    assert abs(before) < 0.01                         # integral action had removed the offset
    assert offset == pytest.approx(predicted, abs=0.005)
    assert abs(offset) > 0.05
    # and the core simulation with the same live change agrees
    assert simulate(sc).x[-1] == pytest.approx(result.x[-1], abs=1e-5)


def _set(graph: Graph, client: AsyncParameterClient, **values):
    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    graph.spin_until(future.done, 'the parameter service reply')
    return future.result().results


def test_parameter_services_validate_and_apply(context):
    graph = Graph(quiet_scenario(), context=context)
    try:
        tester = rclpy.create_node('param_tester', context=context)
        graph.executor.add_node(tester)
        client = AsyncParameterClient(tester, 'sliding_mode_controller')
        graph.spin_until(lambda: client.wait_for_services(timeout_sec=0.0), 'parameter services')
        ctl = graph.controller

        (r,) = _set(graph, client, phi=-1.0)
        assert not r.successful and 'phi' in r.reason and 'Min: 1e-06' in r.reason
        assert float(ctl.controller.params.phi) == pytest.approx(0.3048)

        (r,) = _set(graph, client, eta=2)              # an INTEGER, as `ros2 param set` sends
        assert r.successful
        assert ctl.get_parameter('eta').value == 2.0
        assert isinstance(ctl.get_parameter('eta').value, float)
        assert float(ctl.controller.params.eta) == 2.0

        (r,) = _set(graph, client, lambda1=math.nan)
        assert not r.successful
        assert float(ctl.controller.params.lambda1) == 1.0

        (r,) = _set(graph, client, boundary_layer='sign')
        assert not r.successful and 'sat' in r.reason and 'tanh' in r.reason
        (r,) = _set(graph, client, boundary_layer='tanh')
        assert r.successful and ctl.controller.params.boundary_layer == 'tanh'

        (r,) = _set(graph, client, control_rate_hz=50.0)
        assert not r.successful and 'read-only' in r.reason

        est_client = AsyncParameterClient(tester, 'range_estimator')
        graph.spin_until(lambda: est_client.wait_for_services(timeout_sec=0.0), 'services')
        (r,) = _set(graph, est_client, measurement_noise=0.0)
        assert not r.successful and 'measurement_noise' in r.reason
        (r,) = _set(graph, est_client, process_noise=3)
        assert r.successful and graph.estimator.estimator.params.process_noise == 3.0

        plant_client = AsyncParameterClient(tester, 'plant_sim')
        graph.spin_until(lambda: plant_client.wait_for_services(timeout_sec=0.0), 'services')
        (r,) = _set(graph, plant_client, tau=-0.5)
        assert not r.successful and 'tau' in r.reason
        (r,) = _set(graph, plant_client, current=-0.5)
        assert r.successful and float(graph.plant.plant_params.current) == -0.5
        (r,) = _set(graph, plant_client, noise_model='laplace')
        assert not r.successful and 'uniform' in r.reason
    finally:
        graph.close()


def test_stale_sonar_triggers_failsafe_then_recovers_without_jump(context):
    sc = quiet_scenario(duration_s=40.0)
    graph = Graph(sc, context=context)
    # 3 s with no sonar return after the vehicle has settled
    graph.set_parameters('plant_sim', {'dropout_windows': [20.0, 23.0]})
    plant, ctl = graph.plant, graph.controller
    log = []
    try:
        plant.publish_clock_now()
        while plant.sim_time_s < sc.duration_s:
            graph.step_sim()
            if plant.step_count % graph.control_div == 0:
                log.append((plant.sim_time_s, plant.active_command(), ctl.failsafe_reason,
                            float(ctl.controller.z), plant.position - sc.sonar.target_position,
                            ctl.diagnostic_status().level))
    finally:
        graph.close()
    t = np.array([row[0] for row in log])
    n = np.array([row[1] for row in log])
    failsafe = np.array([row[2] is not None for row in log])
    z = np.array([row[3] for row in log])
    x = np.array([row[4] for row in log])
    during = (t > 21.2) & (t < 23.0)
    assert failsafe[during].all(), 'controller must be in failsafe during a 3 s dropout'
    assert np.all(n[during] == 0.0)
    assert all(row[5] == DiagnosticStatus.ERROR for row, d in zip(log, during) if d)
    assert not failsafe[(t > 5.0) & (t < 20.0)].any()
    # integrator frozen while in failsafe: no wind-up
    assert np.ptp(z[during]) == 0.0
    after = t > 23.5
    assert not failsafe[after].any(), 'controller must resume when returns come back'
    assert abs(x[-1] - sc.setpoint_m) < 0.05
    # no jump: the largest excursion after recovery stays small
    assert np.max(np.abs(x[after] - sc.setpoint_m)) < 1.0


def test_setpoint_event_matches_core_on_sim_time(context):
    sc = quiet_scenario(duration_s=30.0, events=({'t': 15.0, 'setpoint_m': -2.5},))
    result = run_scenario(sc, context=context)
    assert result.setpoint[0] == -2.0 and result.setpoint[-1] == -2.5
    assert abs(result.x[-1] + 2.5) < 0.05
    assert np.max(np.abs(result.x - simulate(sc).x)) < 1e-4


def test_realtime_mode_runs_on_the_wall_clock_and_applies_events(context):
    sc = quiet_scenario(events=({'t': 0.5, 'setpoint_m': -2.5},))
    start = time.monotonic()
    # 4 s: on a starved machine a delivery stall past coast_timeout_s starts a fresh filter
    # whose estimate is withheld for 0.5 s (10 returns), each time; 2 s left too little
    result = run_scenario(sc, duration_s=4.0, context=context, realtime=True)
    wall = time.monotonic() - start
    assert wall >= 3.9                               # really on the wall clock
    assert result.metrics['mode'] == 'realtime'
    assert result.metrics['real_time_factor'] < 1.5   # not ahead of the wall (load: slower)
    assert result.setpoint[0] == -2.0 and result.setpoint[-1] == -2.5
    assert result.x[-1] > result.x[0] + 0.5          # the loop drove the vehicle forward


def test_recorded_counts_equal_published_counts(context, tmp_path, monkeypatch):
    """Every message any node of the graph publishes is in the bag: the counts per topic are
    equal, /clock included (the plant sends no /clock before the recorder subscribes)."""
    from auv_msgs_util.rosbag2_mcap import read_bag_info
    from auv_plant_sim.graph import graph as graph_module

    sent: dict[str, int] = {}
    init = graph_module.Graph.__init__

    def counting_init(self, *args, **kwargs):
        # count each call a node makes to its publisher (in-process delivery included)
        init(self, *args, **kwargs)
        for node in self.nodes.values():
            for pub in node.publishers:
                def counted(msg, _topic=pub.topic_name, _publish=pub.publish):
                    sent[_topic] = sent.get(_topic, 0) + 1
                    _publish(msg)
                pub.publish = counted

    monkeypatch.setattr(graph_module.Graph, '__init__', counting_init)
    sc = load_scenario('paper_step').replace(duration_s=10.0)
    result = run_scenario(sc, context=context, record_dir=tmp_path / 'bag')
    info = read_bag_info(tmp_path / 'bag')
    counts = {name: topic.message_count for name, topic in info.topics.items()}
    assert counts == {topic: sent.get(topic, 0) for topic in counts}
    assert set(sent) - set(counts) <= {'/parameter_events'}   # not a graph topic
    for topic in ('/sonar/range', '/truth/odom', '/thruster/thrust', '/clock'):
        assert counts[topic] == result.published[topic], topic
    # /clock: t = 0, then one per control tick t = 0.05 s ... duration - 0.05 s
    ticks = int(round(sc.duration_s * sc.control_rate_hz)) - 1
    assert counts['/clock'] == 1 + ticks
    assert counts['/thruster/command'] == ticks
    # a state per cycle out of failsafe; an estimate per return but the first confirm_count - 1
    # (withheld until the fresh filter is confirmed)
    assert counts['/controller/state'] == ticks - result.metrics['failsafe_cycles']
    assert result.metrics['failsafe_cycles'] > 0
    confirm = ScreeningParams().confirm_count
    assert counts['/range_estimate'] == result.published['/sonar/range'] - (confirm - 1)
    assert counts['/diagnostics'] > 0


@pytest.mark.parametrize('name', ['sonar_dropout', 'bad_ranges', 'sonar_spikes', 'target_moved',
                                  'thruster_saturation', 'frozen_sonar', 'current_step'])
def test_fault_scenarios_graph_matches_core(context, name):
    """The pure-core simulation applies the nodes' validity, coast and failsafe rules, so the
    node graph and the core agree sample by sample under faults too (the residual is the
    float32 range field of sensor_msgs/Range)."""
    sc = load_scenario(name).replace(duration_s=40.0)
    graph = run_scenario(sc, context=context)
    core = simulate(sc)
    assert np.max(np.abs(graph.x - core.x)) < 1e-5
    counts = graph.metrics['estimator_counts']
    for key in ('rejected', 'invalid', 'reacquired'):
        assert counts[key] == int(core.counts[key]), key
