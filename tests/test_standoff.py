"""Safe stand-off (issue 15): the one setpoint rule of the controller core, as the batch
simulation, the scenario loader, the controller node (parameter and /setpoint topic) and the
node graph apply it; and the optional setpoint rate limit.

ROS tests run the graph on sim time in their own Context and domain (conftest.py), stepped in
lockstep with bounded spin loops.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from auv_plant_sim.plant.sonar import SonarParams
from auv_plant_sim.scenario.model import Scenario, load_scenario
from auv_plant_sim.scenario.files import config_dir
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.graph.graph import Graph
from auv_plant_sim.graph.run import run_scenario
from auv_sonar_servo.sliding_mode import SlidingModeController, SlidingModeParams, control_law
from auv_sonar_servo.standoff import (DEFAULT_MAX_STANDOFF, DEFAULT_MIN_STANDOFF,
                                      check_setpoint, check_setpoint_frame, reference_step)
from scenario_helpers import quiet_scenario

LO, HI = -DEFAULT_MAX_STANDOFF, -DEFAULT_MIN_STANDOFF
UNSAFE = [0.0, 1.0, 1e9, -0.5 * DEFAULT_MIN_STANDOFF, -DEFAULT_MAX_STANDOFF - 1.0, -1e9,
          math.nan, math.inf, -math.inf]


# -- the pure rule ------------------------------------------------------------------------------
@pytest.mark.pure
def test_defaults_lie_inside_the_sonar_interval_with_a_margin():
    sonar = SonarParams()
    shipped = yaml.safe_load((config_dir() / 'plant_sim.yaml').read_text())
    shipped = shipped['/**/plant_sim']['ros__parameters']
    for lo_range, hi_range in ((sonar.min_range, sonar.max_range),
                               (shipped['min_range'], shipped['max_range'])):
        assert lo_range < DEFAULT_MIN_STANDOFF < DEFAULT_MAX_STANDOFF < hi_range
    # the margin at the near end covers the shipped paper step's overshoot plus the noise:
    # the same step ending at the closest allowed stand-off never leaves the sonar interval
    sc = load_scenario('paper_step')
    sc = sc.replace(setpoint_m=-DEFAULT_MIN_STANDOFF,
                    sonar=sc.sonar.replace(target_position=sc.sonar.target_position - 1.0))
    res = simulate(sc)
    assert float(np.max(res.x)) > -0.5                   # it did overshoot to within 0.5 m
    assert np.all(np.isfinite(res.range_measured))      # no +-inf code: always in range
    assert np.min(res.range_measured) > sonar.min_range and int(res.counts['invalid']) == 0
    assert SlidingModeParams().min_standoff == DEFAULT_MIN_STANDOFF
    assert SlidingModeParams().max_standoff == DEFAULT_MAX_STANDOFF


@pytest.mark.pure
@pytest.mark.parametrize('x', UNSAFE)
def test_check_setpoint_refuses_unsafe_values_in_one_line(x):
    with pytest.raises(ValueError) as info:
        check_setpoint(x, DEFAULT_MIN_STANDOFF, DEFAULT_MAX_STANDOFF, 'setpoint_m')
    message = str(info.value)
    assert '\n' not in message and message.startswith('setpoint_m = ')
    assert f'[{LO:g}, {HI:g}] m' in message


@pytest.mark.pure
@pytest.mark.parametrize('x', [LO, HI, -2.0, 0.5 * (LO + HI)])
def test_check_setpoint_accepts_the_closed_interval(x):
    assert check_setpoint(x, DEFAULT_MIN_STANDOFF, DEFAULT_MAX_STANDOFF) == x


@pytest.mark.pure
def test_check_setpoint_batch_needs_every_element_allowed():
    # a sweep over min_standoff: -2.5 is fine for 1 and 2 m, not for 3 m
    check_setpoint(-2.5, np.array([1.0, 2.0]), 45.0)
    with pytest.raises(ValueError, match=r'\[-45, -3\]'):
        check_setpoint(-2.5, np.array([1.0, 3.0]), 45.0)


@pytest.mark.pure
@pytest.mark.parametrize('changes, field', [
    (dict(min_standoff=0.0), 'min_standoff'),
    (dict(min_standoff=-1.0), 'min_standoff'),
    (dict(min_standoff=5.0, max_standoff=4.0), 'max_standoff'),
    (dict(max_standoff=DEFAULT_MIN_STANDOFF), 'max_standoff'),
    (dict(max_standoff=math.inf), 'max_standoff'),
    (dict(setpoint_rate_limit=-0.1), 'setpoint_rate_limit'),
])
def test_standoff_fields_are_validated_against_each_other(changes, field):
    with pytest.raises(ValueError, match=f'^{field}'):
        SlidingModeParams(**changes)


@pytest.mark.pure
def test_frame_must_be_empty_or_the_target_frame():
    assert check_setpoint_frame('') == ''
    assert check_setpoint_frame('sonar_target') == 'sonar_target'
    assert check_setpoint_frame('dock', 'dock') == 'dock'
    for frame in ('odom', 'base_link', 'map', ' '):
        with pytest.raises(ValueError, match="frame_id = .* must be empty or 'sonar_target'"):
            check_setpoint_frame(frame)


# -- the rate limit -----------------------------------------------------------------------------
@pytest.mark.pure
def test_reference_step_ramps_at_the_limit_and_lands_exactly():
    x, sp, v, dt = -5.048, -2.0, 0.3, 0.05
    seen = []
    for _ in range(400):
        x_new, xdot = reference_step(x, sp, v, dt)
        seen.append((float(x_new) - x, float(xdot)))
        x = float(x_new)
    steps, speeds = np.array(seen).T
    assert np.all(steps <= v * dt + 1e-15) and np.all(steps >= 0.0)
    assert x == sp                                       # exactly on the setpoint
    moving = steps > 0
    assert np.all(speeds[moving][:-1] == v) and np.all(speeds[~moving] == 0.0)
    # off: jumps to the setpoint with zero commanded speed
    x_new, xdot = reference_step(-5.048, sp, 0.0, dt)
    assert float(x_new) == sp and float(xdot) == 0.0
    # a zero step (dt = 0): the commanded position stays, at zero commanded speed
    assert reference_step(0.0, 1.0, 0.5, 0.0) == (0.0, 0.0)
    assert reference_step(0.0, -1.0, 0.5, 0.0) == (0.0, 0.0)


@pytest.mark.pure
def test_rate_limit_off_is_the_plain_step_law():
    """setpoint_rate_limit = 0 (the default) leaves the law exactly as before: bit for bit."""
    params = SlidingModeParams()
    ctl = SlidingModeController(params)
    rng = np.random.default_rng(3)
    z = 0.0
    for x, xdot in rng.uniform(-5.0, 0.0, (200, 2)):
        out = ctl.step(float(x), float(xdot), 0.05, x_com=-2.0)
        ref = control_law(params, x, xdot, z, -2.0)
        assert float(out.n) == float(ref.n) and float(out.sigma) == float(ref.sigma)
        z = float(ctl.z)
    assert np.isnan(ctl.x_ref)


@pytest.mark.pure
def test_rate_limit_reduces_the_paper_step_overshoot():
    sc = load_scenario('paper_step')
    step = simulate(sc)
    ramp_sc = sc.replace(controller=sc.controller.replace(setpoint_rate_limit=0.3))
    ramp = simulate(ramp_sc)
    overshoot_step = float(np.max(step.x)) - sc.setpoint_m
    overshoot_ramp = float(np.max(ramp.x)) - sc.setpoint_m
    assert overshoot_ramp < 0.5 * overshoot_step
    assert abs(ramp.x[-1] - step.x[-1]) < 0.02            # the same end point
    # the vehicle cannot arrive before the command does: 3.048 m at 0.3 m/s take 10.16 s
    def arrival(res):
        return float(res.t[np.argmax(np.abs(res.x - sc.setpoint_m) < 0.1)])
    assert arrival(step) < 9.0 < arrival(ramp)


@pytest.mark.pure
def test_rate_limit_keeps_the_longest_approach_inside_the_sonar_range():
    """max_standoff -> min_standoff in one step: the stand-off interval bounds the setpoint,
    not the transient. As a step the vehicle overshoots into the sonar's minimum range
    (invalid returns); ramped at 0.5 m/s it stays clear."""
    sc = load_scenario('paper_step')
    sc = sc.replace(duration_s=180.0, setpoint_m=-DEFAULT_MAX_STANDOFF,
                    sonar=sc.sonar.replace(target_position=DEFAULT_MAX_STANDOFF),
                    events=({'t': 30.0, 'setpoint_m': -DEFAULT_MIN_STANDOFF},),
                    controller=sc.controller.replace(setpoint_rate_limit=np.array([0.0, 0.5])))
    res = simulate(sc, (2,))
    invalid = np.asarray(res.counts['invalid'])
    closest = np.max(res.x, axis=0)
    assert invalid[0] > 0 and closest[0] > -SonarParams().min_range - 0.1
    assert invalid[1] == 0 and closest[1] < -0.5
    np.testing.assert_allclose(res.x[-1], -DEFAULT_MIN_STANDOFF, atol=0.05)


@pytest.mark.pure
def test_rate_limit_batch_matches_single_runs():
    sc = load_scenario('paper_step').replace(duration_s=20.0)
    limits = np.array([0.0, 0.3, 1.0])
    batch = simulate(sc.replace(controller=sc.controller.replace(setpoint_rate_limit=limits)),
                     (3,))
    for i, v in enumerate(limits):
        one = simulate(sc.replace(controller=sc.controller.replace(setpoint_rate_limit=v)), (3,))
        np.testing.assert_allclose(batch.x[:, i], one.x[:, i], atol=1e-12)


# -- scenarios: refused before the run --------------------------------------------------------
@pytest.mark.pure
@pytest.mark.parametrize('x', [0.0, 2.0, -0.5, -100.0])
def test_scenario_setpoint_is_refused(x):
    with pytest.raises(ValueError, match=r'^setpoint_m = .* is not allowed: must be in'):
        Scenario(setpoint_m=x)


@pytest.mark.pure
def test_scenario_event_setpoint_is_refused_before_the_run():
    events = ({'t': 10.0, 'setpoint_m': -3.0}, {'t': 20.0, 'setpoint_m': 0.0})
    with pytest.raises(ValueError, match=r'^events\[1\]\.setpoint_m = 0 is not allowed'):
        Scenario(events=events)


@pytest.mark.pure
def test_scenario_event_narrowing_the_interval_checks_the_setpoint_in_force():
    with pytest.raises(ValueError, match=r'^events\[0\]: the setpoint_m in force = -2 '):
        Scenario(events=({'t': 5.0, 'controller': {'min_standoff': 3.0}},))
    # narrowing and moving the setpoint in the same event is fine, in the core and the graph
    sc = Scenario(events=({'t': 5.0, 'controller': {'min_standoff': 3.0}, 'setpoint_m': -4.0},))
    assert simulate(sc.replace(duration_s=6.0)).setpoint[-1] == -4.0
    with pytest.raises(ValueError, match=r'^events\[0\]\.controller: max_standoff = 0.5'):
        Scenario(events=({'t': 5.0, 'controller': {'max_standoff': 0.5}},))
    with pytest.raises(ValueError, match=r'^events\[0\]\.controller\.gain is not a known'):
        Scenario(events=({'t': 5.0, 'controller': {'gain': 0.5}},))


@pytest.mark.process
def test_cli_run_with_a_refused_event_is_one_line_exit_2_before_starting(tmp_path):
    doc = yaml.safe_load((config_dir() / 'scenarios' / 'paper_step.yaml').read_text())
    doc['scenario']['events'] = [{'t': 30.0, 'setpoint_m': 1e9}]
    path = tmp_path / 'into_target.yaml'
    path.write_text(yaml.safe_dump(doc))
    out = tmp_path / 'out'
    proc = subprocess.run([str(Path(sys.executable).parent / 'auv-servo'), 'run', '--scenario',
                           str(path), '--out', str(out)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith('auv-servo: error: '), proc.stderr
    assert 'events[0].setpoint_m = 1e+09 is not allowed' in lines[0]
    assert not out.exists()                               # nothing started, nothing written


# -- the controller node ----------------------------------------------------------------------
class Logger:
    """Stands in for the controller's logger and keeps the WARN and INFO lines."""

    def __init__(self) -> None:
        self.warnings: list[str] = []
        self.infos: list[str] = []

    def warn(self, text: str, **_: object) -> None:
        self.warnings.append(text)

    warning = warn

    def info(self, text: str, **_: object) -> None:
        self.infos.append(text)

    def debug(self, text: str, **_: object) -> None:
        pass

    error = debug


