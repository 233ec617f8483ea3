"""Tests of the surge-dynamics core :mod:`auv_plant_sim.plant.dynamics`.

The fixed-step integrator (RK4 on ``x, u`` with the exact zero-order-hold thrust lag) is
checked against an adaptive high-order reference solver, against the paper's identified
steady speed, and for stability, batching, clipping and parameter validation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from auv_plant_sim.plant.dynamics import (ALPHA_SI, BETA_SI, SurgeParams, bollard_thrust,
                                          clip_propeller_speed, ground_speed, initial_state,
                                          surge_derivatives, surge_step, thrust_newtons)

pytestmark = pytest.mark.pure

FT = 0.3048
RPM = 2.0 * math.pi / 60.0
N_330 = 330.0 * RPM          # the paper's identification run, rad/s
CURRENT = -4.0 * FT          # the paper's ocean current, m/s


def _run(state, n, params, dt, steps, substeps=1):
    """Step ``steps`` times with ``n`` held; return the (steps + 1, ..., 3) history."""
    out = [np.asarray(state, dtype=float)]
    for _ in range(steps):
        out.append(surge_step(out[-1], n, params, dt, substeps))
    return np.stack(out)


def _reference(params, n, t_eval, lagged):
    """Adaptive DOP853 solution of the same ODE at ``t_eval`` (columns x, u[, f_c])."""
    f_cmd = float(bollard_thrust(n, params.beta))
    if lagged:
        def rhs(_t, y):
            return surge_derivatives(y, n, params)
        y0 = [0.0, 0.0, 0.0]
    else:
        def rhs(_t, y):
            return [y[1] + params.current, -params.alpha * y[1] * abs(y[1]) + f_cmd]
        y0 = [0.0, 0.0]
    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), y0, method='DOP853', t_eval=t_eval,
                    rtol=1e-12, atol=1e-12)
    assert sol.success, sol.message
    return sol.y.T


@pytest.mark.parametrize('tau', [0.0, 0.5])
def test_step_response_matches_adaptive_reference(tau):
    """Paper's open-loop step (330 rpm held, -4 ft/s current, 60 s, dt = 0.01) to 1e-6."""
    params = SurgeParams(current=CURRENT, tau=tau)
    dt, steps = 0.01, 6000
    hist = _run(initial_state(), N_330, params, dt, steps)
    t = np.arange(steps + 1) * dt
    ref = _reference(params, N_330, t, lagged=tau > 0.0)
    np.testing.assert_allclose(hist[:, 0], ref[:, 0], rtol=0, atol=1e-6)   # x [m]
    np.testing.assert_allclose(hist[:, 1], ref[:, 1], rtol=0, atol=1e-6)   # u [m/s]
    if tau > 0.0:
        np.testing.assert_allclose(hist[:, 2], ref[:, 2], rtol=0, atol=1e-6)  # f_c [m/s^2]
    else:
        # Without lag f_c is not a state: it reports the instantaneous thrust.
        np.testing.assert_allclose(hist[1:, 2], bollard_thrust(N_330, params.beta), rtol=1e-15)
    # The response is not trivial: the vehicle moves against the current and stems it.
    assert hist[-1, 1] > 0.4 and hist[-1, 0] < -30.0


def test_steady_speed_is_paper_identification():
    """u0/n0 = sqrt(beta/alpha) = 0.004545 ft/s/rpm, i.e. 1.5 ft/s at 330 rpm."""
    assert math.isclose(math.sqrt(BETA_SI / ALPHA_SI) / FT * RPM, 0.004545, rel_tol=1e-3)
    params = SurgeParams(current=0.0, tau=0.2)
    hist = _run(initial_state(), N_330, params, 0.05, 4000)   # 200 s
    u_ft = hist[-1, 1] / FT
    assert abs(u_ft - 1.5) < 1e-3
    # It is a steady state: the last 10 s do not move u any more.
    assert np.ptp(hist[-200:, 1]) < 1e-9
    # Ground speed adds the current.
    p2 = params.replace(current=CURRENT)
    assert math.isclose(float(ground_speed(hist[-1], p2)), hist[-1, 1] + CURRENT)


def test_exact_lag_stable_when_dt_much_larger_than_tau():
    """dt = 10 tau: the exact ZOH lag converges monotonically where forward Euler diverges."""
    tau, dt = 0.05, 0.5
    params = SurgeParams(current=0.0, tau=tau)
    f_cmd = float(bollard_thrust(N_330, params.beta))
    hist = _run(initial_state(), N_330, params, dt, 40)
    f_c = hist[:, 2]
    # One step is the exact solution of the linear lag under a held command.
    assert math.isclose(f_c[1], f_cmd * (1.0 - math.exp(-dt / tau)), rel_tol=1e-14)
    assert np.all(np.diff(f_c) >= 0.0) and np.all(f_c <= f_cmd * (1 + 1e-15))
    np.testing.assert_allclose(f_c[-1], f_cmd, rtol=1e-12)
    assert np.all(np.isfinite(hist))
    # Forward Euler f += dt/tau (f_cmd - f) multiplies the error by (1 - dt/tau) = -9.
    f_euler = 0.0
    for _ in range(40):
        f_euler += dt / tau * (f_cmd - f_euler)
    assert abs(f_euler - f_cmd) > 1e30 * f_cmd


