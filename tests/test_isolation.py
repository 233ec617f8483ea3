"""Isolated runs: the private-domain allocator, concurrent ``auv-servo run``s, a run next to a
graph already running, and a stalled graph as a one-line error."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from auv_msgs_util import ros_domain
from auv_msgs_util.ros_domain import (DomainUnavailableError, acquire_domain, bound_udp_ports,
                                      describe_foreign, domain_in_use, domain_ports,
                                      foreign_publishers, parse_domain_id, user_domain)
from auv_plant_sim.graph.setup import OWNED_TOPICS
from process_helpers import exit_ok

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# metrics that depend on the machine or on the domain a run was given, not on its trajectory
RUN_DEPENDENT = ('wall_time_s', 'real_time_factor', 'ros_domain_id')


def _free_domains(count: int) -> list[int]:
    free = []
    for d in ros_domain.POOL:
        if d == user_domain() or domain_in_use(d):
            continue
        with ros_domain.lock_domain(d) as probe:
            if probe.held:
                free.append(d)
        if len(free) == count:
            return free
    raise AssertionError('not enough unused ROS domains on this machine')


# -- the allocator ----------------------------------------------------------------------------
@pytest.mark.pure
def test_leases_exclude_each_other_until_released(tmp_path):
    a, b = _free_domains(2)
    first = acquire_domain(candidates=[a, b], lock_dir=tmp_path)
    second = acquire_domain(candidates=[a, b], lock_dir=tmp_path)
    assert (first.domain_id, second.domain_id) == (a, b)
    with pytest.raises(DomainUnavailableError, match='no free ROS domain'):
        acquire_domain(candidates=[a, b], lock_dir=tmp_path)
    first.release()
    with acquire_domain(candidates=[a, b], lock_dir=tmp_path) as again:
        assert again.domain_id == a
    assert not again.held
    second.release()


@pytest.mark.process
def test_lease_held_by_another_process_is_skipped_and_freed_by_its_death(tmp_path, spawn):
    a, b = _free_domains(2)
    code = ('import sys, time; from pathlib import Path; '
            'from auv_msgs_util.ros_domain import acquire_domain; '
            f'lease = acquire_domain(candidates=[{a}], lock_dir=Path({str(tmp_path)!r})); '
            'print(lease.domain_id, flush=True); time.sleep(60)')
    holder = spawn([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == str(a), holder.stderr_text()
    with acquire_domain(candidates=[a, b], lock_dir=tmp_path) as lease:
        assert lease.domain_id == b
    holder.send_signal(signal.SIGKILL)  # no clean-up: the kernel drops the flock
    holder.wait(timeout=10)
    with acquire_domain(candidates=[a, b], lock_dir=tmp_path) as lease:
        assert lease.domain_id == a


@pytest.mark.pure
def test_domain_with_a_bound_rtps_port_is_skipped(tmp_path):
    a, b = _free_domains(2)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', domain_ports(a).start + 11))  # a participant's unicast port
        assert domain_in_use(a)
        with acquire_domain(candidates=[a, b], lock_dir=tmp_path) as lease:
            assert lease.domain_id == b
    assert not domain_in_use(a)


@pytest.mark.pure
def test_bound_udp_ports_reads_proc_net(tmp_path):
    header = '  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt\n'
    (tmp_path / 'udp').write_text(header + '   1: 0100007F:1CF3 00000000:0000 07 0:0 00:0 0\n')
    (tmp_path / 'udp6').write_text(header + '   2: 00000000000000000000000000000000:6842 '
                                   '00000000000000000000000000000000:0000 07 0:0 00:0 0\n')
    assert bound_udp_ports(tmp_path) == {0x1CF3, 0x6842}
    assert domain_in_use(0, {0x1CF3}) and not domain_in_use(1, {0x1CF3})
    assert bound_udp_ports(tmp_path / 'missing') is None


@pytest.mark.pure
def test_domain_ids_are_validated():
    assert parse_domain_id(' 42 ') == 42
    for bad in ('233', '-1', 'x', '1.5'):
        with pytest.raises(ValueError, match=r'--domain = .* must be an integer 0\.\.232'):
            parse_domain_id(bad, '--domain')
    assert user_domain({}) == 0 and user_domain({'ROS_DOMAIN_ID': '7'}) == 7


@pytest.mark.pure
def test_foreign_publishers_are_counted_not_named():
    # the standalone plant has the same node name as the graph's own
    observed = {'/clock': ['/plant_sim', '/plant_sim'], '/sonar/range': ['/plant_sim'],
                '/diagnostics': ['/range_estimator', '/sliding_mode_controller']}
    own = {'/clock': 1, '/sonar/range': 1, '/diagnostics': 2}
    foreign = foreign_publishers(observed, own)
    assert foreign == {'/clock': ['/plant_sim', '/plant_sim']}
    line = describe_foreign(foreign, own, 0)
    assert '\n' not in line and 'ROS domain 0' in line and '/clock: 2 publishers' in line
    unnamed = describe_foreign({'/clock': ['/plant_sim', '/_NODE_NAME_UNKNOWN_']}, own, 3)
    assert 'publishing nodes /plant_sim, 1 unnamed)' in unnamed


# -- auv-servo run, as a user starts it -------------------------------------------------------
def _shell_env() -> dict[str, str]:
    """An ordinary shell: no ROS_DOMAIN_ID, default discovery range."""
    env = dict(os.environ)
    for name in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        env.pop(name, None)
    return env


def _start_run(spawn, out: Path, *args: str,
               env: dict[str, str] | None = None) -> subprocess.Popen:
    cmd = [BIN / 'auv-servo', 'run', '--out', out, '--stall-timeout', '120', *args]
    return spawn(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                 env=env or _shell_env())


def _finish(proc: subprocess.Popen, out: Path) -> tuple[dict, str]:
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-2000:]
    metrics = json.loads((out / 'metrics.json').read_text())
    header = stdout.splitlines()[0]
    assert f"ROS domain {metrics['ros_domain_id']} (private" in header, header
    return metrics, stdout


def _trajectory_metrics(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in RUN_DEPENDENT}


def _bag_counts(out: Path) -> dict[str, int]:
    from auv_msgs_util.rosbag2_mcap import read_bag_info
    return {name: t.message_count for name, t in read_bag_info(out / 'bag').topics.items()}


SCENARIOS = ('paper_step', 'sonar_spikes', 'current_step', 'sonar_dropout')


@pytest.mark.process
def test_four_concurrent_runs_match_each_run_alone(tmp_path, spawn):
    duration = ('--duration', '35')  # past current_step's step at 30 s
    alone = {}
    for name in SCENARIOS:
        out = tmp_path / f'alone_{name}'
        alone[name] = _finish(_start_run(spawn, out, '--scenario', name, *duration), out)[0]
    procs = {name: _start_run(spawn, tmp_path / f'together_{name}', '--scenario', name, *duration)
             for name in SCENARIOS}
    together = {name: _finish(p, tmp_path / f'together_{name}')[0] for name, p in procs.items()}
    domains = [m['ros_domain_id'] for m in together.values()]
    assert len(set(domains)) == len(SCENARIOS) and 0 not in domains
    for name in SCENARIOS:
        assert together[name]['isolation'] == 'private'
        assert _trajectory_metrics(together[name]) == _trajectory_metrics(alone[name]), name
        assert (_bag_counts(tmp_path / f'together_{name}')
                == _bag_counts(tmp_path / f'alone_{name}')), name


def _start_node(spawn, exe: str, params: str) -> subprocess.Popen:
    return spawn([BIN / exe, '--ros-args', '--params-file', ROOT / 'config' / params])


def _wait_for_publishers(topics: tuple[str, ...], timeout_s: float = 60.0) -> None:
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('isolation_probe', context=ctx)
    try:
        deadline = time.monotonic() + timeout_s
        while not all(node.count_publishers(t) for t in topics):
            assert time.monotonic() < deadline, 'the standalone nodes never appeared'
            time.sleep(0.1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.process
def test_run_next_to_the_standalone_nodes(tmp_path, spawn):
    # The "user's domain" is this test process's own (tests/conftest.py), so the three
    # standalone executables never meet another engineer's graph; the run sees it as the
    # shell's ROS_DOMAIN_ID, exactly as on the default domain.
    env = dict(os.environ)
    reference, _ = _finish(_start_run(spawn, tmp_path / 'alone', '--duration', '10', env=env),
                           tmp_path / 'alone')
    nodes = [_start_node(spawn, 'plant_sim', 'plant_sim.yaml'),
             _start_node(spawn, 'range_estimator', 'range_estimator.yaml'),
             _start_node(spawn, 'sliding_mode_controller', 'sliding_mode_controller.yaml')]
    try:
        _wait_for_publishers(('/clock', '/sonar/range', '/range_estimate', '/thruster/command'))
        private, _ = _finish(_start_run(spawn, tmp_path / 'private', '--duration', '10', env=env),
                             tmp_path / 'private')
        assert private['ros_domain_id'] != int(env['ROS_DOMAIN_ID'])
        assert _trajectory_metrics(private) == _trajectory_metrics(reference)
        # the discovery wait ends at the first foreign publisher found; a long one keeps a
        # loaded machine's slow discovery from letting the run start among them
        visible = _start_run(spawn, tmp_path / 'visible', '--visible', '--discovery-wait', '60',
                             env=env)
        stdout, stderr = visible.communicate(timeout=600)
        for p in nodes:
            assert p.poll() is None, p.stderr_text(2000)
    finally:
        codes = spawn.stop(*nodes, sig=signal.SIGTERM)
    assert all(exit_ok(c, p.stderr_text(None)) for c, p in zip(codes, nodes)), [
        (c, p.stderr_text(1500)) for c, p in zip(codes, nodes)]
    errors = [line for line in stderr.splitlines() if 'error' in line.lower()]
    assert visible.returncode == 3, stderr[-2000:]
    assert 'Traceback' not in stderr and len(errors) == 1, stderr
    assert errors[0].startswith(f"auv-servo: error: foreign publisher on ROS domain "
                                f"{env['ROS_DOMAIN_ID']}: ")
    # which of the nodes' topics are discovered first varies; at least one is named
    assert any(f' {topic}' in errors[0] for topic in OWNED_TOPICS), errors[0]
    assert f"ROS domain {env['ROS_DOMAIN_ID']} (visible" in stdout.splitlines()[0]
    assert not (tmp_path / 'visible' / 'metrics.json').exists()


@pytest.mark.graph
def test_stalled_graph_is_one_line_error_with_the_bag_finalised(tmp_path, monkeypatch, capfd):
    from auv_msgs_util.rosbag2_mcap import read_bag_info
    from auv_plant_sim import cli
    from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode
    monkeypatch.setattr(SlidingModeControllerNode, '_on_timer', lambda self: None)
    code = cli.main(['run', '--duration', '5', '--out', str(tmp_path), '--stall-timeout', '0.5'])
    err = capfd.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith('auv-servo: error:')]
    assert code == 3, err
    assert len(errors) == 1 and 'Traceback' not in err, err
    assert errors[0].startswith('auv-servo: error: graph stalled: waited 0.5 s (wall) for the '
                                'propeller command at the plant at sim time 0.050 s; likely '
                                'cause: ')  # the first control tick (20 Hz)
    assert errors[0].endswith(f'(bag finalised: {tmp_path / "bag"})')
    info = read_bag_info(tmp_path / 'bag')  # strict reader: complete, CRCs valid
    # everything published before the stall is in the bag: the 20 Hz sonar returns at
    # t = 0 and 0.05 s, and /clock at 0 and at the tick
    assert info.topics['/sonar/range'].message_count == 2
    assert info.topics['/clock'].message_count == 2


@pytest.mark.graph
@pytest.mark.parametrize('argv, field', [
    (['--domain', '233'], '--domain'), (['--domain', 'zero'], '--domain'),
    (['--stall-timeout', '0'], '--stall-timeout'),
    (['--visible', '--discovery-wait', '-1'], '--discovery-wait'),
    (['--domain', '7', '--discovery-wait', 'inf'], '--discovery-wait'),
    (['--discovery-wait', '5'], '--discovery-wait')])
def test_bad_isolation_arguments_are_one_line_errors(argv, field, tmp_path, capfd):
    from auv_plant_sim import cli
    assert cli.main(['run', '--out', str(tmp_path), *argv]) == 2
    err = capfd.readouterr().err.strip()
    assert err.startswith(f'auv-servo: error: {field} ') and '\n' not in err


@pytest.mark.graph
def test_shared_domain_run_refuses_a_foreign_publisher_but_not_a_setpoint_publisher():
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.context import Context
    from sensor_msgs.msg import Range

    from auv_plant_sim.scenario.model import load_scenario
    from auv_plant_sim.graph.graph import ForeignPublisherError
    from auv_plant_sim.graph.run import run_scenario
    user, graph_ctx = Context(), Context()
    rclpy.init(context=user)
    rclpy.init(context=graph_ctx)
    node = rclpy.create_node('user_tools', context=user)
    try:
        node.create_publisher(PointStamped, '/setpoint', 10)  # the user's input: allowed
        sc = load_scenario('paper_step')
        result = run_scenario(sc, duration_s=2.0, context=graph_ctx, shared_domain=True)
        assert result.metrics['ros_domain_id'] == int(os.environ['ROS_DOMAIN_ID'])
        node.create_publisher(Range, '/sonar/range', 10)  # a second sonar: refused
        with pytest.raises(ForeignPublisherError) as info:
            run_scenario(sc, duration_s=20.0, context=graph_ctx, shared_domain=True)
        message = str(info.value)
        assert message.startswith('foreign publisher on ROS domain '), message
        assert ' /sonar/range ' in message and '/setpoint' not in message
        assert '\n' not in message
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=user)
        rclpy.try_shutdown(context=graph_ctx)


@pytest.mark.graph
@pytest.mark.parametrize('argv, wait', [(['--discovery-wait', '0'], 0.0),
                                        (['--discovery-wait', '0.3'], 0.3)])
def test_discovery_wait_is_the_shared_domain_runs_wait(argv, wait, tmp_path, monkeypatch):
    # the option's value is what the graph spins for before the first step (0 allowed)
    from auv_plant_sim import cli
    from auv_plant_sim.graph.graph import Graph
    seen = []
    watch = Graph.watch_for_foreign

    def spy(self, duration_s):
        seen.append(duration_s)
        return watch(self, duration_s)
    monkeypatch.setattr(Graph, 'watch_for_foreign', spy)
    assert cli.main(['run', '--visible', *argv, '--duration', '1', '--no-record',
                     '--out', str(tmp_path)]) == 0
    assert seen == [wait]
