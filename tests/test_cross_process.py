"""The three executables as separate processes (what `ros2 run` starts) close the loop."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from process_helpers import exit_ok

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _start(spawn, exe: str, params: str, *extra: str):
    return spawn([BIN / exe, '--ros-args', '--params-file', ROOT / 'config' / params, *extra])


def test_three_processes_close_the_loop(spawn):
    procs = [
        _start(spawn, 'plant_sim', 'plant_sim.yaml', '-p', 'sim_speed:=4.0', '-p',
               'noise_model:=none'),
        _start(spawn, 'range_estimator', 'range_estimator.yaml'),
        _start(spawn, 'sliding_mode_controller', 'sliding_mode_controller.yaml'),
    ]
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('cross_process_probe', context=ctx)
    truth: list[float] = []
    estimates: list[float] = []
    node.create_subscription(Odometry, '/truth/odom',
                             lambda m: truth.append(m.pose.pose.position.x), 10)
    node.create_subscription(Odometry, '/range_estimate',
                             lambda m: estimates.append(m.pose.pose.position.x), 10)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    target, setpoint = 5.048, -2.0
    try:
        deadline = time.monotonic() + 60.0
        settled = 0
        # until the loop has settled AND the probe has heard the estimator (its discovery of
        # the estimator's publisher can lag the plant's on a loaded machine)
        while time.monotonic() < deadline and (settled < 20 or len(estimates) < 5):
            executor.spin_once(timeout_sec=0.1)
            for p in procs:
                assert p.poll() is None, p.stderr_text(2000)
            if truth and abs(truth[-1] - target - setpoint) < 0.05:
                settled += 1
        assert estimates, 'the estimator process published no estimate'
        assert settled >= 20, f'loop did not settle: last position {truth[-1:]}'
        # the plant starts at x = 0, so settling at 3.048 m means the loop moved it there
    finally:
        # the test's participant is deleted first, while the processes' stay up: one deleted
        # as others leave can livelock in Fast DDS 2.14 (README, Stopping a node)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        spawn.stop(*procs, sig=signal.SIGTERM)
    assert all(exit_ok(p.returncode, p.stderr_text(None)) for p in procs), [
        (p.returncode, p.stderr_text(1500)) for p in procs]
