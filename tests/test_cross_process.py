"""The three executables as separate processes (what `ros2 run` starts) close the loop."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from process_helpers import stop_processes

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _start(exe: str, params: str, *extra: str) -> subprocess.Popen:
    cmd = [str(BIN / exe), '--ros-args', '--params-file', str(ROOT / 'config' / params), *extra]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=dict(os.environ))


def test_three_processes_close_the_loop():
    procs = [
        _start('plant_sim', 'plant_sim.yaml', '-p', 'sim_speed:=4.0', '-p',
               'noise_model:=none'),
        _start('range_estimator', 'range_estimator.yaml'),
        _start('sliding_mode_controller', 'sliding_mode_controller.yaml'),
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
        while time.monotonic() < deadline and settled < 20:
            executor.spin_once(timeout_sec=0.1)
            for p in procs:
                assert p.poll() is None, p.stderr.read().decode()[-2000:]
            if truth and abs(truth[-1] - target - setpoint) < 0.05:
                settled += 1
        assert estimates, 'the estimator process published no estimate'
        assert settled >= 20, f'loop did not settle: last position {truth[-1:]}'
        # the plant starts at x = 0, so settling at 3.048 m means the loop moved it there
    finally:
        stop_processes(procs)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert all(p.returncode == 0 for p in procs), [
        (p.returncode, p.stderr.read().decode()[-1500:]) for p in procs]
