"""Namespaces and several vehicles: relative topics, frame prefixes, ``auv-servo run
--vehicles N``, and the bag tools on multi-vehicle bags."""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import Range

from auv_plant_sim.analysis.cli import analyze_bag
from auv_msgs_util.namespaces import node_section, resolve_frame_prefix, topic_in
from auv_sonar_servo.topics import namespaces_in, split_topic
from process_helpers import play_bag_fast
from auv_msgs_util.recorder import BagRecorder
from auv_msgs_util.rosbag2_mcap import iter_messages, read_bag_info
from auv_plant_sim import cli
from auv_plant_sim.scenario.model import load_scenario, scenario_from_dict
from auv_plant_sim.graph.fleet import fleet_size, vehicle_scenarios
from auv_plant_sim.analysis.reestimate import ReestimateError, reestimate, resolve_params
from auv_plant_sim.graph.graph import Graph
from auv_plant_sim.graph.run import run_scenario
from auv_sonar_servo.screening import ScreeningExplainer, frame_mismatch

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# metrics that depend on the machine, not on the trajectory, or name the vehicle
RUN_DEPENDENT = ('wall_time_s', 'real_time_factor', 'namespace', 'vehicles')


# -- the pure rules -----------------------------------------------------------------------------
@pytest.mark.pure
def test_namespace_frame_prefix_and_topic_rules():
    assert resolve_frame_prefix('', '/') == ''
    assert resolve_frame_prefix('', '/auv1') == 'auv1/'
    assert resolve_frame_prefix('', '/fleet/auv1') == 'fleet/auv1/'
    assert resolve_frame_prefix('/', '/auv1') == ''          # forced none
    assert resolve_frame_prefix('boat', '/auv1') == 'boat/'
    assert topic_in('/', 'sonar/range') == '/sonar/range'
    assert topic_in('/auv2', 'sonar/range') == '/auv2/sonar/range'
    assert topic_in('/auv2', '/clock') == '/clock'
    assert split_topic('/auv1/thruster/command') == ('/auv1', 'thruster/command')
    assert split_topic('/diagnostics') is None
    assert namespaces_in(['/auv10/sonar/range', '/auv2/sonar/range', '/auv2/truth/odom',
                          '/clock']) == ['/auv2', '/auv10']
    section = {'ros__parameters': {'process_noise': 3.0}}
    assert node_section({'/auv1/range_estimator': section}, 'range_estimator') == {
        'process_noise': 3.0}                          # a ros2 param dump under a namespace
    assert node_section({'/**/range_estimator': section, 'plant_sim': {}},
                        'range_estimator') == {'process_noise': 3.0}
    assert node_section({'/auv1/plant_sim': section}, 'range_estimator') is None


@pytest.mark.pure
def test_frame_screening_uses_the_vehicle_prefix():
    assert not frame_mismatch('auv1/sonar', 'sonar', 'auv1/')
    assert frame_mismatch('auv2/sonar', 'sonar', 'auv1/')      # another vehicle's sonar
    assert frame_mismatch('sonar', 'sonar', 'auv1/')
    assert not frame_mismatch('auv2/sonar', '', 'auv1/')       # '' = any frame
    explainer = ScreeningExplainer()
    said = [s for _ in range(5) for s in explainer.observe_identity('auv2/sonar', 0, 'sonar', 0,
                                                                    'auv1/')]
    assert len(said) == 1 and "'auv1/sonar'" in said[0] and "another vehicle" in said[0]


@pytest.mark.pure
def test_vehicle_scenarios_seed_plus_index_and_overrides():
    sc = load_scenario('paper_step').replace(
        vehicle_overrides=({}, {'setpoint_m': -3.0, 'sonar': {'noise_amplitude': 0.3}}))
    fleet = vehicle_scenarios(sc, 3)
    assert [v.seed for v in fleet] == [sc.seed, sc.seed + 1, sc.seed + 2]
    assert [v.setpoint_m for v in fleet] == [sc.setpoint_m, -3.0, sc.setpoint_m]
    assert fleet[1].sonar.noise_amplitude == 0.3 and fleet[2].sonar == sc.sonar
    with pytest.raises(ValueError, match=r'vehicle_overrides\[1\]\.rates is not allowed'):
        vehicle_scenarios(sc.replace(vehicle_overrides=({}, {'rates': {}})), 2)
    with pytest.raises(ValueError, match=r'vehicle_overrides\[0\]: setpoint_m = 1'):
        vehicle_scenarios(sc.replace(vehicle_overrides=({'setpoint_m': 1.0},)), 2)
    with pytest.raises(ValueError, match='more than the 1 vehicles'):
        vehicle_scenarios(sc, 1)


