"""The three executables (what ``ros2 run`` starts) settled at the stand-off; the estimator
deactivated for a while through ``/range_estimator/change_state`` (what ``ros2 lifecycle set
/range_estimator deactivate`` calls), the current carrying the vehicle off, then activated:
the vehicle never comes inside ``min_standoff``, settles again, and the estimator says it
re-initialised its filter once (no re-acquire loop).

Before, in 3 of 4 such tries the estimator re-acquired every ~0.55 s without end and the
vehicle went through its target or out to 25-29 m.
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest
import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from process_helpers import exit_ok

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TARGET, SETPOINT, MIN_STANDOFF = 5.048, -2.0, 1.0   # config/plant_sim.yaml, controller yaml
SIM_SPEED = 4.0
GAP_S = 8.0                    # sim seconds inactive (the 6-13 s)
WALL_LIMIT_S = 90.0            # every wait below is bounded by this


def _start(spawn, exe: str, params: str, *extra: str):
    return spawn([BIN / exe, '--ros-args', '--params-file', ROOT / 'config' / params, *extra])


def test_estimator_deactivated_then_activated_recovers_without_passing_min_standoff(spawn):
    procs = [
        _start(spawn, 'plant_sim', 'plant_sim.yaml', '-p', f'sim_speed:={SIM_SPEED}'),
        _start(spawn, 'range_estimator', 'range_estimator.yaml'),
        _start(spawn, 'sliding_mode_controller', 'sliding_mode_controller.yaml'),
    ]
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('reactivation_probe', context=ctx)
    truth: list[tuple[float, float]] = []        # (sim time [s], true range [m])
    node.create_subscription(
        Odometry, '/truth/odom',
        lambda m: truth.append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
                                TARGET - m.pose.pose.position.x)), 50)
    client = node.create_client(ChangeState, '/range_estimator/change_state')
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    deadline = time.monotonic() + WALL_LIMIT_S

    def spin_until(cond, what: str) -> None:
        while not cond():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            executor.spin_once(timeout_sec=0.05)
            for p in procs:
                assert p.poll() is None, p.stderr_text(2000)

    def transition(tid: int) -> None:
        spin_until(client.service_is_ready, 'the estimator change_state service')
        request = ChangeState.Request()
        request.transition.id = tid
        future = client.call_async(request)
        spin_until(future.done, 'the change_state response')
        assert future.result().success

    def settled() -> bool:
        last = truth[-40:]
        return len(last) == 40 and all(abs(r + SETPOINT) < 0.2 for _, r in last)

    try:
        spin_until(settled, 'the loop to settle at the stand-off')
        transition(Transition.TRANSITION_DEACTIVATE)
        t_off = truth[-1][0]
        spin_until(lambda: truth[-1][0] >= t_off + GAP_S, f'{GAP_S} s inactive')
        drifted = truth[-1][1]
        transition(Transition.TRANSITION_ACTIVATE)
        t_on = truth[-1][0]
        spin_until(lambda: truth[-1][0] >= t_on + 20.0 and settled(), 'the loop to settle again')
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        spawn.stop(*procs, sig=signal.SIGTERM)
    after = [r for t, r in truth if t >= t_off]
    # t_off is the last truth sample taken when the deactivation answered: on a loaded machine
    # the probe's queue lags the plant by up to ~1 s of sim time, so the vehicle drifts for
    # GAP_S minus that lag (about 0.4 m/s at first): judged with that margin
    assert drifted > -SETPOINT + 2.0, f'the current did not carry the vehicle off: {drifted}'
    assert min(after) >= MIN_STANDOFF, min(after)
    assert max(after) < 25.0
    # after the activation: one fresh filter (the gap made the held one stale), confirmed,
    # and no re-acquire loop (before the deactivation a loaded machine may delay returns
    # past coast_timeout_s too: that is the same rule, not what this test judges)
    log = procs[1].stderr_text(None)
    assert '] [range_estimator]: activated' in log, log[-3000:]
    after_on = log.split('] [range_estimator]: activated', 1)[1]
    fresh = [line for line in after_on.splitlines() if 'filter re-initialised' in line]
    assert len(fresh) == 1, log[-3000:]
    gap = float(fresh[0].split('no accepted return for ')[1].split(' s')[0])
    assert gap >= GAP_S - 2.0, fresh[0]     # the same probe lag as for `drifted`
    assert 'estimate confirmed by' in after_on and 're-acquired' not in after_on, log[-3000:]
    assert all(exit_ok(p.returncode, p.stderr_text(None)) for p in procs), [
        (p.returncode, p.stderr_text(1500)) for p in procs]
