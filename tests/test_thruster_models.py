"""The thruster models (:mod:`auv_plant_sim.plant.thruster`, ``dynamics.thruster_rk4``):
worked cases of each model and option, the rule's agreement across a node's floats, a batch
and the compiled engine, validation, the plant node's counters, and (``evidence``) what a
thruster other than the predictor's first-order lag costs the compensated loop over 32 seeds.

The expected values are worked out by hand from the equations of ``docs/thruster_models.md``:
the bollard thrust ``beta n|n|``, the exact lag ``f_inf (1 - exp(-t / tau))``, the slew at
the rate limit, the steady state ``w = n`` and the time constant ``tau`` of the linearisation
at the reference speed.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from auv_msgs_util.errors import UserError
from auv_plant_sim.plant import thruster
from auv_plant_sim.plant.dynamics import (TRIM_PROPELLER_SPEED, SurgeParams, bollard_thrust,
                                          initial_state, plant_step, surge_step,
                                          thrust_of_state)
from auv_plant_sim.scenario.model import load_scenario
from tools_loader import load_tool

evidence_tool = load_tool('thruster_evidence')

DT = 0.01
P = SurgeParams(tau=0.5)


def _run(params, n, steps, state=None, dt=DT):
    """``steps`` plant steps with ``n`` held from ``state`` (rest): the (steps + 1, 3) history."""
    out = [initial_state() if state is None else np.asarray(state, dtype=float)]
    for _ in range(steps):
        out.append(plant_step(out[-1], n, params, dt))
    return np.stack(out)


@pytest.mark.pure
def test_default_is_the_papers_thruster_and_the_shipped_scenarios_keep_it():
    assert SurgeParams().thruster_default and SurgeParams(tau=1.0).thruster_default
    assert not SurgeParams(deadband=1.0).thruster_default
    assert not SurgeParams(thrust_rate_limit=1.0).thruster_default
    for name in ('paper_step', 'paper_tau', 'thruster_saturation', 'beyond_lag_tau1'):
        assert load_scenario(name).plant.thruster_default, name
    assert not load_scenario('thruster_limits').plant.thruster_default


@pytest.mark.pure
def test_first_order_lag_after_one_step_is_the_exact_exponential():
    n = 200.0
    f_inf = P.beta * n * n
    s = plant_step(initial_state(), n, P, DT)
    assert s[2] == pytest.approx(f_inf * (1.0 - math.exp(-DT / P.tau)), rel=1e-14)


@pytest.mark.pure
def test_zero_order_thrust_is_the_bollard_thrust_at_once_and_equals_tau_zero():
    zero = SurgeParams(thruster_model='zero_order')
    s = plant_step(initial_state(), 150.0, zero, DT)
    assert s[2] == float(bollard_thrust(150.0, zero.beta))
    # the new path (thruster_rk4) and the paper's tau = 0 path: the same numbers bit for bit
    commands = 300.0 * np.sin(np.arange(300) * 0.05)
    a = b = initial_state()
    for n in commands:
        a = plant_step(a, float(n), zero, DT)
        b = plant_step(b, float(n), SurgeParams(), DT)
    assert np.array_equal(a, b)


@pytest.mark.pure
@pytest.mark.parametrize('model, tau', [('first_order', 0.5), ('zero_order', 0.0),
                                        ('yoerger', 0.5), ('bessa', 0.5)])
def test_deadband_makes_no_thrust_below_it(model, tau):
    p = SurgeParams(thruster_model=model, tau=tau, deadband=20.0)
    low = _run(p, 15.0, 200)
    assert np.all(thrust_of_state(low, p) == 0.0)
    assert np.all(low[:, 1] <= 0.0)              # drag alone: the vehicle never moves ahead
    high = _run(p, 25.0, 3000)                 # (Yoerger from rest: w = n tanh(k_q n t))
    assert thrust_of_state(high[-1], p) > 0.5 * P.beta * 25.0 ** 2
    if model in ('yoerger', 'bessa'):            # the propeller itself: no thrust below 20
        w, f = high[:, 2], thrust_of_state(high, p)
        assert np.all(f[w < 20.0] == 0.0) and np.all(f[w >= 20.0] > 0.0)


@pytest.mark.pure
def test_reverse_thrust_ratio_scales_reverse_thrust_only():
    p = SurgeParams(thruster_model='zero_order', reverse_thrust_ratio=0.5)
    assert plant_step(initial_state(), -100.0, p, DT)[2] == pytest.approx(
        -0.5 * p.beta * 1e4, rel=1e-15)
    assert plant_step(initial_state(), 100.0, p, DT)[2] == pytest.approx(p.beta * 1e4,
                                                                         rel=1e-15)


@pytest.mark.pure
def test_zero_order_rate_limit_slews_at_the_limit_then_holds_the_command():
    p = SurgeParams(thruster_model='zero_order', thrust_rate_limit=1.0)
    g = p.beta * 200.0 ** 2                       # 1.22 m/s^2: reached after 1.22 s
    h = _run(p, 200.0, 200)
    k = np.arange(201)
    ramp = k * DT < g
    assert np.allclose(h[ramp, 2], k[ramp] * DT, rtol=0.0, atol=1e-12)
    assert np.all(h[~ramp, 2] == g)


@pytest.mark.pure
@pytest.mark.parametrize('model', ['first_order', 'yoerger', 'bessa'])
def test_rate_limit_bounds_the_thrust_rate(model):
    rate = 0.5
    p = SurgeParams(thruster_model=model, tau=0.2, thrust_rate_limit=rate)
    h = _run(p, 300.0, 600)
    df = np.abs(np.diff(thrust_of_state(h, p)))
    # first order: each RK4 stage's rate is clipped, so the step is within R dt exactly; the
    # propeller models clip dw/dt by the slope at each stage (the bound to RK4's accuracy),
    # except the first step from rest, whose first stage has slope 0 (no bound)
    if model != 'first_order':
        df = df[1:]
    assert df.max() <= rate * DT * (1.0 + (1e-12 if model == 'first_order' else 1e-3))
    assert df.max() >= rate * DT * (1.0 - 1e-3)  # and the limit is reached
    if model == 'first_order':
        # the lag (g - f) / tau exceeds R until f = g - R tau: a ramp of R per second
        assert thrust_of_state(h[100], p) == pytest.approx(rate * 1.0, rel=1e-9)


@pytest.mark.pure
@pytest.mark.parametrize('model', ['yoerger', 'bessa'])
@pytest.mark.parametrize('n', [200.0, -150.0])
def test_propeller_models_settle_at_the_bollard_thrust_of_the_command(model, n):
    p = SurgeParams(thruster_model=model, tau=0.5)
    end = _run(p, n, 3000)[-1]
    assert end[2] == pytest.approx(n, rel=1e-9)
    assert thrust_of_state(end, p) == pytest.approx(float(bollard_thrust(n, p.beta)), rel=1e-9)


@pytest.mark.pure
@pytest.mark.parametrize('model', ['yoerger', 'bessa'])
def test_propeller_models_time_constant_at_the_reference_speed_is_tau(model):
    tau, w_r, eps = 0.5, TRIM_PROPELLER_SPEED, 1e-3
    p = SurgeParams(thruster_model=model, tau=tau)
    state = np.array([0.0, 0.0, w_r])
    n = w_r * (1.0 + eps)
    h = _run(p, n, int(round(tau / DT)), state=state)
    # linearised: w - n decays as exp(-t / tau); the quadratic term adds O(eps)
    assert (h[-1, 2] - n) / (w_r - n) == pytest.approx(math.exp(-1.0), rel=2e-3)


@pytest.mark.pure
def test_yoerger_surge_matches_an_adaptive_solver():
    tau, n = 0.5, 180.0
    p = SurgeParams(thruster_model='yoerger', tau=tau)
    k_q = 1.0 / (2.0 * tau * p.thruster_reference_speed)

    def rhs(_t, y):
        return [y[1] + p.current, -p.alpha * y[1] * abs(y[1]) + p.beta * y[2] * abs(y[2]),
                k_q * (n * n - y[2] * abs(y[2]))]
    ref = solve_ivp(rhs, (0.0, 30.0), [0.0, 0.0, 0.0], method='DOP853', rtol=1e-12,
                    atol=1e-12).y[:, -1]
    ours = _run(p, n, 3000)[-1]
    assert np.max(np.abs(ours - ref)) < 1e-6


@pytest.mark.pure
@pytest.mark.parametrize('changes', [dict(thruster_model='yoerger'),
                                     dict(thruster_model='bessa', deadband=10.0),
                                     dict(thrust_rate_limit=0.4, reverse_thrust_ratio=0.7)])
def test_one_vehicle_and_a_batch_agree_bit_for_bit(changes):
    p = SurgeParams(tau=0.5, **changes)
    n = np.array([250.0, -120.0, 5.0])
    batch = initial_state((3,))
    singles = [initial_state() for _ in n]
    for k in range(400):
        cmd = n * math.cos(0.01 * k)
        batch = surge_step(batch, cmd, p, DT)
        singles = [surge_step(s, float(c), p, DT) for s, c in zip(singles, cmd)]
    assert np.array_equal(batch, np.stack(singles))


@pytest.mark.pure
@pytest.mark.parametrize('plant', [dict(thruster_model='zero_order', tau=0.0,
                                        thrust_rate_limit=0.5),
                                   dict(thruster_model='yoerger'),
                                   dict(thruster_model='bessa', deadband=15.0),
                                   dict(deadband=20.0, reverse_thrust_ratio=0.5),
                                   dict(thrust_rate_limit=0.3)])
def test_numpy_and_compiled_engines_agree_bit_for_bit(plant):
    from auv_plant_sim.sim import compiled, numpy_loop
    sc = load_scenario('paper_tau')
    sc = dataclasses.replace(sc, duration_s=20.0, plant=sc.plant.replace(**plant))
    assert compiled.unsupported(sc, ('x',)) is None
    rec = ('x', 'xdot', 'thrust', 'n')
    # a column of defaults beside the model's: both plant paths in one compiled chunk
    a = numpy_loop.simulate(sc, (3,), record=rec, seed=[1, 2, 3])
    b = compiled.simulate(sc, (3,), record=rec, seed=[1, 2, 3])
    for key in rec:
        assert np.array_equal(np.asarray(getattr(a, key)), np.asarray(getattr(b, key))), key
    assert np.ptp(np.asarray(a.thrust)) > 0.1


@pytest.mark.pure
def test_compiled_chunk_mixing_default_and_other_thrusters_equals_each_alone():
    from auv_plant_sim.sim import compiled
    sc = dataclasses.replace(load_scenario('paper_tau'), duration_s=10.0)
    mixed = dataclasses.replace(sc, plant=sc.plant.replace(deadband=np.array([0.0, 30.0])))
    both = compiled.simulate(mixed, (2,), record=('x',), seed=[1, 1]).x
    alone = compiled.simulate(sc, (1,), record=('x',), seed=[1]).x
    other = compiled.simulate(dataclasses.replace(sc, plant=sc.plant.replace(deadband=30.0)),
                              (1,), record=('x',), seed=[1]).x
    assert np.array_equal(both[:, 0], alone[:, 0]) and np.array_equal(both[:, 1], other[:, 0])
    assert not np.array_equal(both[:, 0], both[:, 1])


@pytest.mark.pure
@pytest.mark.parametrize('changes, message', [
    (dict(thruster_model='cubic'), "thruster_model = 'cubic' is not allowed: must be one of"),
    (dict(thruster_model='yoerger', tau=0.0), 'tau = 0.0 is not allowed with thruster_model '
     'yoerger: must be > 0 (s)'),
    (dict(thruster_model='zero_order', tau=0.5), 'tau = 0.5 is not allowed with '
     'thruster_model zero_order: must be 0 (s)'),
    (dict(deadband=-1.0), 'deadband = -1.0 is not allowed: must be >= 0.0 (rad/s)'),
    (dict(reverse_thrust_ratio=0.0), 'reverse_thrust_ratio = 0.0 is not allowed: must be > 0.0'),
    (dict(thrust_rate_limit=-2.0), 'thrust_rate_limit = -2.0 is not allowed: must be >= 0.0'),
    (dict(bessa_viscous_fraction=1.5), 'bessa_viscous_fraction = 1.5 is not allowed: must be'),
])
def test_bad_thruster_fields_are_refused_in_one_line_naming_the_field(changes, message):
    with pytest.raises(UserError) as err:
        SurgeParams(**changes)
    text = str(err.value)
    assert text.startswith(message) and '\n' not in text


@pytest.mark.pure
def test_deadband_and_rate_limit_counting_rules():
    th = SurgeParams(deadband=20.0).thruster()
    assert thruster.SCALAR.in_deadband(15.0, 0.0, th)
    assert thruster.SCALAR.in_deadband(-19.9, 0.0, th)
    assert not thruster.SCALAR.in_deadband(0.0, 0.0, th)     # no demand
    assert not thruster.SCALAR.in_deadband(25.0, 0.0, th)
    yo = SurgeParams(thruster_model='yoerger', tau=0.5, deadband=20.0).thruster()
    assert thruster.SCALAR.in_deadband(300.0, 10.0, yo)      # the propeller, not the command
    assert not thruster.SCALAR.in_deadband(5.0, 30.0, yo)
    assert thruster.SCALAR.rate_limited(0.0, 0.005, 0.01, 0.5)
    assert thruster.SCALAR.rate_limited(0.1, 0.1 - 0.005 * (1.0 - 1e-12), 0.01, 0.5)
    assert not thruster.SCALAR.rate_limited(0.0, 0.004, 0.01, 0.5)
    assert not thruster.SCALAR.rate_limited(0.0, 1e300, 0.01, math.inf)


@pytest.mark.graph
def test_plant_node_counts_deadband_and_rate_limited_steps_on_diagnostics(context):
    from rclpy.parameter import Parameter
    from auv_plant_sim.plant.node import PlantSimNode

    def node(**params):
        overrides = [Parameter('publish_clock', value=True)] + [
            Parameter(k, value=v) for k, v in params.items()]
        return PlantSimNode(context=context, parameter_overrides=overrides)

    def values(plant):
        status = plant.diagnostic_status()
        return status.name, {kv.key: kv.value for kv in status.values}

    plant = node(tau=0.5, deadband=20.0, thrust_rate_limit=0.5)
    try:
        plant._hold(15.0, plant.get_clock().now().to_msg())     # inside the deadband
        for _ in range(50):
            plant.advance()
        name, v = values(plant)
        assert name.endswith('plant_sim') and v['thruster_model'] == 'first_order'
        assert (v['steps'], v['deadband_steps'], v['rate_limited_steps']) == ('50', '50', '0')
        assert float(v['thrust_n']) == 0.0
        plant._hold(300.0, plant.get_clock().now().to_msg())    # (g - f) / tau >> R: limited
        for _ in range(50):
            plant.advance()
        _, v = values(plant)
        assert (v['deadband_steps'], v['rate_limited_steps']) == ('50', '50')
        assert float(v['thrust_n']) == pytest.approx(0.5 * 0.5 * plant.plant_params.mass,
                                                     rel=1e-9)
    finally:
        plant.destroy_node()
    paper = node(tau=0.5)
    try:
        paper._hold(15.0, paper.get_clock().now().to_msg())
        for _ in range(20):
            paper.advance()
        _, v = values(paper)
        assert (v['deadband_steps'], v['rate_limited_steps']) == ('0', '0')
    finally:
        paper.destroy_node()


def _row(summary, plant):
    return next(r for r in summary['mismatch'] if r['plant'] == plant)


@pytest.mark.pure
@pytest.mark.evidence
def test_mismatch_evidence_reproduces_and_its_claims_hold():
    """32 seeds x 120 s per plant and law, late window 10 s, stable = late peak-to-peak
    <= 0.5 m (``tools/thruster_evidence.py``): the committed summary is this run's, and, with
    margins, the claims of docs/thruster_models.md, each a fraction of the 32 seeds or a
    mean over them."""
    fresh = evidence_tool.run()
    committed = json.loads((evidence_tool.REPO / evidence_tool.SUMMARY).read_text())
    assert load_tool('evidence_block').same_summary(fresh, committed), \
        'docs/thruster_models.json is stale: run tools/thruster_evidence.py'
    assert fresh['seeds'] >= 32
    first = _row(fresh, 'first_order')
    comp = first['compensated']
    # matched plant: every seed settles and stays stable, far sooner than the paper's law
    assert comp['settled'] == 1.0 and comp['stable'] == 1.0
    assert comp['settling_mean_s'] < 0.25 * first['paper']['settling_mean_s']
    # the propeller-speed thrusters (tau at trim): the first-order predictor still holds
    # every seed, while the paper's law loses them
    for model in ('yoerger', 'bessa'):
        row = _row(fresh, model)
        assert row['compensated']['stable'] >= 0.9, model
        assert row['compensated']['p2p_mean_m'] < 1.5 * comp['p2p_mean_m'], model
        assert row['paper']['stable'] <= 0.2, model
    # a lag the plant does not have (zero order): the lead over-drives, more late motion
    assert _row(fresh, 'zero_order')['compensated']['p2p_mean_m'] > 1.3 * comp['p2p_mean_m']
    # weak reverse thrust slows the settling; a tight rate limit breaks the compensation
    assert _row(fresh, 'reverse ratio 0.5')['compensated']['settling_mean_s'] > \
        2.0 * comp['settling_mean_s']
    assert _row(fresh, 'rate limit 0.5 m/s^3')['compensated']['stable'] <= 0.6
    # the map: compensated stable in >= 90 % of the seeds up to tau = 2 s for every model;
    # the paper's law unstable in >= 80 % from tau = 1 s (Yoerger, Bessa) and 2 s (first order)
    for cell in fresh['stability']:
        if cell['tau_s'] <= 2.0:
            assert cell['compensated'] >= 0.9, cell
        if cell['tau_s'] >= (2.0 if cell['model'] == 'first_order' else 1.0):
            assert cell['paper'] <= 0.2, cell
