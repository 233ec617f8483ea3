"""Each per-element rule is one text: on Python floats (a node's path), on a numpy batch (a
batch simulation) and compiled with numba (the compiled closed loop, ``jit_rule``) it gives
the same outputs bit for bit on the same seeded random inputs.

The rules: the sliding-mode law and its integrator (``sliding_mode.law_step``), the Kalman
filter's update and covariance bound (``range_estimator.filter_update``,
``bound_covariance``), the plant's command timeout and RK4 sub-step count
(``dynamics.command_stale``, ``substeps_for_speed``, ``speed_floor``). Each is evaluated as
the module's function (ops chosen per call), as its float and array specialisations (what a
node and a batch run) and as the compiled loop's compiled function.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_plant_sim.plant import dynamics
from auv_plant_sim.sim import compiled
from auv_sonar_servo import range_estimator, sliding_mode
from auv_sonar_servo.range_estimator import (ACCEPTED, INITIALIZED, INVALID, REACQUIRED,
                                             REJECTED)

pytestmark = pytest.mark.pure

N = 400


def _bits(v):
    """Values as an array, NaN payloads made one (NaN compared as NaN) and -0.0 kept apart
    from 0.0 (compared by sign bit)."""
    a = np.asarray(v)
    if a.dtype.kind == 'f':
        return np.where(np.isnan(a), np.nan, a), np.signbit(a)
    return a, None


def _assert_same(a, b, what):
    (va, sa), (vb, sb) = _bits(a), _bits(b)
    assert va.shape == vb.shape, what
    assert np.array_equal(va, vb, equal_nan=True), f'{what}: {va} != {vb}'
    if sa is not None and sb is not None:
        assert np.array_equal(sa, sb), f'{what}: sign of zero differs'


def _per_element(rule, columns):
    """``rule`` on Python scalars, element by element: a list of output tuples."""
    return [rule(*(c[i] for c in columns)) for i in range(len(columns[0]))]


def _law_inputs(rng):
    """Integrals beyond the clamp, errors inside and far outside the boundary layer, commands
    in and beyond the propeller limit (a tuple of per-element Python values)."""
    u = rng.uniform
    cols = [u(-3.0, 3.0, N), u(-6.0, 2.0, N), u(-2.0, 2.0, N), u(0.0, 0.1, N),
            u(-4.0, -1.0, N), u(-0.5, 0.5, N), u(-0.1, 0.1, N),
            u(0.2, 3.0, N), u(0.0, 2.0, N), u(0.0, 1.0, N), u(0.05, 1.0, N)]
    return [[float(v) for v in c] for c in cols], [
        u(0.1, 0.3, N), u(2e-5, 6e-5, N), u(-0.6, 0.0, N), u(60.0, 400.0, N), u(0.2, 2.0, N)]


@pytest.mark.parametrize('tanh_layer', [False, True])
def test_law_step_one_text(tanh_layer):
    rng = np.random.default_rng(11)
    (z, x, xdot, dt, x_com, xdot_com, xddot_com, l1, l2, eta, phi), tail = _law_inputs(rng)
    ahat, bhat, chat, nmax, zlim = ([float(v) for v in c] for c in tail)
    flag = [tanh_layer] * N
    cols = [z, x, xdot, dt, x_com, xdot_com, xddot_com, l1, l2, eta, phi, flag, ahat, bhat,
            chat, nmax, zlim]
    variants = {'floats (specialised)': _per_element(sliding_mode._SCALAR.law_step, cols),
                'floats (module)': _per_element(sliding_mode.law_step, cols)}
    if not tanh_layer:
        # numba's tanh is the C library's, numpy's may round its last bit otherwise (the
        # compiled loop agrees to 1e-9 m there, tests/test_fused.py): sat is compared exactly
        variants['numba'] = _per_element(compiled.law_step, cols)
    arrays = [np.array(c) for c in cols]
    arrays[11] = tanh_layer
    batch = {'array (specialised)': sliding_mode._ARRAY.law_step(*arrays),
             'array (module)': sliding_mode.law_step(*arrays)}
    reference = batch['array (specialised)']
    names = ('n', 'n_unlimited', 'saturated', 'sigma', 'lambda1_x_err', 'lambda2_z', 'z',
             'switching', 'x_err', 'xdot_err', 'z_next')
    for variant, outs in variants.items():
        for k, name in enumerate(names):
            _assert_same([o[k] for o in outs], reference[k], f'{variant} {name}')
    for variant, outs in batch.items():
        for k, name in enumerate(names):
            _assert_same(outs[k], reference[k], f'{variant} {name}')
    # the inputs reach both sides of the limit, the clamp and the boundary layer
    saturated = np.asarray(reference[2])
    assert 0 < saturated.sum() < N
    assert np.any(np.abs(np.array(z)) > np.array(zlim))
    assert np.any(np.abs(np.asarray(reference[3]) / np.array(phi)) > 1.0)
    assert np.array_equal(reference[10][saturated], np.asarray(reference[6])[saturated])


def _covariances(rng, n):
    """Random symmetric positive definite 3 x 3 covariances, diagonals from 1e-3 to ~200."""
    a = rng.normal(size=(n, 3, 3)) * rng.uniform(0.03, 8.0, size=(n, 1, 1))
    return a @ np.swapaxes(a, -1, -2) + 1e-3 * np.eye(3)


def _parts(P):
    return tuple(tuple(float(P[i, j]) for j in range(3)) for i in range(3))


def test_filter_update_one_text():
    rng = np.random.default_rng(5)
    P = _covariances(rng, N)
    x = rng.normal(5.0, 2.0, size=(N, 3))
    initialized = rng.random(N) < 0.8
    rejects = rng.integers(0, 4, N)
    z = x[:, 0] + rng.normal(0.0, 1.0, N) * np.sqrt(P[:, 0, 0])
    bad = rng.random(N)
    z = np.where(bad < 0.05, np.nan, np.where(bad < 0.1, np.inf,
                                              np.where(bad < 0.15, -1.0, z)))
    R, gate = rng.uniform(0.001, 0.1, N), rng.uniform(0.5, 4.0, N)
    fixed = (0.0, 50.0)                       # min_range, max_range
    count, v0 = 3, (1.0, 2.0, 3.0)

    def scalar_args(i):
        return (tuple(float(v) for v in x[i]), _parts(P[i]), bool(initialized[i]),
                int(rejects[i]), float(z[i]), *fixed, float(R[i]), float(gate[i]), count, v0)

    variants = {name: [rule(*scalar_args(i)) for i in range(N)] for name, rule in (
        ('floats (specialised)', range_estimator._SCALAR.filter_update),
        ('floats (module)', range_estimator.filter_update),
        ('numba', compiled.filter_update))}
    x_parts = tuple(x[:, i] for i in range(3))
    P_parts = tuple(tuple(P[:, i, j] for j in range(3)) for i in range(3))
    array_args = (x_parts, P_parts, initialized, rejects, z, *fixed, R, gate, count, v0)
    batch = {'array (specialised)': range_estimator._ARRAY.filter_update(*array_args),
             'array (module)': range_estimator.filter_update(*array_args)}
    ref = batch['array (specialised)']

    def flat(out):    # status, nis, x0..x2, P00..P22, initialized, rejects
        status, nis, xs, Ps, init, rej = out
        return (status, nis, *xs, *(p for row in Ps for p in row), init, rej)
    ref_flat = flat(ref)
    for variant, outs in variants.items():
        per = [flat(o) for o in outs]
        for k in range(len(ref_flat)):
            _assert_same([o[k] for o in per], ref_flat[k], f'{variant} output {k}')
    for variant, out in batch.items():
        for k, (a, b) in enumerate(zip(flat(out), ref_flat)):
            _assert_same(a, b, f'{variant} output {k}')
    # every branch of the rule is taken
    assert set(np.unique(ref[0])) == {ACCEPTED, REJECTED, INVALID, REACQUIRED, INITIALIZED}


def test_bound_covariance_one_text():
    rng = np.random.default_rng(8)
    P = _covariances(rng, N)
    vmax = (20.0, 50.0, 100.0)
    variants = {name: [rule(_parts(P[i]), vmax) for i in range(N)] for name, rule in (
        ('floats (specialised)', range_estimator._SCALAR.bound_covariance),
        ('floats (module)', range_estimator.bound_covariance),
        ('numba', compiled.bound_covariance))}
    P_parts = tuple(tuple(P[:, i, j] for j in range(3)) for i in range(3))
    batch = {'array (specialised)': range_estimator._ARRAY.bound_covariance(P_parts, vmax),
             'array (module)': range_estimator.bound_covariance(P_parts, vmax)}
    ref = batch['array (specialised)']
    for i in range(3):
        for j in range(3):
            for variant, outs in variants.items():
                _assert_same([o[i][j] for o in outs], ref[i][j], f'{variant} P{i}{j}')
            for variant, out in batch.items():
                _assert_same(out[i][j], ref[i][j], f'{variant} P{i}{j}')
    diag = np.stack([np.asarray(ref[i][i]) for i in range(3)], axis=-1)
    over = np.any(np.stack([P[:, i, i] for i in range(3)], axis=-1) > vmax, axis=-1)
    assert 0 < over.sum() < N                           # some capped, some left as they are
    assert np.all(diag <= np.array(vmax) * (1.0 + 1e-12))
    assert np.array_equal(np.asarray(ref[0][1])[~over], P[~over, 0, 1])


def test_command_stale_one_text():
    rng = np.random.default_rng(3)
    now = rng.integers(0, 10**11, N)
    received = now - rng.integers(-10**6, 3 * 10**9, N)
    received = np.where(rng.random(N) < 0.1, dynamics.NO_COMMAND_NS, received)
    timeout = rng.uniform(0.1, 2.0, N)
    cols = [[int(v) for v in received], [int(v) for v in now], [float(v) for v in timeout]]
    ref = dynamics.command_stale(received, now, timeout)
    for variant, rule in (('ints', dynamics.command_stale), ('numba', compiled.command_stale)):
        _assert_same([bool(v) for v in _per_element(rule, cols)], ref, variant)
    assert 0 < ref.sum() < N
    n = rng.uniform(-400.0, 400.0, N)
    held = dynamics.held_command(n, received, int(now[0]), 1.0)
    one = [dynamics.held_command(float(n[i]), int(received[i]), int(now[0]), 1.0)
           for i in range(N)]
    _assert_same(one, held, 'held_command')


def test_substeps_one_text():
    rng = np.random.default_rng(9)
    alpha = rng.uniform(0.1, 120.0, N)
    speed = rng.uniform(0.0, 30.0, N)
    dt = 0.01
    cols = [[float(v) for v in alpha], [float(v) for v in speed], [dt] * N]
    per = {name: _per_element(rule, cols) for name, rule in (
        ('floats (specialised)', dynamics._SCALAR.substeps_for_speed),
        ('floats (module)', dynamics.substeps_for_speed),
        ('numba', compiled.substeps_for_speed))}
    one_element = [dynamics.substeps_for_speed(alpha[i:i + 1], speed[i:i + 1], dt)
                   for i in range(N)]
    for variant, outs in per.items():
        assert outs == one_element, variant
    # a batch takes the sub-steps of its largest need, the largest of its vehicles'
    assert dynamics.substeps_for_speed(alpha, speed, dt) == max(one_element)
    assert len(set(one_element)) > 5
    # the speed floor: floats and arrays alike, no propeller limit gives no top speed
    current, nmax = rng.uniform(-2.0, 2.0, N), rng.uniform(10.0, 400.0, N)
    nmax[::7] = math.inf
    beta = rng.uniform(1e-5, 1e-4, N)
    floor = dynamics.speed_floor(current, nmax, beta, alpha)
    _assert_same([dynamics.speed_floor(float(c), float(m), float(b), float(a))
                  for c, m, b, a in zip(current, nmax, beta, alpha)], floor, 'speed_floor')
    assert np.array_equal(floor[::7], np.abs(current[::7]))
