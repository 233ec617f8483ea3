"""The nodes' logs: one start-up line, each state change once (never once per cycle), read
from the console output (pytest's ``capfd``: rcutils writes each line to stderr as it is
logged); ``--ros-args --log-level`` and the log file of a node process."""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from pathlib import Path

import pytest
from rclpy.parameter import Parameter

from auv_msgs_util.state_changes import ENTERED, LEFT, StateChanges
from auv_plant_sim.plant.node import PlantSimNode
from lifecycle_harness import ControllerRig, Driver, EstimatorRig, log_lines
from process_helpers import exit_ok

WARN, INFO = 'WARN', 'INFO'
ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@pytest.mark.pure
def test_state_changes_reports_each_edge_once():
    sc = StateChanges()
    assert [sc.update('failsafe', a) for a in (False, True, True, True, False, False, True)] \
        == [None, ENTERED, None, None, LEFT, None, ENTERED]
    assert sc.active('failsafe') and not sc.active('other')
    assert sc.value_changed('setpoint', -2.0) == (None, -2.0)
    assert sc.value_changed('setpoint', -2.0) is None
    assert sc.value_changed('setpoint', -3.0) == (-2.0, -3.0)
    sc.reset()
    assert not sc.active('failsafe') and sc.value_changed('setpoint', -3.0) == (None, -3.0)


def _levels(lines: list[tuple[str, str]], text: str) -> list[str]:
    return [level for level, msg in lines if text in msg]


@pytest.mark.graph
def test_controller_logs_each_state_change_once(context, capfd):
    rig = ControllerRig(context)
    ctl = rig.ctl
    name = 'sliding_mode_controller'
    try:
        for _ in range(10):
            rig.tick()
        for _ in range(30):                 # 1.5 s without estimates: 20 failsafe cycles
            rig.tick(estimate=False)
        assert ctl.failsafe_cycles >= 15
        for _ in range(10):
            rig.tick()
        ctl.set_parameters([Parameter('setpoint', value=-2.5)])
        for _ in range(10):
            rig.tick()
        ctl.set_parameters([Parameter('max_propeller_speed', value=10.0)])
        for _ in range(10):
            rig.tick()
        ctl.set_parameters([Parameter('max_propeller_speed', value=400.0)])
        for _ in range(10):
            rig.tick()
        lines = log_lines(capfd.readouterr().err, name)
        assert ctl.cycles == 80
        for text, level in (('failsafe entered: estimate is', WARN), ('failsafe left', INFO),
                            ('setpoint changed: -2 -> -2.5 m', INFO),
                            ('saturation entered', WARN), ('saturation left', INFO)):
            assert _levels(lines, text) == [level], (text, lines)
        startup = [msg for _, msg in lines if 'lambda1 1 1/s' in msg]
        assert len(startup) == 1 and 'sim time (/clock)' in startup[0]
        assert '/range_estimate' in startup[0] and '/thruster/command' in startup[0]
        # 80 cycles, and only the start-up line and the five changes were logged
        assert len(lines) == 6, lines
    finally:
        rig.close()


@pytest.mark.graph
def test_estimator_logs_each_state_change_once(context, capfd):
    rig = EstimatorRig(context, sim_time=True)
    est = rig.est
    try:
        # a slowly moving target: accepted, never frozen
        def moving(k: int) -> float:
            return 5.0 + 0.002 * (k % 7)
        for _ in range(40):
            rig.ret(moving(rig.k))
        for _ in range(30):                 # 1.5 s without returns: STALE
            rig.ret(None)
        for _ in range(20):
            rig.ret(moving(rig.k))
        for _ in range(25):                 # the target moved 3 m: gated, then re-acquired
            rig.ret(8.0 + 0.002 * (rig.k % 7))
        for _ in range(25):                 # a frozen sonar: 25 identical returns
            rig.ret(8.0)
        for _ in range(20):
            rig.ret(8.0 + 0.002 * (rig.k % 7))
        rig.flood(4, 8.0)       # 1-4 ms after the last return (max_rate_hz 200)
        for _ in range(25):
            rig.ret(8.0 + 0.002 * (rig.k % 7))
        lines = log_lines(capfd.readouterr().err, 'range_estimator')
        assert est.screened['flood'] == 4
        assert int(est.estimator.counts['reacquired']) == 1
        confirm = est.pipeline.screening.confirm_count
        for text, level in (('filter initialised on range 5.000 m', INFO),
                            ('STALE: no sonar return for', WARN),
                            # the gap made the filter's rate stale: a fresh one
                            ('filter re-initialised on range 5.000 m: no accepted return for '
                             '1.55 s', WARN),
                            ('sonar returns again', INFO),
                            # the gated returns: the estimate is withheld once coasting ends
                            ('no accepted return for 0.45 s; estimate withheld', WARN),
                            ('re-acquired on range 8.0', WARN),
                            ('sonar frozen: ', WARN), ('sonar no longer frozen', INFO),
                            ('flood: 4 returns', WARN), ('flood over', INFO)):
            assert _levels(lines, text) == [level], (text, lines)
        # each (re-)initialisation and the re-acquire withhold the estimate until confirmed
        assert _levels(lines, f'withheld until {confirm} returns confirm it') == [INFO, WARN, WARN]
        assert [m for _, m in lines if m.startswith('estimate confirmed')] == [
            f'estimate confirmed by {confirm} returns: published'] + 2 * [
            f'estimate confirmed by {confirm} returns: published again']
        # 185 periods, 18 diagnostics ticks: the start-up line and the changes only
        assert len(lines) == 14, lines
    finally:
        rig.close()


