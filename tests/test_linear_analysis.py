"""Linearised station-keeping loop (linear_analysis) and ``auv-servo stability``.

The linear model is checked against things it does not share code with: the independent
critical-lag figures, the nonlinear closed-loop simulation (decay rates below the critical lag,
no decay above it) and the range estimator's own covariance recursion.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from auv_plant_sim.analysis import linear as la
from auv_plant_sim.cli import main
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.sim.engine import simulate
from auv_sonar_servo.range_estimator import RangeEstimator
from auv_plant_sim.paper.cases import PAPER_CASES


@pytest.fixture(scope='module')
def tau_case():
    """The paper's tau case (Fig. 6): all rates 100 Hz, fast filter, k = 1 1/s."""
    return load_scenario('paper_tau')


@pytest.mark.pure
def test_shipped_tau_scenario_is_the_reproduced_case(tau_case):
    case = PAPER_CASES['fig6_tau_1.0']
    assert la.critical_tau(tau_case) == pytest.approx(la.critical_tau(case), abs=1e-9)
    assert float(tau_case.plant.tau) == float(case.plant.tau) == 1.0
    # Its finite propeller limit (for the nodes) never binds: the same run as reproduce's.
    a, b = (simulate(s.replace(duration_s=20.0)) for s in (case, tau_case))
    assert np.max(np.abs(a.x - b.x)) < 1e-9


def _rates(sc, hz):
    return sc.replace(plant_rate_hz=hz, sonar_rate_hz=hz, control_rate_hz=hz)


@pytest.mark.pure
def test_critical_tau_reproduces_the_independent_figures(tau_case):
    # Independent analysis: ~0.99 s with perfect state, ~1.05 s with the fast filter
    # (q = 10 m^2/s^5, 100 Hz) at k = 1 1/s. The 0.99 s is the continuous-time value: the
    # sampled loop converges to it as the rates rise (a 100 Hz zero-order hold costs about half
    # a sample of phase, -0.008 s), so 100 Hz is allowed 0.015 s and 10 kHz 0.005 s.
    assert la.equilibrium(tau_case).k == pytest.approx(1.0)
    perfect_100 = la.critical_tau(tau_case, perfect_state=True)
    perfect_10k = la.critical_tau(_rates(tau_case, 10_000.0), perfect_state=True)
    fast = la.critical_tau(tau_case)
    assert abs(perfect_100 - 0.99) < 0.015
    assert abs(perfect_10k - 0.99) < 0.005
    assert perfect_100 < perfect_10k            # sampling only removes phase margin
    assert abs(fast - 1.05) < 0.01
    # The paper's slow filter (q = 0.001) is unstable even without lag (its Fig. 10).
    assert la.critical_tau(tau_case, q=0.001) == 0.0


@pytest.mark.pure
def test_steady_state_gain_is_where_the_estimator_converges(tau_case):
    est_params = tau_case.estimator
    dt = 1.0 / tau_case.sonar_rate_hz
    est = RangeEstimator(est_params, x0=[5.0, 0.0, 0.0])
    for _ in range(4000):
        est.step(5.0, dt)
    K = la.kalman_gain(est_params.process_noise, est_params.measurement_noise, dt)
    # The posterior range variance of the converged filter is R * K0 (P+ = (1 - K0) P-).
    assert est.P[0, 0] == pytest.approx(est_params.measurement_noise * K[0], rel=1e-9)
    assert est.P[1, 0] == pytest.approx(est_params.measurement_noise * K[1], rel=1e-9)