@pytest.mark.graph
def test_node_parameter_refusals_keep_the_old_setpoint(context):
    graph = Graph(quiet_scenario(), context=context)
    ctl = graph.controller
    try:
        for x in (0.0, 3.0, -0.5, -50.0):
            (r,) = ctl.set_parameters([Parameter('setpoint', value=x)])
            assert not r.successful and r.reason.startswith(f'setpoint = {x:g} is not allowed')
            assert ctl.setpoint == -2.0 and ctl.get_parameter('setpoint').value == -2.0
        # an interval that would strand the setpoint in use is refused, the interval kept
        (r,) = ctl.set_parameters([Parameter('min_standoff', value=3.0)])
        assert not r.successful and r.reason.startswith('setpoint (in use) = -2 ')
        assert ctl.controller.params.min_standoff == DEFAULT_MIN_STANDOFF
        (r,) = ctl.set_parameters([Parameter('max_standoff', value=0.5)])
        assert not r.successful and r.reason.startswith('max_standoff = 0.5 is not allowed')
        # both together, atomically: accepted
        r = ctl.set_parameters_atomically([Parameter('min_standoff', value=3.0),
                                           Parameter('setpoint', value=-4.0)])
        assert r.successful, r.reason
        assert ctl.setpoint == -4.0 and ctl.controller.params.min_standoff == 3.0
        # the graph's event path is the same atomic set
        graph.apply_event({'t': 0.0, 'controller': {'min_standoff': 1.0}, 'setpoint_m': -2.0})
        assert ctl.setpoint == -2.0
        with pytest.raises(ValueError, match='setpoint = 0 is not allowed'):
            graph.apply_event({'t': 0.0, 'setpoint_m': 0.0})
        assert ctl.setpoint == -2.0
    finally:
        graph.close()