def test_substeps_converge_to_the_same_solution():
    """More RK4 sub-steps change the 60 s response by less than the step-size error bound."""
    params = SurgeParams(current=CURRENT, tau=0.5)
    a = _run(initial_state(), N_330, params, 0.1, 600)[-1]
    b = _run(initial_state(), N_330, params, 0.1, 600, substeps=10)[-1]
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_batch_of_currents_equals_scalar_runs():
    """SurgeParams(current=array) steps N vehicles exactly as N scalar runs."""
    currents = np.array([-1.2, -0.5, 0.0, 0.3, 1.0])
    n = np.array([10.0, -20.0, 34.5, 0.0, 400.0])
    batch = _run(initial_state((5,), x0=np.arange(5.0)), n, SurgeParams(current=currents, tau=0.3),
                 0.01, 500)
    for i, c in enumerate(currents):
        single = _run(initial_state(x0=float(i)), n[i], SurgeParams(current=c, tau=0.3), 0.01, 500)
        np.testing.assert_allclose(batch[:, i], single, rtol=1e-15, atol=1e-15)


def test_batch_with_mixed_lag_equals_scalar_runs():
    """Per-scenario tau including 0 (no lag) inside one batch."""
    taus = np.array([0.0, 0.2, 1.0])
    batch = _run(initial_state((3,)), N_330, SurgeParams(tau=taus), 0.02, 300)
    for i, tau in enumerate(taus):
        single = _run(initial_state(), N_330, SurgeParams(tau=tau), 0.02, 300)
        np.testing.assert_allclose(batch[:, i], single, rtol=1e-15, atol=1e-15)
    # Lag matters: the three trajectories differ.
    assert abs(batch[50, 0, 1] - batch[50, 2, 1]) > 1e-2


def test_step_does_not_modify_input():
    state = initial_state(x0=1.0, u0=0.5)
    before = state.copy()
    surge_step(state, 20.0, SurgeParams(tau=0.5), 0.1)
    np.testing.assert_array_equal(state, before)


@pytest.mark.parametrize('n_cmd', [1000.0, -1000.0])
def test_propeller_limit_clips(n_cmd):
    params = SurgeParams(tau=0.0, max_propeller_speed=50.0)
    limit = math.copysign(50.0, n_cmd)
    assert float(clip_propeller_speed(n_cmd, params)) == limit
    a = surge_step(initial_state(), n_cmd, params, 0.1)
    b = surge_step(initial_state(), limit, params, 0.1)
    np.testing.assert_array_equal(a, b)
    assert math.isclose(a[2], limit * abs(limit) * params.beta, rel_tol=1e-15)
    assert math.isclose(float(thrust_newtons(a, params)), a[2] * 215.0, rel_tol=1e-15)
    # Without a limit the large command gets through.
    c = surge_step(initial_state(), n_cmd, params.replace(max_propeller_speed=math.inf), 0.1)
    assert abs(c[2]) > 100 * abs(a[2])


@pytest.mark.parametrize('field, value, expect', [
    ('alpha', 0.0, 'must be > 0.0'),
    ('alpha', -1.0, 'must be > 0.0'),
    ('alpha', float('nan'), 'must be a finite number'),
    ('beta', 0.0, 'must be > 0.0'),
    ('tau', -0.1, 'must be >= 0.0'),
    ('tau', float('inf'), 'must be a finite number'),
    ('current', float('nan'), 'must be a finite number'),
    ('max_propeller_speed', 0.0, 'must be > 0.0'),
    ('mass', -215.0, 'must be > 0.0'),
])
def test_validation_names_field_value_and_range(field, value, expect):
    with pytest.raises(ValueError) as info:
        SurgeParams(**{field: value})
    msg = str(info.value)
    assert msg.startswith(f'{field} = {value}'), msg
    assert expect in msg, msg


def test_validation_of_array_names_element():
    with pytest.raises(ValueError, match=r'^current\[2\] = nan is not allowed'):
        SurgeParams(current=[0.0, -1.0, float('nan')])
    with pytest.raises(ValueError, match=r'^tau\[0\] = -1.0 is not allowed: must be >= 0.0'):
        SurgeParams(tau=np.array([-1.0, 0.5]))
    # replace() validates again.
    with pytest.raises(ValueError, match=r'^alpha = 0.0'):
        SurgeParams().replace(alpha=0.0)


def test_params_arrays_are_read_only_and_inf_limit_allowed():
    p = SurgeParams(current=[0.0, 1.0], max_propeller_speed=math.inf)
    assert p.max_propeller_speed == math.inf
    with pytest.raises(ValueError):
        p.current[0] = 5.0


@pytest.mark.parametrize('dt', [0.0, -0.01, float('nan'), float('inf')])
def test_bad_time_step_raises(dt):
    with pytest.raises(ValueError, match=r'^dt = '):
        surge_step(initial_state(), 10.0, SurgeParams(), dt)