@pytest.mark.evidence
@pytest.mark.pure
@pytest.mark.parametrize('perfect_state', [False, True])
def test_linear_boundary_agrees_with_closed_loop_simulate(tau_case, perfect_state):
    # Noise off; two vehicles, one 0.1 s below the critical lag, one 0.1 s above.
    if perfect_state:
        tau_case = tau_case.replace(estimator=None)
    sc = tau_case.replace(duration_s=200.0, sonar=tau_case.sonar.replace(
        noise_model='none', noise_amplitude=0.0))
    tc = la.critical_tau(sc)
    taus = np.array([tc - 0.1, tc + 0.1])
    rates = [la.growth_rate(sc.replace(plant=sc.plant.replace(tau=float(t)))) for t in taus]
    assert rates[0] < 0.0 < rates[1]
    res = simulate(sc.replace(plant=sc.plant.replace(tau=taus)), batch_shape=(2,))
    err = res.x - sc.setpoint_m

    def p2p(a, b):
        m = (res.t >= a) & (res.t < b)
        return np.ptp(err[m], axis=0)

    early, late = p2p(120.0, 160.0), p2p(160.0, 200.0)
    # Below: the oscillation decays at the linearised rate (within 10 %: the envelope is
    # sampled at 100 Hz and the oscillation is small, so the linearisation holds).
    measured = math.log(late[0] / early[0]) / 40.0
    assert late[0] < 0.01
    assert measured == pytest.approx(rates[0], rel=0.10)
    # Above: no decay; saturation holds it in a limit cycle the linearisation cannot size.
    assert late[1] > 0.5
    assert late[1] > 0.95 * early[1]


@pytest.mark.pure
def test_grid_shape_and_no_equilibrium_points(tau_case):
    # eta = k phi must exceed the switching term the current-estimate error needs (0.1135).
    need = abs(la.equilibrium(tau_case).n2_0 - tau_case.controller.alpha_hat
               * float(tau_case.controller.current_hat) ** 2)
    k_small = 0.5 * need / float(tau_case.controller.phi)
    grid = la.critical_tau_grid(tau_case, [k_small, 1.0], [10.0, 100.0])
    assert grid.shape == (2, 2)
    assert np.isnan(grid[0]).all()
    assert grid[1, 0] == pytest.approx(la.critical_tau(tau_case, k=1.0, q=10.0))
    with pytest.raises(la.NoLinearEquilibrium, match='controller.eta'):
        la.critical_tau(tau_case, k=k_small)


@pytest.mark.pure
def test_stability_command_writes_table_and_plot(tmp_path, capsys):
    out = tmp_path / 'stab'
    assert main(['stability', '--k', '0.5,1', '--q', '1:100:3:log', '--out', str(out)]) == 0
    rows = (out / 'critical_tau.csv').read_text().splitlines()
    assert rows[0] == 'k_per_s,q_m2_s5,critical_tau_s,unstable_bands_s' and len(rows) == 1 + 6
    k, q, tc = (float(v) for v in rows[1 + 3 + 1].split(',')[:3])    # k = 1, q = 10
    bands = rows[1 + 3 + 1].split(',')[3]
    assert bands == ';'.join(f'{lo:.6g}-{hi:.6g}'
                             for lo, hi in la.unstable_bands('paper_step', k=1.0, q=10.0))
    assert (k, q) == (1.0, pytest.approx(10.0))
    assert tc == pytest.approx(la.critical_tau('paper_step', k=1.0, q=10.0), abs=1e-6)
    assert (out / 'critical_tau.png').stat().st_size > 1000
    assert json.loads((out / 'stability.json').read_text())['scenario'] == 'paper_step'


@pytest.mark.graph
@pytest.mark.parametrize('argv, field', [
    (['--k', '0,1'], '--k'), (['--q', '1:2'], '--q'), (['--k', 'a'], '--k'),
    (['--perfect-state', '--q', '1'], '--q'), (['--scenario', 'nope'], 'nope'),
    (['--tau-max', '-1'], '--tau-max'), (['--overlay', '/nonexistent'], 'points.parquet'),
])
def test_stability_bad_input_is_one_line_exit_2(tmp_path, capsys, argv, field):
    assert main(['stability', '--out', str(tmp_path / 'o')] + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0] and 'Traceback' not in err[0]