@pytest.mark.process
def test_bad_startup_standoff_is_one_line_exit_2():
    exe = Path(sys.executable).parent / 'sliding_mode_controller'
    for override, field in (('setpoint:=0.5', 'setpoint'), ('max_standoff:=0.5', 'max_standoff')):
        proc = subprocess.run([str(exe), '--ros-args', '-p', override], capture_output=True,
                              text=True, timeout=30)
        assert proc.returncode == 2, proc.stderr
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
        assert lines[0].startswith(f'sliding_mode_controller: error: {field} = ')


@pytest.mark.graph
def test_topic_refusals_warn_once_per_burst_count_and_the_loop_still_converges(context):
    sc = quiet_scenario()
    graph = Graph(sc, context=context)
    ctl, plant = graph.controller, graph.plant
    log = Logger()
    ctl.get_logger = lambda: log
    tester = rclpy.create_node('setpoint_tester', context=context)
    graph.executor.add_node(tester)
    pub = tester.create_publisher(PointStamped, '/setpoint',
                                  QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    graph.spin_until(lambda: pub.get_subscription_count() >= 1, 'the /setpoint subscription')

    def send(x: float, frame: str = '') -> None:
        # every message sent here either is refused or changes the setpoint
        msg = PointStamped()
        msg.header.frame_id = frame
        msg.point.x = x
        before = (ctl.setpoints_refused, ctl.setpoint)
        pub.publish(msg)
        graph.spin_until(lambda: (ctl.setpoints_refused, ctl.setpoint) != before,
                         f'/setpoint {x} handled')

    try:
        plant.publish_clock_now()
        for _ in range(int(5.0 * sc.plant_rate_hz)):
            graph.step_sim()
        # what the start-up logged (the failsafe while the first estimate is confirmed, the
        # saturated first commands) is not what this test counts
        log.warnings.clear()
        log.infos.clear()
        burst = [(1e9, ''), (0.0, ''), (2.0, 'sonar_target'), (-46.0, ''), (-3.0, 'odom')]
        for x, frame in burst:
            send(x, frame)
            assert ctl.setpoint == -2.0                  # the previous setpoint kept
        assert ctl.setpoints_refused == len(burst)
        assert len(log.warnings) == 1 and '/setpoint x = 1e+09 is not allowed' in log.warnings[0]
        status = ctl.diagnostic_status()
        values = {kv.key: kv.value for kv in status.values}
        assert values['setpoints_refused'] == str(len(burst))
        assert status.level == DiagnosticStatus.WARN and "frame_id = 'odom'" in status.message
        # a sane setpoint ends the burst; a new refusal warns again
        send(-3.0, 'sonar_target')
        assert ctl.setpoint == -3.0 and len(log.infos) == 1 and '5 refused' in log.infos[0]
        send(0.0)
        assert len(log.warnings) == 2 and ctl.setpoints_refused == len(burst) + 1
        send(-2.5)
        for _ in range(int(30.0 * sc.plant_rate_hz)):
            graph.step_sim()
        x = plant.position - plant.sonar.params.target_position
        assert abs(x + 2.5) < 0.05 and ctl.failsafe_reason is None
        assert ctl.diagnostic_status().level == DiagnosticStatus.OK
    finally:
        tester.destroy_node()
        graph.close()


@pytest.mark.graph
def test_rate_limit_graph_matches_core(context):
    sc = quiet_scenario(duration_s=20.0, events=({'t': 12.0, 'setpoint_m': -4.0},))
    sc = sc.replace(controller=sc.controller.replace(setpoint_rate_limit=0.3))
    graph = run_scenario(sc, context=context)
    core = simulate(sc)
    assert np.max(np.abs(graph.x - core.x)) < 1e-5
    assert float(np.max(core.x)) - sc.setpoint_m < 0.2      # ramp: small overshoot
