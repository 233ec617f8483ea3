"""The node executables as users start them: --help, bad start-up parameters, integer doubles."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode

BIN = Path(sys.executable).parent
EXECUTABLES = ['plant_sim', 'range_estimator', 'sliding_mode_controller']


@pytest.mark.process
@pytest.mark.parametrize('exe', EXECUTABLES)
def test_help_lists_every_parameter_with_units(exe):
    proc = subprocess.run([str(BIN / exe), '--help'], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f'usage: {exe}')
    module = {'plant_sim': 'auv_plant_sim.plant.node',
              'range_estimator': 'auv_sonar_servo.range_estimator_node',
              'sliding_mode_controller': 'auv_sonar_servo.sliding_mode_controller_node'}[exe]
    params = __import__(module, fromlist=['PARAMS']).PARAMS
    for spec in params:
        assert f'  {spec.name} (' in proc.stdout
    assert '[' in proc.stdout and 'read-only' in proc.stdout
    # plain text: the docstring's reST markup is not shown raw
    for markup in ('``', ':func:', ':mod:', ':class:', ':data:', ':meth:', '`'):
        assert markup not in proc.stdout, markup


@pytest.mark.process
@pytest.mark.parametrize('exe', ['range_estimator', 'auv-servo'])
def test_help_into_a_closed_pipe_ends_quietly(exe):
    """`exe --help | head -1`: the reader is gone before the help is written; the command
    ends without a traceback, as one killed by SIGPIPE would (128 + 13; argparse's help of
    auv-servo exits 0 before its buffered text is flushed, and the flush is dropped)."""
    r, w = os.pipe()
    os.close(r)                          # every write to w fails with EPIPE
    try:
        proc = subprocess.run([str(BIN / exe), '--help'], stdout=w, stderr=subprocess.PIPE,
                              text=True, timeout=30)
    finally:
        os.close(w)
    assert proc.stderr == '', proc.stderr
    assert proc.returncode == (141 if exe == 'range_estimator' else 0), proc.returncode


@pytest.mark.process
@pytest.mark.parametrize('exe, override, field', [
    ('plant_sim', 'tau:=-1.0', 'tau'),
    ('plant_sim', 'tau:=abc', 'tau'),
    ('range_estimator', 'measurement_noise:=0.0', 'measurement_noise'),
    ('sliding_mode_controller', 'boundary_layer:=sign', 'boundary_layer'),
    ('sliding_mode_controller', 'phi:=-0.5', 'phi'),
])
def test_bad_startup_parameter_is_one_line_and_exit_2(exe, override, field):
    proc = subprocess.run([str(BIN / exe), '--ros-args', '-p', override],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
    assert lines[0].startswith(f'{exe}: error:') and field in lines[0]


@pytest.mark.graph
def test_integer_override_for_a_double_is_taken_as_double():
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = SlidingModeControllerNode(context=ctx, parameter_overrides=[
            Parameter('eta', value=2), Parameter('lambda1', value=3)])
        assert node.get_parameter('eta').value == 2.0
        assert isinstance(node.get_parameter('eta').value, float)
        assert float(node.controller.params.lambda1) == 3.0
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