@pytest.mark.pure
def test_unstable_bands_find_the_loop_stable_again_above_its_critical_tau():
    """paper_tau at k = 2/s, q = 1: unstable for tau in [0.068, 0.249) s, stable again up to
    1.177 s, unstable above (the independent re-implementation's figures, to 1 ms); the
    critical tau is only the first band's start. The spectral radius at the bands' midpoints
    and between them says the same."""
    bands = la.unstable_bands('paper_tau', k=2.0, q=1.0)
    assert len(bands) == 2 and bands[1][1] == math.inf
    (a, b), (c, _) = bands
    assert (a, b, c) == (pytest.approx(0.068, abs=1e-3), pytest.approx(0.249, abs=1e-3),
                         pytest.approx(1.177, abs=1e-3))
    assert la.critical_tau('paper_tau', k=2.0, q=1.0) == pytest.approx(a, abs=1e-6)
    sc = la.with_overrides('paper_tau', k=2.0, q=1.0)

    def rho(tau):
        return la.spectral_radius(sc.replace(plant=sc.plant.replace(tau=tau)))
    assert rho(0.5 * (a + b)) > 1.0 and rho(0.5 * (b + c)) < 1.0 and rho(2.0 * c) > 1.0
    assert list(la.in_bands([0.05, 0.1, 0.5, 2.0], bands)) == [False, True, False, True]
    assert la.format_bands(bands).startswith('[0.06767, 0.2488) s, [1.176')
    assert la.unstable_bands('paper_step', k=1.0, q=10.0)[0][0] == pytest.approx(
        la.critical_tau('paper_step', k=1.0, q=10.0), abs=1e-6)


