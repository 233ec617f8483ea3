"""The controller's two command interfaces: a propeller speed on ``thruster/command`` and the
surge force on ``thruster/wrench`` (for thruster-allocation stacks); the plant takes either."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter

import auv_plant_sim.graph.graph as graph_module
import auv_plant_sim.plant.node as plant_node
from auv_plant_sim.graph.run import run_scenario
from auv_plant_sim.plant.dynamics import SurgeParams, bollard_thrust, propeller_speed_for_force
from auv_plant_sim.scenario.model import load_scenario
from auv_sonar_servo.command_interface import surge_force


@pytest.mark.pure
def test_force_inverts_to_the_propeller_speed_of_that_thrust():
    params = SurgeParams(mass=180.0, beta=2.5e-5)
    n = np.random.default_rng(3).uniform(-400.0, 400.0, 1000)
    n[:3] = (0.0, 1e-9, -1e-9)
    force = np.array([surge_force(v, 2.5e-5, 180.0) for v in n])
    assert np.allclose(force, 180.0 * bollard_thrust(n, 2.5e-5), rtol=1e-15, atol=0.0)
    back = propeller_speed_for_force(force, params)
    assert np.allclose(back, n, rtol=1e-13, atol=1e-15)
    assert np.array_equal(np.sign(back), np.sign(n))


def _paper_step(context, monkeypatch, interface: str | None):
    calls = []
    if interface is not None:
        def overrides(scenario, **kw):
            out = graph_module_node_overrides(scenario, **kw)
            out['sliding_mode_controller'] += [
                Parameter('command_interface', value=interface),
                Parameter('mass_hat', value=float(scenario.plant.mass))]
            return out
        monkeypatch.setattr(graph_module, 'node_overrides', overrides)

        def counted(force, params):
            calls.append(force)
            return propeller_speed_for_force(force, params)
        monkeypatch.setattr(plant_node, 'propeller_speed_for_force', counted)
    sc = load_scenario('paper_step').replace(duration_s=12.0)
    return run_scenario(sc, context=context), calls


graph_module_node_overrides = graph_module.node_overrides


@pytest.mark.graph
def test_paper_step_same_trajectory_through_either_interface(context, monkeypatch):
    speed, no_calls = _paper_step(context, monkeypatch, None)
    wrench, calls = _paper_step(context, monkeypatch, 'wrench')
    assert not no_calls
    # every control tick's command reached the plant as a force (12 s at 20 Hz, the first
    # tick at 0.05 s)
    assert len(calls) == 12 * 20 - 1
    assert any(abs(f) > 1.0 for f in calls)
    assert speed.x.shape == wrench.x.shape
    assert np.max(np.abs(speed.x - wrench.x)) < 1e-9
    assert np.max(np.abs(speed.n - wrench.n)) < 1e-9
    # and the step was a real one: the vehicle moved metres to its setpoint
    assert np.ptp(speed.x) > 1.0
