"""``auv-servo up``: the node graph as separate processes from the bringup description.

Each test starts ``auv-servo up`` on its own ROS domain (conftest) and reads its stderr log
(every node's lines, prefixed with the node's name, and the supervisor's own). Every wait is
bounded; nothing is asserted about wall-clock durations.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import time
from pathlib import Path

import pytest

from auv_msgs_util.bag_reader import read_bag_info
from auv_plant_sim.graph.args import GRAPH_FAILURE_EXIT

pytestmark = pytest.mark.process

AUV_SERVO = Path(sys.executable).parent / 'auv-servo'
NODES = ('range_estimator', 'sliding_mode_controller', 'plant_sim')


def _wait_for(proc, pattern: str, timeout_s: float = 60.0) -> re.Match:
    """The first match of ``pattern`` in ``proc``'s stderr, waiting for it (bounded)."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = re.search(pattern, proc.stderr_text(None), re.M)
        if found:
            return found
        assert proc.poll() is None or time.monotonic() < deadline, proc.stderr_text()
        assert time.monotonic() < deadline, f'no {pattern!r} within {timeout_s} s'
        time.sleep(0.1)


def test_duration_runs_two_vehicles_and_finishes_the_bag(spawn, tmp_path):
    bag = tmp_path / 'bag'
    # at real-time speed: the recorder subscribes as it discovers each topic, a fraction of a
    # second of wall time after the nodes start (on a loaded machine up to a few seconds: a
    # 3 s run left one vehicle's commands unrecorded in about 1 run of 5), so the bag holds
    # the seconds after that
    p = spawn([AUV_SERVO, 'up', '--vehicles', '2', '--duration', '8', '--sim-speed', '1',
               '--record', bag])
    assert p.wait(timeout=120) == 0, p.stderr_text()
    log = p.stderr_text(None)
    for ns in ('auv1', 'auv2'):
        for node in NODES:
            # the node's own log lines, prefixed with its name
            assert re.search(rf'^\[{ns}/{node}\] +\[INFO\] .*\[{ns}\.{node}\]: ', log, re.M), \
                (ns, node)
            assert re.search(rf'^\[{ns}/{node}\] .*shutting down: SIGINT', log, re.M)
    assert re.search(r'^\[recorder\] .*bag complete', log, re.M)
    info = read_bag_info(bag)
    assert info.complete
    for ns in ('/auv1', '/auv2'):
        assert info.topics[f'{ns}/thruster/command'].message_count > 0
        assert info.topics[f'{ns}/truth/odom'].message_count > 0
    # it ran to 8 s of sim time: the recorder logs on /clock
    assert info.end_ns * 1e-9 >= 8.0 - 0.1


def test_sigint_stops_every_node_cleanly_and_the_bag_is_readable(spawn, tmp_path):
    bag = tmp_path / 'bag'
    p = spawn([AUV_SERVO, 'up', '--sim-speed', '2', '--record', bag])
    # every node up (the controller's start-up line) and the recorder on the graph's topics
    _wait_for(p, r'^\[sliding_mode_controller\] .*lambda1 ')
    _wait_for(p, r'^\[recorder\] .*recording /clock')
    _wait_for(p, r'^\[recorder\] .*recording /thruster/command')
    time.sleep(1.0)     # mid-run: some messages recorded (not a bound on anything)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=60) == 0, p.stderr_text()
    log = p.stderr_text(None)
    assert 'SIGINT: stopping every node' in log
    for node in NODES:
        assert re.search(rf'^\[{node}\] .*shutting down: SIGINT', log, re.M), node
    assert 'error' not in log.split('SIGINT: stopping every node')[1]
    info = read_bag_info(bag)
    assert info.complete and info.topics['/clock'].message_count > 0


def test_a_killed_node_stops_the_graph_naming_it(spawn):
    p = spawn([AUV_SERVO, 'up', '--sim-speed', '2'])
    pid = int(_wait_for(p, r'started range_estimator: pid (\d+)').group(1))
    _wait_for(p, r'^\[range_estimator\] .*estimate confirmed')
    os.kill(pid, signal.SIGKILL)
    assert p.wait(timeout=60) == GRAPH_FAILURE_EXIT, p.stderr_text()
    log = p.stderr_text(None)
    assert re.search(r'^auv-servo: error: node range_estimator exited with signal SIGKILL$',
                     log, re.M), log[-2000:]
    # the others were stopped, cleanly
    for node in ('sliding_mode_controller', 'plant_sim'):
        assert re.search(rf'^\[{node}\] .*shutting down: SIGINT', log, re.M), node


def test_respawn_restarts_a_killed_node(spawn):
    p = spawn([AUV_SERVO, 'up', '--sim-speed', '2', '--respawn', '--respawn-delay', '0.2'])
    pid = int(_wait_for(p, r'started range_estimator: pid (\d+)').group(1))
    _wait_for(p, r'^\[range_estimator\] .*estimate confirmed')
    os.kill(pid, signal.SIGKILL)
    _wait_for(p, r'range_estimator exited with signal SIGKILL; respawning')
    new_pid = int(_wait_for(p, r'started range_estimator \(start 2\): pid (\d+)').group(1))
    assert new_pid != pid
    # the new estimator closes the loop again: a second confirmation, the controller resumes
    _wait_for(p, r'(?s)start 2\).*^\[range_estimator\] .*estimate confirmed')
    _wait_for(p, r'(?s)start 2\).*^\[sliding_mode_controller\] .*failsafe left')
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=60) == 0, p.stderr_text()
    assert re.search(r'^\[range_estimator\] .*shutting down: SIGINT', p.stderr_text(None)
                     .split('start 2)')[1], re.M)


@pytest.mark.parametrize('argv, field', [
    (['--vehicles', '0'], '--vehicles'), (['--duration', '-1'], '--duration'),
    (['--params-file', '/nonexistent.yaml'], '--params-file'),
    (['--vehicles', '2', '--namespace', '/a'], '--namespace')])
def test_usage_errors_are_one_line(spawn, argv, field):
    p = spawn([AUV_SERVO, 'up', *argv])
    assert p.wait(timeout=60) == 2
    lines = p.stderr_text(None).strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('auv-servo: error: ') and field in lines[0]