@pytest.mark.pure
def test_overlay_judges_a_point_between_two_bands_stable(tmp_path):
    """A sweep point above the critical tau but below the second band is stable for the
    linearised loop too: a sweep that finds it stable agrees (the first-crossing rule called
    it a disagreement)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    phi = 0.3048
    ks, taus = [1.9, 2.0], [0.1, 0.5, 3.0]
    kk, tt = (v.ravel() for v in np.meshgrid(ks, taus))
    bands = {k: la.unstable_bands('paper_tau', k=k, q=1.0) for k in ks}
    for k in ks:                      # 0.5 s lies above the critical tau, below band 2
        assert bands[k][0][0] < 0.5 < bands[k][1][0] and len(bands[k]) == 2
    frac = np.array([0.0 if la.in_bands(t, bands[k]) else 1.0 for k, t in zip(kk, tt)])
    assert list(frac[tt == 0.5]) == [1.0, 1.0]
    sweep = tmp_path / 'sweep'
    sweep.mkdir()
    pq.write_table(pa.table({'plant.tau': tt, 'controller.eta': kk * phi,
                             'controller.phi': np.full_like(kk, phi),
                             'estimator.process_noise': np.ones_like(kk),
                             'fraction_stable': frac}), sweep / 'points.parquet')
    (sweep / 'summary.json').write_text(json.dumps({'spec': {'scenario': 'paper_tau'}}))
    out = tmp_path / 'stab'
    assert main(['stability', '--out', str(out), '--overlay', str(sweep)]) == 0
    summary = json.loads((out / 'stability.json').read_text())['overlay']
    assert summary['differ_count'] == 0, summary['differ']
    assert summary['unstable_bands_s']['2'][0] == pytest.approx(list(bands[2.0][0]))


@pytest.mark.pure
def test_overlay_marks_where_sweep_and_linear_verdicts_differ(tmp_path, capsys):
    import pyarrow as pa
    import pyarrow.parquet as pq
    phi = 0.3048
    ks, taus = [0.75, 1.0, 1.5], [0.6, 0.9, 1.2, 1.5]
    tc = {k: la.critical_tau('paper_tau', k=k) for k in ks}
    kk, tt = np.meshgrid(ks, taus)
    kk, tt = kk.ravel(), tt.ravel()
    frac = np.array([1.0 if t < tc[k] else 0.0 for k, t in zip(kk, tt)])
    flip = int(np.argmax(tt == 1.5))          # one point whose sweep verdict disagrees
    frac[flip] = 1.0 - frac[flip]
    sweep = tmp_path / 'sweep'
    sweep.mkdir()
    pq.write_table(pa.table({'plant.tau': tt, 'controller.eta': kk * phi,
                             'controller.phi': np.full_like(kk, phi),
                             'fraction_stable': frac, 'final_error_mean': np.zeros_like(kk)}),
                   sweep / 'points.parquet')
    (sweep / 'summary.json').write_text(json.dumps({'spec': {'scenario': 'paper_tau'}}))
    out = tmp_path / 'stab'
    assert main(['stability', '--out', str(out), '--overlay', str(sweep)]) == 0
    doc = json.loads((out / 'stability.json').read_text())
    assert doc['scenario'] == 'paper_tau'        # taken from the sweep's summary.json
    summary = doc['overlay']
    assert summary['axis'] == 'k' and summary['points'] == 12
    assert summary['differ_count'] == 1
    assert summary['differ'][0]['tau_s'] == 1.5 and summary['differ'][0]['k'] == kk[flip]
    assert (out / 'overlay.png').stat().st_size > 1000
    assert summary['undetermined_count'] == 0
    # Undetermined points (too short a sweep) are compared with nothing: the flipped point
    # and one more, both undetermined, leave no disagreement and are listed as undetermined
    other = int(np.argmax(tt == 0.6))
    und = np.zeros_like(frac)
    und[[flip, other]] = 1.0
    pq.write_table(pa.table({'plant.tau': tt, 'controller.eta': kk * phi,
                             'controller.phi': np.full_like(kk, phi),
                             'fraction_stable': np.where(und > 0, 0.0, frac),
                             'fraction_undetermined': und}), sweep / 'points.parquet')
    capsys.readouterr()
    assert main(['stability', '--out', str(out), '--overlay', str(sweep)]) == 0
    summary = json.loads((out / 'stability.json').read_text())['overlay']
    assert summary['differ_count'] == 0 and summary['undetermined_count'] == 2
    assert sorted(d['tau_s'] for d in summary['undetermined']) == [0.6, 1.5]
    assert '2 undetermined' in capsys.readouterr().out
    # A sweep over another field cannot be drawn against a k or q boundary.
    pq.write_table(pa.table({'plant.tau': tt, 'sonar.noise_amplitude': kk,
                             'fraction_stable': frac}), sweep / 'points.parquet')
    assert main(['stability', '--out', str(out), '--overlay', str(sweep)]) == 2
    assert 'sonar.noise_amplitude' in capsys.readouterr().err


@pytest.mark.pure
def test_overlay_boundary_draws_the_critical_tau_of_each_column():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from auv_plant_sim.analysis.linear import (boundary_label, critical_tau, critical_tau_along,
                                               overlay_boundary)
    sc = load_scenario('paper_step')
    etas = [0.3048, 0.6096]
    fig, ax = plt.subplots()
    overlay_boundary(ax, sc, 'controller.eta', etas, 'plant.tau', [0.0, 0.5, 1.0])
    (line,) = ax.lines
    phi = float(sc.controller.phi)
    expected = [critical_tau(sc, k=e / phi) for e in etas]
    np.testing.assert_allclose(line.get_xdata(), etas)
    np.testing.assert_allclose(line.get_ydata(), expected)
    # always the paper's law's boundary; a map of the features says they are not modelled
    assert line.get_label() == boundary_label(sc) and "paper's law" in line.get_label()
    assert 'not modelled' not in line.get_label()
    features = load_scenario('beyond_all_three')
    overlay_boundary(ax, features, 'controller.eta', etas, 'plant.tau', [0.0, 0.5, 1.0])
    assert "paper's law" in ax.lines[-1].get_label()
    assert 'features on the map not modelled' in ax.lines[-1].get_label()
    assert all(0.5 < t < 2.0 for t in expected), expected
    np.testing.assert_allclose(critical_tau_along(sc, 'controller.phi', [phi]), expected[:1])
    with pytest.raises(ValueError, match='plant.tau on one axis'):
        overlay_boundary(ax, sc, 'controller.eta', etas, 'controller.phi', [phi])
    plt.close(fig)
