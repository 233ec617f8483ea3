"""Misconfiguration is caught and explained: mistyped parameters, bad parameter files, a sonar in
another frame, of another type or faster than max_rate_hz (issue 18, issue 12 bug 6)."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import Range

from auv_msgs_util.ros_params import UnknownParameterError
from auv_sonar_servo.range_estimator_node import RangeEstimatorNode
from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode
from process_helpers import exit_ok

BIN = Path(sys.executable).parent
EXECUTABLES = ['plant_sim', 'range_estimator', 'sliding_mode_controller']
TYPO = "unknown parameter 'lamda2' for /sliding_mode_controller; did you mean 'lambda2'?"


def _context(*ros_args: str) -> Context:
    ctx = Context()
    rclpy.init(context=ctx, args=['test', '--ros-args', *ros_args] if ros_args else None)
    return ctx


def _yaml(tmp_path: Path, text: str) -> str:
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    return str(path)


# ---------------------------------------------------------------- unknown names at start-up


@pytest.mark.process
def test_command_line_typo_warns_once_naming_the_closest_parameter(spawn):
    proc = spawn([BIN / 'sliding_mode_controller', '--ros-args', '-p', 'lamda2:=0.0'],
                 stdout=None, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    seen = threading.Event()

    def read() -> None:
        for line in proc.stderr:
            lines.append(line)
            if 'unknown parameter' in line:
                seen.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert seen.wait(timeout=60), ''.join(lines)
    finally:
        codes = spawn.stop(proc, sig=signal.SIGTERM)
        reader.join(timeout=10)
    assert exit_ok(codes[0], ''.join(lines)), ''.join(lines)
    warned = [line for line in lines if 'unknown parameter' in line]
    assert len(warned) == 1 and '[WARN]' in warned[0] and TYPO in warned[0]


@pytest.mark.graph
def test_params_file_typo_in_the_nodes_section_warns_and_default_stays(tmp_path, capfd):
    f = _yaml(tmp_path, 'sliding_mode_controller:\n  ros__parameters:\n    lamda2: 0.0\n'
                        '    lambda1: 2.0\n')
    ctx = _context('--params-file', f)
    try:
        node = SlidingModeControllerNode(context=ctx)
        err = capfd.readouterr().err
        assert err.count('unknown parameter') == 1 and TYPO in err
        assert node.get_parameter('lambda1').value == 2.0      # the rest of the file applies
        assert node.get_parameter('lambda2').value == 1.0      # integral action still on
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.graph
def test_wildcard_section_typo_warns_on_every_node(tmp_path, capfd):
    f = _yaml(tmp_path, '/**:\n  ros__parameters:\n    lamda2: 0.0\n')
    ctx = _context('--params-file', f)
    try:
        ctl = SlidingModeControllerNode(context=ctx)
        est = RangeEstimatorNode(context=ctx)
        err = capfd.readouterr().err
        assert TYPO in err
        assert "unknown parameter 'lamda2' for /range_estimator;" in err
        ctl.destroy_node()
        est.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.graph
def test_other_nodes_sections_of_a_shared_file_stay_silent(tmp_path, capfd):
    f = _yaml(tmp_path, 'range_estimator:\n  ros__parameters:\n    lamda2: 0.0\n'
                        'plant_sim:\n  ros__parameters:\n    tau: 0.2\n'
                        'sliding_mode_controller:\n  ros__parameters:\n    lambda2: 0.0\n')
    ctx = _context('--params-file', f)
    try:
        node = SlidingModeControllerNode(context=ctx)
        assert node.get_parameter('lambda2').value == 0.0
        assert 'unknown parameter' not in capfd.readouterr().err
        node.destroy_node()
        est = RangeEstimatorNode(context=ctx)    # its own section's typo is reported
        assert "unknown parameter 'lamda2' for /range_estimator" in capfd.readouterr().err
        est.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.graph
def test_strict_mode_in_process_raises_with_the_sentence():
    ctx = _context()
    try:
        with pytest.raises(ValueError, match="did you mean 'lambda2'"):
            SlidingModeControllerNode(context=ctx, parameter_overrides=[
                Parameter('strict_parameters', value=True), Parameter('lamda2', value=0.0)])
        node = SlidingModeControllerNode(context=ctx, parameter_overrides=[
            Parameter('strict_parameters', value=True), Parameter('lambda2', value=0.0)])
        assert node.get_parameter('lambda2').value == 0.0     # strict with known names: fine
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def _one_line_exit_2(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
    return lines[0]


@pytest.mark.process
@pytest.mark.parametrize('exe', EXECUTABLES)
def test_strict_mode_is_one_line_and_exit_2(exe):
    line = _one_line_exit_2([str(BIN / exe), '--ros-args', '-p', 'strict_parameters:=true',
                             '-p', 'max_rnage:=3.0'])
    assert line.startswith(f"{exe}: error: unknown parameter 'max_rnage' for /{exe};")
    assert 'strict_parameters is true' in line


@pytest.mark.process
@pytest.mark.parametrize('exe', EXECUTABLES)
def test_missing_params_file_is_one_line_naming_it(exe, tmp_path):
    missing = tmp_path / 'nope.yaml'
    line = _one_line_exit_2([str(BIN / exe), '--ros-args', '--params-file', str(missing)])
    assert line == (f'{exe}: error: --params-file {missing}: cannot be read '
                    '(No such file or directory)')


@pytest.mark.process
@pytest.mark.parametrize('text, why', [
    ('a: [b\n', 'not valid YAML at line 2'),
    ('- 1\n', 'not a ROS 2 parameter file'),
    ('sliding_mode_controller:\n  params:\n    a: 1\n', 'Cannot have a value before '
                                                         'ros__parameters'),   # from rcl
])
def test_malformed_params_file_is_one_line_naming_it(tmp_path, text, why):
    f = _yaml(tmp_path, text)
    line = _one_line_exit_2([str(BIN / 'sliding_mode_controller'), '--ros-args',
                             '--params-file', f])
    assert line.startswith('sliding_mode_controller: error: ') and f in line and why in line
    assert '.c:' not in line     # no rcl source locations


# ---------------------------------------------------------------- ros2 param load / set


def _spin_until(executor, done, what: str, limit: int = 2000) -> None:
    for _ in range(limit):
        if done():
            return
        executor.spin_once(timeout_sec=0.01)
    raise AssertionError(f'timed out waiting for {what}')


@pytest.mark.graph
def test_param_load_reports_unknown_names_with_the_closest_and_applies_the_rest(tmp_path,
                                                                                 capfd):
    f = _yaml(tmp_path, 'sliding_mode_controller:\n  ros__parameters:\n    lambda1: 2.5\n'
                        '    lamda2: 0.0\n')
    ctx = _context()
    executor = SingleThreadedExecutor(context=ctx)
    try:
        node = SlidingModeControllerNode(context=ctx)
        probe = rclpy.create_node('param_loader', context=ctx)
        executor.add_node(node)
        executor.add_node(probe)
        client = AsyncParameterClient(probe, 'sliding_mode_controller')
        assert client.wait_for_services(timeout_sec=30.0)
        future = client.load_parameter_file(f)     # what `ros2 param load` sends
        _spin_until(executor, future.done, 'set_parameters')
        results = future.result().results
        assert results[0].successful and node.get_parameter('lambda1').value == 2.5
        assert not results[1].successful and results[1].reason == TYPO
        assert node.get_parameter('lambda2').value == 1.0
        assert TYPO in capfd.readouterr().err        # the node's console says it too
        with pytest.raises(UnknownParameterError, match="did you mean 'lambda2'"):
            node.set_parameters([Parameter('lamda2', value=0.0)])
        probe.destroy_node()
        node.destroy_node()
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)


# ---------------------------------------------------------------- screening explanations


class _Sonar:
    """An estimator fed by a test publisher in one context, one return at a time."""

    def __init__(self, **overrides) -> None:
        self.ctx = _context()
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.node = RangeEstimatorNode(context=self.ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        self.pub_node = rclpy.create_node('fake_sonar', context=self.ctx)
        self.pub = self.pub_node.create_publisher(Range, '/sonar/range', 10)
        self.executor.add_node(self.node)
        self.executor.add_node(self.pub_node)
        self.t_ns = 1_000_000_000
        _spin_until(self.executor, lambda: self.pub.get_subscription_count() > 0, 'discovery')

    def send(self, n: int, *, frame: str = 'sonar', radiation: int = Range.ULTRASOUND,
             period_s: float = 0.05) -> None:
        for _ in range(n):
            self.t_ns += int(period_s * 1e9)
            msg = Range(radiation_type=radiation, min_range=0.1, max_range=50.0, range=3.0)
            msg.header.frame_id = frame
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.t_ns, 1_000_000_000)
            before = self.node.received
            self.pub.publish(msg)
            _spin_until(self.executor, lambda: self.node.received > before, 'the return')

    def diagnostics(self) -> dict[str, str]:
        status = self.node.diagnostic_status()
        return {'message': status.message, **{kv.key: kv.value for kv in status.values}}

    def close(self) -> None:
        self.executor.shutdown()
        self.pub_node.destroy_node()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


FRAME = ("returns from frame 'sonar_link' dropped: expected_frame_id is 'sonar'; "
         "set expected_frame_id:=sonar_link, or '' for any frame")


@pytest.mark.graph
def test_foreign_frame_sonar_is_explained_within_one_second_once(capfd):
    s = _Sonar()
    try:
        s.send(20, frame='sonar_link')            # one second of a 20 Hz sonar
        assert s.node.published == 0
        err = capfd.readouterr().err
        assert err.count(FRAME) == 1 and '[WARN]' in err
        d = s.diagnostics()
        assert d['screening_frame_id'] == FRAME and d['message'].startswith(FRAME)
        s.send(20, frame='sonar_link')            # still the same cause: no second WARN
        assert FRAME not in capfd.readouterr().err
        s.send(10)                                # the cause goes away ...
        assert 'screening_frame_id' not in s.diagnostics()
        assert 'no longer dropped by expected_frame_id' in capfd.readouterr().err
        s.send(5, frame='sonar_link')             # ... and comes back: explained again
        assert capfd.readouterr().err.count(FRAME) == 1
        # a changed parameter is judged afresh: still wrong, explained anew
        s.node.set_parameters([Parameter('expected_frame_id', value='sonar_lnk')])
        assert 'screening_frame_id' not in s.diagnostics()
        s.send(5, frame='sonar_link')
        assert "expected_frame_id is 'sonar_lnk'" in capfd.readouterr().err
        # the advice works
        s.node.set_parameters([Parameter('expected_frame_id', value='sonar_link')])
        assert 'screening_frame_id' not in s.diagnostics()
        published = s.node.published
        # after the dropped returns a fresh filter starts, confirmed by confirm_count returns
        confirm = s.node.pipeline.screening.confirm_count
        s.send(10 + confirm - 1, frame='sonar_link')
        assert s.node.published == published + 10
        assert 'screening_frame_id' not in s.diagnostics()
    finally:
        s.close()


@pytest.mark.process
def test_help_lists_strict_parameters():
    proc = subprocess.run([str(BIN / 'range_estimator'), '--help'], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0 and '  strict_parameters (bool, default False' in proc.stdout


@pytest.mark.graph
def test_foreign_returns_mixed_with_the_real_sonar_are_only_counted(capfd):
    s = _Sonar()
    try:
        for _ in range(20):
            s.send(1)
            s.send(1, frame='evil_sonar')
        assert s.node.screened['foreign'] == 20
        assert 'dropped:' not in capfd.readouterr().err
        assert not any(k.startswith('screening_') for k in s.diagnostics())
    finally:
        s.close()


@pytest.mark.graph
def test_wrong_radiation_type_is_explained():
    s = _Sonar()
    try:
        s.send(20, radiation=Range.INFRARED)
        assert s.diagnostics()['screening_radiation_type'] == (
            'returns of radiation_type 1 (INFRARED) dropped: expected_radiation_type is 0 '
            '(ULTRASOUND); set expected_radiation_type:=1, or -1 for any type')
        assert 'screening_frame_id' not in s.diagnostics()
    finally:
        s.close()


@pytest.mark.graph
def test_sonar_faster_than_max_rate_hz_is_explained(capfd):
    s = _Sonar(max_rate_hz=200.0)
    try:
        s.send(40, period_s=0.0025)               # a 400 Hz sonar: every other return dropped
        assert s.node.screened['flood'] == 20
        why = s.diagnostics()['screening_rate']
        assert why.startswith('sonar returns arrive at 400 Hz, above max_rate_hz 200:')
        assert why.endswith('set max_rate_hz:=500 (or higher)')
        assert capfd.readouterr().err.count('sonar returns arrive at') == 1
        s.node.set_parameters([Parameter('max_rate_hz', value=500.0)])
        flood = s.node.screened['flood']
        s.send(10, period_s=0.0025)
        assert s.node.screened['flood'] == flood
        assert 'screening_rate' not in s.diagnostics()
    finally:
        s.close()
