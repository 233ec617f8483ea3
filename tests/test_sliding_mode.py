"""Tests of the sliding-mode controller core :mod:`auv_sonar_servo.sliding_mode`.

Checked: the boundary layer compares ``sigma/phi`` with 1; the corrected control law gives
``dsigma/dt = -eta sat(sigma/phi)`` with exact model estimates; the anti-windup clamp and the
integrator freeze; the steady offset without integral action against the analytic value;
convergence with integral action under current mismatch; validation; batching.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from auv_plant_sim.plant.dynamics import SurgeParams, initial_state, surge_step
from auv_plant_sim.plant.sonar import SonarParams
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim.engine import simulate
from auv_sonar_servo.sliding_mode import (
    SlidingModeController, SlidingModeParams, boundary_layer, control_law, integrate_error,
    sat, sliding_surface)

pytestmark = pytest.mark.pure

FT = 0.3048
CURRENT = -4.0 * FT


def test_sat_compares_with_one_not_phi():
    np.testing.assert_array_equal(sat([-3.0, -1.0, -0.25, 0.0, 0.5, 1.0, 7.0]),
                                  [-1.0, -1.0, -0.25, 0.0, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(boundary_layer([-2.0, 0.3], 'tanh'), np.tanh([-2.0, 0.3]))
    with pytest.raises(ValueError, match="boundary_layer = 'sign' is not allowed"):
        boundary_layer(0.0, 'sign')
    # Inside the controller: sigma = 5 with phi = 20 is a quarter of the layer, so the
    # switching term is eta/4 (a sat that clipped sigma to +-phi would give 5 eta).
    p = SlidingModeParams(phi=20.0, eta=2.0, lambda2=0.0)
    out = control_law(p, x=0.0, xdot=5.0, z=0.0)        # x~ = 0, x~dot = 5
    assert float(out.sigma) == 5.0
    assert math.isclose(float(out.switching), 2.0 * 0.25)
    out = control_law(p, x=0.0, xdot=30.0, z=0.0)
    assert math.isclose(float(out.switching), 2.0)     # saturated at eta, not eta sigma/phi


def test_sliding_surface_terms():
    s = sliding_surface(x_err=2.0, xdot_err=-1.0, z=0.5, lambda1=3.0, lambda2=4.0)
    assert float(s) == -1.0 + 6.0 + 2.0
    out = control_law(SlidingModeParams(lambda1=3.0, lambda2=4.0), x=2.5, xdot=-1.0, z=0.5,
                      x_com=0.5)
    assert float(out.sigma) == 7.0
    assert float(out.lambda1_x_err) == 6.0 and float(out.lambda2_z) == 2.0
    assert float(out.x_err) == 2.0 and float(out.xdot_err) == -1.0


def _surface_trajectories(current_hat, dt=1e-3, steps=15000, eta=0.5, phi=0.3):
    """Perfect-state loops (one per ``current_hat``), controller at every plant step.

    Returns sigma and the switching term, shape (steps, len(current_hat)).
    """
    current_hat = np.asarray(current_hat, dtype=float)
    batch = current_hat.shape
    plant = SurgeParams(current=CURRENT, tau=0.0, max_propeller_speed=math.inf)
    ctl = SlidingModeController(SlidingModeParams(
        eta=eta, phi=phi, lambda1=1.0, lambda2=1.0, alpha_hat=plant.alpha,
        beta_hat=plant.beta, current_hat=current_hat, z_limit=1e6,
        max_propeller_speed=math.inf), batch_shape=batch)
    state = initial_state(batch)
    sigma, switching = np.empty((steps,) + batch), np.empty((steps,) + batch)
    for k in range(steps):
        out = ctl.step(state[..., 0], state[..., 1] + CURRENT, dt, x_com=3.0)
        sigma[k], switching[k] = out.sigma, out.switching
        state = surge_step(state, out.n, plant, dt)
    return sigma, switching


def test_exact_model_gives_reaching_law():
    """With alpha_hat = alpha, beta_hat = beta, current_hat = current: dsigma/dt = -eta sat."""
    eta, phi, dt = 0.5, 0.3, 1e-3
    # Column 0: exact current estimate; column 1: the paper's wrong estimate (-1 ft/s).
    sigmas, switchings = _surface_trajectories([CURRENT, -1.0 * FT], dt=dt, eta=eta, phi=phi)
    sigma, switching = sigmas[:, 0], switchings[:, 0]
    np.testing.assert_allclose(switching, eta * sat(sigma / phi))
    dsigma = np.diff(sigma) / dt
    assert np.max(np.abs(dsigma + switching[:-1])) < 0.02 * eta
    # The trajectory covers both the reaching phase (|sigma| > phi) and the layer.
    assert np.abs(sigma[0]) > 10 * phi and np.abs(sigma[-1]) < 1e-4
    # Reaching phase: sigma ramps at exactly eta towards the layer.
    outside = np.abs(sigma[:-1]) > 1.5 * phi
    assert outside.sum() > 1000
    np.testing.assert_allclose(dsigma[outside], eta * -np.sign(sigma[:-1][outside]),
                               atol=0.01 * eta)
    # With a wrong current estimate the law does not hold (the check can fail).
    sigma_bad, switching_bad = sigmas[:, 1], switchings[:, 1]
    assert np.max(np.abs(np.diff(sigma_bad) / dt + switching_bad[:-1])) > 0.3 * eta


@settings(derandomize=True, max_examples=200, deadline=None)
@given(z=st.floats(-1e3, 1e3), x_err=st.floats(-1e3, 1e3), dt=st.floats(0.0, 10.0),
       z_limit=st.floats(1e-3, 1e3), frozen=st.booleans())
def test_integrate_error_clamps_and_freezes(z, x_err, dt, z_limit, frozen):
    z0 = float(np.clip(z, -z_limit, z_limit))
    z1 = float(integrate_error(z0, x_err, dt, z_limit, frozen))
    if frozen:
        assert z1 == z0
    else:
        assert abs(z1) <= z_limit
        assert z1 == pytest.approx(float(np.clip(z0 + dt * x_err, -z_limit, z_limit)))


def test_anti_windup_clamp_holds_along_closed_loop():
    """A 30 m step with a strong current: |z| <= z_limit at every sample."""
    z_limit = 0.4
    sc = Scenario(estimator=None, duration_s=60.0, setpoint_m=-10.0,   # 30.048 m in odom
                  sonar=SonarParams(target_position=40.048),
                  controller=SlidingModeParams(z_limit=z_limit))
    res = simulate(sc)
    assert np.max(np.abs(res.z)) <= z_limit
    assert np.max(np.abs(res.z)) == z_limit           # the clamp was active
    np.testing.assert_allclose(res.lambda2_z, sc.controller.lambda2 * res.z)


def test_integrator_frozen_while_output_saturates():
    params = SlidingModeParams(max_propeller_speed=30.0, z_limit=100.0)
    ctl = SlidingModeController(params)
    plant = SurgeParams(current=0.0, max_propeller_speed=30.0)
    state = initial_state()
    saturated = changed = 0
    for _ in range(3000):
        z_before = float(ctl.z)
        out = ctl.step(state[0], state[1], 0.05, x_com=20.0)
        assert abs(float(out.n)) <= 30.0
        assert bool(out.saturated) == (abs(float(out.n_unlimited)) > 30.0)
        if out.saturated:
            assert float(ctl.z) == z_before
            saturated += 1
        elif float(ctl.z) != z_before:
            changed += 1
        state = surge_step(state, out.n, plant, 0.05)
    assert saturated > 50 and changed > 50


def test_lowering_z_limit_live_reclamps():
    ctl = SlidingModeController(SlidingModeParams(z_limit=10.0, max_propeller_speed=math.inf))
    for _ in range(100):
        ctl.step(5.0, 0.0, 0.1)
    assert float(ctl.z) == 10.0
    ctl.params = ctl.params.replace(z_limit=1.0)
    out = ctl.step(5.0, 0.0, 0.1)
    assert float(out.z) == 1.0 and float(ctl.z) == 1.0


def _steady_offset(plant, ctl):
    """Analytic steady error of the loop without integral action (inside the layer).

    At rest (x~dot = 0, u = -current, u_hat = -current_hat) the surface derivative
    -eta sat(sigma/phi) - delta_f must vanish, with delta_f = alpha u|u| - alpha_hat u_hat|u_hat|:
    lambda1 x~ = sigma = -phi delta_f / eta.
    """
    u, u_hat = -plant.current, -ctl.current_hat
    delta_f = plant.alpha * u * abs(u) - ctl.alpha_hat * u_hat * abs(u_hat)
    assert abs(delta_f) < ctl.eta          # inside the boundary layer
    return -ctl.phi * delta_f / (ctl.eta * ctl.lambda1)


@pytest.mark.parametrize('tau', [0.0, 0.2])
def test_no_integral_action_leaves_analytic_offset(tau):
    sc = Scenario(estimator=None, duration_s=120.0, plant=SurgeParams(tau=tau),
                  controller=SlidingModeParams(lambda2=0.0))
    res = simulate(sc)
    err = res.x - res.setpoint
    expected = _steady_offset(sc.plant, sc.controller)
    assert expected < -0.2                  # the current pushes the vehicle back
    np.testing.assert_allclose(err[-500:], expected, atol=1e-6)
    np.testing.assert_allclose(res.lambda2_z[-1], 0.0)


@pytest.mark.parametrize('tau', [0.0, 0.2])
def test_integral_action_converges_under_current_mismatch(tau):
    sc = Scenario(estimator=None, duration_s=60.0, plant=SurgeParams(tau=tau),
                  controller=SlidingModeParams(lambda2=1.0))
    res = simulate(sc)
    err = res.x - res.setpoint
    assert abs(err[0]) > 3.0                       # the paper's 10 ft step
    assert np.max(np.abs(err[-500:])) < 1e-3       # last 5 s on the setpoint
    assert np.max(np.abs(res.xdot[-500:])) < 1e-3
    # The integral took over the current mismatch: lambda2 z = sigma at rest = -phi delta_f/eta.
    c = sc.controller
    expected_z = _steady_offset(sc.plant, c) * c.lambda1 / c.lambda2
    assert float(res.z[-1]) == pytest.approx(expected_z, abs=1e-4)


@pytest.mark.parametrize('field, value, prefix', [
    ('phi', 0.0, 'phi = 0.0 is not allowed: must be > 0.0'),
    ('phi', -1.0, 'phi = -1.0 is not allowed: must be > 0.0'),
    ('eta', -0.1, 'eta = -0.1 is not allowed: must be >= 0.0'),
    ('lambda1', 0.0, 'lambda1 = 0.0 is not allowed: must be > 0.0'),
    ('lambda2', -1.0, 'lambda2 = -1.0 is not allowed: must be >= 0.0'),
    ('z_limit', 0.0, 'z_limit = 0.0 is not allowed: must be > 0.0'),
    ('alpha_hat', float('nan'), 'alpha_hat = nan is not allowed: must be a finite number'),
    ('beta_hat', 0.0, 'beta_hat = 0.0 is not allowed'),
    ('current_hat', float('nan'), 'current_hat = nan is not allowed'),
    ('phi', float('nan'), 'phi = nan is not allowed'),
    ('max_propeller_speed', -5.0, 'max_propeller_speed = -5.0 is not allowed'),
    ('boundary_layer', 'sign', "boundary_layer = 'sign' is not allowed"),
])
def test_validation_names_field_value_and_range(field, value, prefix):
    with pytest.raises(ValueError) as info:
        SlidingModeParams(**{field: value})
    assert str(info.value).startswith(prefix), str(info.value)


def test_validation_of_arrays_and_dt():
    with pytest.raises(ValueError, match=r'^phi\[1\] = 0.0 is not allowed'):
        SlidingModeParams(phi=[1.0, 0.0])
    with pytest.raises(ValueError, match=r'^dt = -0.1 is not allowed'):
        SlidingModeController(SlidingModeParams()).step(0.0, 0.0, -0.1)


def test_batch_equals_scalar():
    rng = np.random.default_rng(42)
    n = 6
    current_hat = np.linspace(-1.5, 0.5, n)
    phi = np.linspace(0.1, 2.0, n)
    params = SlidingModeParams(current_hat=current_hat, phi=phi, max_propeller_speed=60.0,
                               z_limit=0.7, boundary_layer='tanh')
    batch = SlidingModeController(params, batch_shape=(n,))
    singles = [SlidingModeController(params.replace(current_hat=current_hat[i], phi=phi[i]))
               for i in range(n)]
    for _ in range(200):
        x, xdot = rng.normal(0, 3, n), rng.normal(0, 1, n)
        out = batch.step(x, xdot, 0.05, x_com=1.0)
        for i, ctl in enumerate(singles):
            o = ctl.step(x[i], xdot[i], 0.05, x_com=1.0)
            for name in out._fields:
                np.testing.assert_allclose(getattr(out, name)[i], getattr(o, name),
                                           rtol=1e-15, atol=0, err_msg=name)
    assert np.any(out.saturated) or np.any(np.abs(batch.z) == 0.7)


def test_closed_loop_batch_equals_scalar():
    """Perfect-state closed loop: every batch member equals the scalar run."""
    sc = Scenario(estimator=None, duration_s=20.0, plant=SurgeParams(tau=0.2))
    single = simulate(sc)
    batch = simulate(sc, batch_shape=(4,))
    for name in ('x', 'xdot', 'n', 'thrust', 'sigma', 'z'):
        np.testing.assert_allclose(getattr(batch, name),
                                   np.repeat(getattr(single, name)[:, None], 4, axis=1),
                                   rtol=1e-14, atol=1e-14, err_msg=name)