@pytest.mark.graph
def test_dropout_is_logged_as_withheld_estimate_not_as_frozen_sonar(context, capfd):
    rig = EstimatorRig(context, sim_time=True)
    est = rig.est
    try:
        for _ in range(20):
            rig.ret(5.0 + 0.002 * (rig.k % 7))
        for _ in range(25):                 # 1.25 s of +inf (REP-117 no return)
            rig.ret(math.inf)
        assert est.identical_run == 1
        for _ in range(20):
            rig.ret(5.0 + 0.002 * (rig.k % 7))
        lines = log_lines(capfd.readouterr().err, 'range_estimator')
        assert _levels(lines, 'frozen') == []
        # withheld when coasting ends; the first return after the gap starts a fresh filter,
        # whose estimate is published again once confirmed
        assert _levels(lines, 'estimate withheld; the last return is no return (+inf') == [WARN]
        assert _levels(lines, 'filter re-initialised on range 5.0') == [WARN]
        assert _levels(lines, 'published again') == [INFO]
    finally:
        rig.close()


@pytest.mark.graph
def test_plant_logs_command_timeout_once(context, capfd):
    plant = PlantSimNode(parameter_overrides=[Parameter('publish_clock', value=True),
                                              Parameter('command_timeout_s', value=1.0)],
                         context=context)
    plant.timer.cancel()        # stepped by the test
    drv = Driver(context, [plant])
    try:
        def command(n: float) -> None:
            received = plant.commands_received + 1
            drv.publish_command(plant.sim_time_ns, n)
            drv.spin_until(lambda: plant.commands_received >= received, 'the command')
        command(50.0)
        for _ in range(250):        # 2.5 s without commands
            plant.advance()
        assert plant.active_command() == 0.0
        command(50.0)
        for _ in range(10):
            plant.advance()
        lines = log_lines(capfd.readouterr().err, 'plant_sim')
        assert _levels(lines, 'command timeout') == [WARN]
        assert _levels(lines, 'commands resumed') == [INFO]
        startup = lines[0][1]
        assert 'publishes /clock' in startup and '/sonar/range at 20 Hz' in startup
        assert len(lines) == 3, lines
    finally:
        drv.close()
        plant.destroy_node()


def _wait_for_text(path_glob: Path, text: str, timeout_s: float = 60.0) -> str:
    deadline = time.monotonic() + timeout_s
    content = ''
    while time.monotonic() < deadline:
        files = sorted(path_glob.parent.glob(path_glob.name))
        content = ''.join(f.read_text() for f in files)
        if text in content:
            return content
        time.sleep(0.2)
    raise AssertionError(f'{text!r} not logged within {timeout_s} s: {content!r}')


@pytest.mark.parametrize('level_args, startup_shown', [((), True),
                                                       (('--log-level', 'warn'), False)])
@pytest.mark.process
def test_log_level_argument_and_log_file(tmp_path, level_args, startup_shown, spawn):
    # wall clock so the failsafe WARN ("no estimate yet") comes without a plant
    env = dict(os.environ, ROS_LOG_DIR=str(tmp_path))
    cmd = [str(BIN / 'sliding_mode_controller'), '--ros-args', '--params-file',
           str(ROOT / 'config' / 'sliding_mode_controller.yaml'), '-p', 'use_sim_time:=false',
           *level_args]
    proc = spawn(cmd, env=env)
    try:
        content = _wait_for_text(tmp_path / '*.log', 'failsafe entered: no estimate yet')
    finally:
        codes = spawn.stop(proc, sig=signal.SIGTERM)
    stderr = proc.stderr_text(None)
    assert exit_ok(codes[0], stderr), stderr
    content = ''.join(f.read_text() for f in tmp_path.glob('*.log'))
    assert ('lambda1 1 1/s' in content) == startup_shown
    assert ('lambda1 1 1/s' in stderr) == startup_shown
    assert 'failsafe entered' in stderr
    assert content.count('failsafe entered') == 1
    assert ('shutting down: SIGTERM' in content) == startup_shown