@pytest.mark.graph
def test_scenario_vehicles_key_and_its_errors(tmp_path, capsys):
    doc = {'name': 'fleet', 'vehicles': 2, 'vehicle_overrides': [{}, {'setpoint_m': -3.0}]}
    sc = scenario_from_dict(doc)
    assert fleet_size(sc) == 2 and fleet_size(sc, 4) == 4      # --vehicles wins
    assert [v.setpoint_m for v in vehicle_scenarios(sc)] == [-2.0, -3.0]
    with pytest.raises(ValueError, match='vehicles = 0 is not allowed'):
        scenario_from_dict({'vehicles': 0})
    with pytest.raises(ValueError, match='vehicle_overrides is not allowed: must be a list'):
        scenario_from_dict({'vehicle_overrides': {'seed': 3}})
    bad = tmp_path / 'bad.yaml'
    bad.write_text('scenario:\n  vehicles: 2\n  vehicle_overrides: [{}, {plant: {tau: -1}}]\n')
    assert cli.main(['run', '--scenario', str(bad), '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('auv-servo: error: vehicle_overrides[1].plant:')
    assert not (tmp_path / 'o').exists()


@pytest.mark.graph
def test_bad_vehicles_argument_is_one_line_exit_2(tmp_path, capsys):
    assert cli.main(['run', '--vehicles', '0', '--no-record', '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ['auv-servo: error: --vehicles = 0 is not allowed: must be an integer in '
                   '[1, 64]']
    assert not (tmp_path / 'metrics.json').exists()


# -- one graph, several vehicles --------------------------------------------------------------
@pytest.mark.graph
def test_fleet_graph_names_frames_one_clock_and_parameter_services(context):
    graph = Graph(load_scenario('paper_step'), context=context, vehicles=2)
    try:
        auv2 = graph.vehicles[1]
        assert auv2.plant.range_pub.topic_name == '/auv2/sonar/range'
        assert auv2.controller.command_pub.topic_name == '/auv2/thruster/command'
        assert auv2.estimator.diag_pub.topic_name == '/diagnostics'      # stays global
        assert auv2.plant.frame_id == 'auv2/sonar'
        assert auv2.estimator.frame_id == 'auv2/sonar_target'
        assert auv2.controller.target_frame == 'auv2/sonar_target'
        clocks = [p for n in graph.all_nodes() for p in n.publishers if p.topic_name == '/clock']
        assert len(clocks) == 1                                          # vehicle 1's plant
        # parameter services live in the namespace
        tester = rclpy.create_node('ns_param_tester', context=context)
        graph.executor.add_node(tester)
        client = AsyncParameterClient(tester, '/auv2/sliding_mode_controller')
        graph.spin_until(lambda: client.wait_for_services(timeout_sec=0.0), 'parameter services')
        future = client.set_parameters([Parameter('eta', value=2.0)])
        graph.spin_until(future.done, 'the parameter reply')
        assert future.result().results[0].successful
        assert float(auv2.controller.controller.params.eta) == 2.0
        assert float(graph.controller.controller.params.eta) != 2.0       # only /auv2's
        assert graph.foreign_publishers() == {}      # 4 own /diagnostics publishers, none foreign
    finally:
        graph.close()


@pytest.mark.graph
def test_three_vehicles_equal_three_solo_runs_and_bag_tools(context, tmp_path):
    sc = load_scenario('sonar_spikes').replace(
        duration_s=4.0, vehicle_overrides=({}, {'setpoint_m': -3.0}))
    fleet = run_scenario(sc, context=context, vehicles=3, record_dir=tmp_path / 'bag')
    metrics = fleet.metrics['vehicles']
    assert [m['namespace'] for m in metrics] == ['/auv1', '/auv2', '/auv3']
    for i, solo_sc in enumerate(vehicle_scenarios(sc, 3)):
        solo = run_scenario(solo_sc.replace(vehicle_overrides=()), context=context)
        assert np.array_equal(fleet.vehicle_x[i], solo.x), f'vehicle {i + 1}'
        assert np.array_equal(fleet.vehicle_n[i], solo.n)
        expected = {k: v for k, v in solo.metrics.items() if k not in RUN_DEPENDENT}
        assert {k: v for k, v in metrics[i].items() if k in expected} == \
            {k: v for k, v in expected.items() if k in metrics[i]}
    assert metrics[0]['seed'] + 2 == metrics[2]['seed']
    assert fleet.vehicle_x[0][-1] != fleet.vehicle_x[2][-1]       # different noise draws
    assert sum(m['estimator_counts']['rejected'] for m in metrics) > 0

    # the bag holds every vehicle; analyze gives one section each, --namespace one of them
    bag = tmp_path / 'bag'
    topics = set(read_bag_info(bag).topics)
    assert {'/auv1/sonar/range', '/auv3/thruster/command', '/clock', '/diagnostics'} <= topics
    sections = analyze_bag(bag)['bags']
    assert [s['namespace'] for s in sections] == ['/auv1', '/auv2', '/auv3']
    assert sections[1]['setpoint_m'] == pytest.approx(-3.0)
    assert [s['sonar']['rejected'] for s in sections] == \
        [m['estimator_counts']['rejected'] for m in metrics]
    assert analyze_bag(bag, namespace='/auv2') == sections[1]

    # reestimate one vehicle of it
    values, _, _ = resolve_params(None, [])
    with pytest.raises(ReestimateError, match='choose one with --namespace'):
        reestimate(str(bag), str(tmp_path / 're'), values)
    r = reestimate(str(bag), str(tmp_path / 're'), values, namespace='/auv2')
    assert set(read_bag_info(tmp_path / 're').topics) == {
        '/auv2/sonar/range', '/auv2/truth/odom', '/auv2/range_estimate',
        '/auv2/range_estimator/return_status', '/diagnostics'}
    assert r['published'] > 0 and r['position_rmse_m'] is not None
    # each vehicle's counts: its run's, analyze's and reestimate's of the same statuses
    assert {k: sections[1]['sonar'][k] for k in metrics[1]['estimator_counts']} == \
        metrics[1]['estimator_counts']
    assert {k: r[k] for k in metrics[1]['estimator_counts']} == metrics[1]['estimator_counts']

    # play one vehicle's topics of it back, record them again: every message, same bytes
    topic = '/auv2/sonar/range'
    rec = BagRecorder(tmp_path / 'replayed', [topic], context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(rec)
    played: dict[str, int] = {}
    th = threading.Thread(target=lambda: played.setdefault('n', play_bag_fast(
        str(bag), context=context, topics=[topic], wait_for_subscribers=1)))
    th.start()
    want = read_bag_info(bag).topics[topic].message_count
    deadline = time.monotonic() + 15.0
    while rec.recorded_counts().get(topic, 0) < want and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    th.join(10.0)
    executor.remove_node(rec)
    rec.close()
    rec.destroy_node()
    executor.shutdown()
    assert played['n'] == want
    assert [m.data for m in iter_messages(tmp_path / 'replayed')] == \
        [m.data for m in iter_messages(bag, [topic])]


# -- the three executables, two vehicles, one domain ------------------------------------------
def _start(spawn, exe: str, params: str, ns: str, *extra: str):
    return spawn([BIN / exe, '--ros-args', '-r', f'__ns:={ns}', '--params-file',
                  ROOT / 'config' / params, *extra])


@pytest.mark.process
def test_two_namespaced_process_graphs_converge_independently(spawn):
    """Six processes on one domain: /auv1 (its plant owns /clock, sim_speed 4) and /auv2 (its
    plant follows that /clock), set to different stand-offs. Wall-time processes: each vehicle
    must settle at its own setpoint within 0.05 m, the tolerance the single-vehicle
    tests/test_cross_process.py uses, i.e. the same numbers as each alone."""
    quiet = ('-p', 'noise_model:=none')
    procs = [
        _start(spawn, 'plant_sim', 'plant_sim.yaml', '/auv1', '-p', 'sim_speed:=4.0', *quiet),
        _start(spawn, 'plant_sim', 'plant_sim.yaml', '/auv2', '-p', 'publish_clock:=false',
               '-p', 'use_sim_time:=true', '-p', 'initial_position:=0.5', *quiet),
    ]
    for ns, setpoint in (('/auv1', -2.0), ('/auv2', -3.0)):
        procs.append(_start(spawn, 'range_estimator', 'range_estimator.yaml', ns))
        procs.append(_start(spawn, 'sliding_mode_controller', 'sliding_mode_controller.yaml',
                            ns, '-p', f'setpoint:={setpoint}'))
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('fleet_probe', context=ctx)
    truth: dict[str, list[float]] = {'/auv1': [], '/auv2': []}
    frames: dict[str, set[str]] = {'/auv1': set(), '/auv2': set()}
    for ns in truth:
        node.create_subscription(Odometry, f'{ns}/truth/odom',
                                 lambda m, ns=ns: truth[ns].append(m.pose.pose.position.x), 10)
        node.create_subscription(Range, f'{ns}/sonar/range',
                                 lambda m, ns=ns: frames[ns].add(m.header.frame_id), 10)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    target = 5.048
    want = {'/auv1': target - 2.0, '/auv2': target - 3.0}
    settled = dict.fromkeys(truth, 0)
    try:
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and min(settled.values()) < 20:
            executor.spin_once(timeout_sec=0.1)
            for p in procs:
                assert p.poll() is None, p.stderr_text(2000)
            for ns, xs in truth.items():
                if xs and abs(xs[-1] - want[ns]) < 0.05:
                    settled[ns] += 1
        assert min(settled.values()) >= 20, {ns: xs[-1:] for ns, xs in truth.items()}
        assert frames == {'/auv1': {'auv1/sonar'}, '/auv2': {'auv2/sonar'}}
        for ns in truth:
            assert node.count_publishers(f'{ns}/sonar/range') == 1
        assert node.count_publishers('/clock') == 1
    finally:
        # the test's participant is deleted first, while the processes' stay up: one deleted
        # as others leave can livelock in Fast DDS 2.14 (README, Stopping a node)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        spawn.stop(*procs, sig=signal.SIGTERM)
