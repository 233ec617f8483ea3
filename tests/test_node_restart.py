"""Kill the estimator process mid-run and restart it: the loop fails safe and resumes.

Separate processes, as `ros2 run` starts them: plant_sim owning /clock at sim_speed 2,
range_estimator, sliding_mode_controller and the `record` CLI (all with the param files in
config/), plus a probe node in this process. The estimator is SIGKILLed after the loop has
settled and restarted once the controller has failed safe (at least 2 s wall later). Every wait
is bounded.

The failsafe is judged on the controller's own stamps, in the order it published, not on when
the probe got round to a message: a command from an estimate carries that estimate's stamp, a
failsafe zero the controller's sim time. (On a loaded machine the probe's callbacks lag and the
plant's /clock runs slower than sim_speed, so wall-clock windows misjudge it.)
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

from auv_plant_sim.analysis.series import load_series
from auv_msgs_util.rosbag2_mcap import iter_messages

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
TARGET, SETPOINT = 5.048, -2.0
SIM_SPEED = 2.0


def _level(value) -> int:
    """DiagnosticStatus levels are bytes in rclpy (b'\\x02'); compare them as ints."""
    return value[0] if isinstance(value, (bytes, bytearray)) else int(value)


OK, ERROR = _level(DiagnosticStatus.OK), _level(DiagnosticStatus.ERROR)
_CTL = yaml.safe_load((ROOT / 'config' / 'sliding_mode_controller.yaml').read_text())
_CTL = _CTL['/**/sliding_mode_controller']['ros__parameters']
#: the controller's control period [s], from its param file
CONTROL_PERIOD_S = 1.0 / _CTL['control_rate_hz']
#: the estimate timeout and the estimator's coast timeout of this test [s]: 0.5 s (the
#: defaults are 0.25 and 0.2 s), so a delivery stall of a starved machine before the kill does
#: not fail the loop safe; the test judges the kill and the restart
ESTIMATE_TIMEOUT_S = COAST_TIMEOUT_S = 0.5
#: failsafe zero commands to see before the estimator is restarted
FAILSAFE_CMDS = 3


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def test_estimator_killed_and_restarted(tmp_path, spawn):
    def _start(exe: str, params: str, *extra: str):
        return spawn([BIN / exe, '--ros-args', '--params-file', ROOT / 'config' / params,
                      *extra])

    bag = tmp_path / 'bag'
    plant = _start('plant_sim', 'plant_sim.yaml', '-p', f'sim_speed:={SIM_SPEED}')
    ctl = _start('sliding_mode_controller', 'sliding_mode_controller.yaml',
                 '-p', f'estimate_timeout_s:={ESTIMATE_TIMEOUT_S}')
    est = _start('range_estimator', 'range_estimator.yaml',
                 '-p', f'coast_timeout_s:={COAST_TIMEOUT_S}')
    rec = spawn([BIN / 'record', '-o', bag, '/sonar/range', '/range_estimate',
                 '/thruster/command', '/truth/odom', '/diagnostics', '--ros-args', '-p',
                 'use_sim_time:=true'])
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('restart_probe', context=ctx)
    truth: list[tuple[float, float]] = []       # (wall, x target frame)
    cmds: list[tuple[float, int, float]] = []   # (wall, stamp ns, propeller rad/s)
    ctl_diag: list[tuple[float, int, int, str]] = []   # (wall, stamp ns, level, message)
    node.create_subscription(Odometry, '/truth/odom', lambda m: truth.append(
        (time.monotonic(), m.pose.pose.position.x - TARGET)), 100)
    node.create_subscription(JointState, '/thruster/command', lambda m: cmds.append(
        (time.monotonic(), _ns(m.header.stamp), float(m.velocity[0]))), 100)

    def on_diag(msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name == 'sliding_mode_controller':
                ctl_diag.append((time.monotonic(), _ns(msg.header.stamp), _level(s.level),
                                 s.message))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    always = [plant, ctl, rec]

    def spin_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
            for p in always:
                assert p.poll() is None, p.stderr_text(2000)

    def wait_settled(what: str, timeout_s: float = 90.0) -> float:
        deadline = time.monotonic() + timeout_s
        settled, seen = 0, len(truth)
        while settled < 40:               # 40 truth samples = 2 s sim within 5 cm
            assert time.monotonic() < deadline, f'{what}: not settled, last {truth[-1:]}'
            spin_for(0.05)
            for _, x in truth[seen:]:
                settled = settled + 1 if abs(x - SETPOINT) < 0.05 else 0
            seen = len(truth)
        return time.monotonic()

    est2 = None
    try:
        wait_settled('before the kill')
        spin_for(1.0)
        # -- kill the estimator ------------------------------------------------------------
        t_kill = time.monotonic()
        est.send_signal(signal.SIGKILL)
        est.wait(timeout=10)
        assert est.returncode == -signal.SIGKILL
        n_kill = len(cmds)
        spin_for(2.0)
        deadline = time.monotonic() + 60.0
        while not (sum(n == 0.0 for _, _, n in cmds[n_kill:]) >= FAILSAFE_CMDS and any(
                lvl == ERROR for t, _, lvl, _ in ctl_diag if t > t_kill)):
            assert time.monotonic() < deadline, ('no failsafe after the kill', cmds[-5:],
                                                 ctl_diag[-2:])
            spin_for(0.1)
        t_restart = time.monotonic()
        est2 = _start('range_estimator', 'range_estimator.yaml',
                      '-p', f'coast_timeout_s:={COAST_TIMEOUT_S}')
        always.append(est2)
        t_resettled = wait_settled('after the restart')
        spin_for(1.0)
        # -- stop the recorder with SIGINT: the bag is finished cleanly -----------------------
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=20)
        assert rec.returncode == 0, rec.stderr_text(2000)
        always.remove(rec)
    finally:
        # the test's participant is deleted first, while the processes' stay up: one deleted
        # as others leave can livelock in Fast DDS 2.14 (README, Stopping a node)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for p in (est2, ctl, plant, est, rec):
            if p is not None:
                spawn.stop(p, sig=signal.SIGTERM, timeout_s=15.0)

    # while the estimator was dead, in the order the controller published: commands from the
    # last estimate (stamped with it), then failsafe zeros (stamped with the controller's sim
    # time) once that estimate is estimate_timeout old, and nothing else until commands from
    # the restarted estimator's estimates
    assert all(n != 0.0 for _, _, n in cmds[n_kill // 2:n_kill])   # settled: commanding
    first_zero = next(i for i in range(n_kill, len(cmds)) if cmds[i][2] == 0.0)
    last_estimate_ns = cmds[first_zero - 1][1]
    resumed = next((i for i in range(first_zero, len(cmds)) if cmds[i][2] != 0.0), None)
    assert resumed is not None, 'no command after the restart'
    gap = cmds[first_zero:resumed]
    assert len(gap) >= FAILSAFE_CMDS, len(gap)
    assert all(n == 0.0 for _, _, n in gap)
    # the commands after the gap come from the new estimator's estimates (stamped after the
    # failsafe began), not from a stale one
    assert cmds[resumed][1] > cmds[first_zero][1], (cmds[resumed], cmds[first_zero])
    # the failsafe began on time, on sim time: estimate_timeout after the last estimate, within
    # a few control periods (the controller's timer may fire late on a loaded machine)
    late_s = (cmds[first_zero][1] - last_estimate_ns) * 1e-9
    assert ESTIMATE_TIMEOUT_S < late_s <= ESTIMATE_TIMEOUT_S + 5 * CONTROL_PERIOD_S, late_s
    # the controller's diagnostics while it failed safe: ERROR, naming the failsafe
    gap_diag = [(lvl, msg) for _, stamp, lvl, msg in ctl_diag
                if cmds[first_zero][1] <= stamp < cmds[resumed][1]]
    assert gap_diag, 'no controller diagnostics while the estimator was dead'
    assert all(lvl == ERROR and 'failsafe' in msg for lvl, msg in gap_diag), gap_diag
    # the plant kept running throughout (its rate is checked on sim time in the bag below)
    gap_truth = [t for t, _ in truth if t_kill < t < t_restart]
    assert gap_truth
    # after the restart the loop resumed: non-zero commands, settled again, no ERROR at the end
    assert any(n != 0.0 for t, _, n in cmds if t > t_restart)
    # (re-settling took t_resettled - t_restart wall seconds: printed below, bounded by
    # wait_settled's timeout, not asserted)
    assert ctl_diag[-1][2] == OK, ctl_diag[-1]

    # the recorder kept recording; its bag shows the gap in /range_estimate only
    log_t: dict[str, list[int]] = {'/range_estimate': [], '/truth/odom': []}
    for m in iter_messages(bag, topics=list(log_t)):
        log_t[m.topic].append(m.log_time_ns)
    est_gap = float(np.max(np.diff(np.array(log_t['/range_estimate'])))) * 1e-9
    truth_gap = float(np.max(np.diff(np.array(log_t['/truth/odom'])))) * 1e-9
    # the estimator was dead ~2 s wall = ~4 s sim (log times are on /clock)
    # (a loaded machine can starve the plant for a few hundred ms, so the truth gap is compared
    # with the estimate's, not with a wall-clock bound)
    assert est_gap > 1.0, est_gap
    assert truth_gap < 0.5 * est_gap, (truth_gap, est_gap)
    series = load_series(bag)
    assert series.truth_t.size > 100 and series.est_t.size > 100
    assert series.cmd_t.size > 100
    print(f'estimate gap {est_gap:.2f} s sim, largest truth gap {truth_gap:.3f} s; '
          f're-settled {t_resettled - t_restart:.1f} s wall after restart; '
          f'{len(gap)} zero commands in the gap, the first {late_s:.3f} s sim after the last '
          'estimate')
