"""The qualitative claims of the paper's "Simulation Results" section, checked on our cases.

Every case runs once per session (module-scoped fixture, ~20-40 s in all). Thresholds are the
paper's wording turned into inequalities (or analytic predictions from the paper's equations),
never the numbers of one of our own runs.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from auv_plant_sim.paper.units import FT_TO_M
from auv_plant_sim import cli
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.paper.args import FIGURES
from auv_plant_sim.paper.reproduce import reproduce
from auv_plant_sim.paper.cases import (PAPER_CASES, SUMMARY_KEYS, run_case, summarize,
                                       validate_cases)
from auv_plant_sim.paper.figures import fig8_reference

pytestmark = [pytest.mark.pure, pytest.mark.evidence]

FT = FT_TO_M
STEP_FT = 10.0
BAND_FT = 0.02 * STEP_FT          # the 2 % settling band of the 10 ft step
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
EXPECTED_CASES = ['fig3_integral', 'fig3_no_integral', 'fig3_windup', 'fig5_noise_0.2',
                  'fig5_noise_0.5',
                  'fig6_tau_0.2', 'fig6_tau_0.5', 'fig6_tau_1.0', 'fig8_slow_controller',
                  'fig9_fast_kf', 'fig10_slow_kf']


@pytest.fixture(scope='module')
def results():
    return {name: run_case(name) for name in PAPER_CASES}


@pytest.fixture(scope='module')
def summary(results):
    return {name: summarize(r) for name, r in results.items()}


def steady_sigma_ft_s(case: str) -> float:
    """Steady sliding surface predicted by eq. (1), (2), (6), (10): at rest (xdot = 0) the
    switching term must supply the drag mismatch delta f, so eta sat(sigma/phi) = -delta f
    (minus lambda2 x~, which is zero with integral action)."""
    sc = PAPER_CASES[case]
    c = sc.controller
    u = -float(sc.plant.current)            # water-relative speed holding station
    u_hat = -float(c.current_hat)
    delta_f = float(sc.plant.alpha) * u * abs(u) - float(c.alpha_hat) * u_hat * abs(u_hat)
    return -float(c.phi) * delta_f / float(c.eta) / FT


def velocity_lag_s(r, window_s: float = 30.0) -> float:
    """Delay of the estimated velocity behind the actual one (cross-correlation peak)."""
    dt = float(r.t[1] - r.t[0])
    late = r.t >= r.t[-1] - window_s
    a = r.xdot[late] - r.xdot[late].mean()
    b = r.xdot_est[late] - r.xdot_est[late].mean()
    n = len(a)
    lags = range(0, int(2.0 / dt))
    return dt * max(lags, key=lambda k: float(np.dot(a[:n - k], b[k:])) / (n - k))


# -- the cases are the paper's ---------------------------------------------------------------

def test_case_list_and_figures():
    assert list(PAPER_CASES) == EXPECTED_CASES
    papers = [f for f in FIGURES if f != 'fig3_windup']
    assert sorted(papers, key=lambda f: int(f[3:])) == [f'fig{i}' for i in range(3, 11)]
    assert FIGURES['fig3_windup'] == ('fig3_integral', 'fig3_windup')
    assert all(c in PAPER_CASES for cases in FIGURES.values() for c in cases)


def test_cases_use_the_papers_settings():
    for name, sc in PAPER_CASES.items():
        step_ft = (sc.setpoint_m - (sc.initial_position_m - sc.sonar.target_position)) / FT
        assert step_ft == pytest.approx(STEP_FT)                       # 10 ft step
        assert float(sc.plant.current) == pytest.approx(-4.0 * FT)     # u_cx = -4 ft/s
        assert float(sc.controller.lambda1) == 1.0
        assert math.isinf(float(sc.plant.max_propeller_speed))         # no limit in the paper
        hat = -1.0 if name.startswith('fig3') else -3.0               # u_cx_hat
        assert float(sc.controller.current_hat) == pytest.approx(hat * FT)
        assert float(sc.controller.alpha_hat) == pytest.approx(float(sc.plant.alpha))
    assert PAPER_CASES['fig3_integral'].estimator is None              # perfect state
    assert float(PAPER_CASES['fig3_no_integral'].controller.lambda2) == 0.0
    assert float(PAPER_CASES['fig3_integral'].controller.lambda2) == 1.0
    for case, amp in [('fig5_noise_0.2', 0.2), ('fig5_noise_0.5', 0.5), ('fig9_fast_kf', 0.5)]:
        sonar = PAPER_CASES[case].sonar
        assert (sonar.noise_model, sonar.noise_amplitude) == ('uniform', pytest.approx(amp * FT))
    for tau in (0.2, 0.5, 1.0):
        assert float(PAPER_CASES[f'fig6_tau_{tau}'].plant.tau) == tau
    fig8 = PAPER_CASES['fig8_slow_controller']
    assert float(fig8.controller.phi) == pytest.approx(20.0 * FT)
    assert fig8.sonar.noise_model == 'none'
    fast, slow = PAPER_CASES['fig9_fast_kf'].estimator, PAPER_CASES['fig10_slow_kf'].estimator
    assert fast.process_noise > 1000 * slow.process_noise
    assert fast.measurement_noise == slow.measurement_noise


# -- Fig. 3: integral action ---------------------------------------------------------------

def test_fig3_integral_action_removes_the_offset(summary):
    with_i, without = summary['fig3_integral'], summary['fig3_no_integral']
    assert abs(with_i['final_error_ft']) < 0.01
    assert with_i['settling_time_s'] is not None
    # Without it a steady offset remains, short of the target (the current pushes back) ...
    assert without['final_error_ft'] < -2 * BAND_FT
    assert without['settling_time_s'] is None
    # ... and it is the offset eq. (6)/(10) predict: x~ = sigma_ss / lambda1.
    assert without['final_error_ft'] == pytest.approx(steady_sigma_ft_s('fig3_no_integral'),
                                                      rel=0.05)
    assert without['late_p2p_ft'] < 0.05   # steady, not still moving


def test_fig3_integral_action_is_faster(results):
    with_i, without = results['fig3_integral'], results['fig3_no_integral']
    sp = PAPER_CASES['fig3_integral'].setpoint_m
    for t_s in (10.0, 20.0, 40.0):
        k = int(np.searchsorted(with_i.t, t_s))
        assert abs(with_i.x[k] - sp) < abs(without.x[k] - sp)


def test_fig3_perfect_state_has_no_chatter(summary):
    assert summary['fig3_integral']['late_rpm_std'] < 1.0


# -- Fig. 4: sliding-surface terms -------------------------------------------------------------

def test_fig4_sigma_approaches_lambda2_z_with_integral(results):
    r = results['fig3_integral']
    sigma, l2z, l1x = r.sigma[-1] / FT, r.lambda2_z[-1] / FT, r.lambda1_x_err[-1] / FT
    assert abs(sigma) > 0.1                       # a non-zero constant (current mismatch)
    assert l2z == pytest.approx(sigma, rel=0.02)
    assert abs(l1x) < 0.02 * abs(sigma)


def test_fig4_sigma_approaches_lambda1_x_without_integral(results):
    r = results['fig3_no_integral']
    sigma, l2z, l1x = r.sigma[-1] / FT, r.lambda2_z[-1] / FT, r.lambda1_x_err[-1] / FT
    assert np.all(r.lambda2_z == 0.0)
    assert l1x == pytest.approx(sigma, rel=0.02)
    assert abs(l2z) < 1e-12


def test_fig4_steady_sigma_is_the_same_for_both_controllers(results):
    s_int = results['fig3_integral'].sigma[-1] / FT
    s_no = results['fig3_no_integral'].sigma[-1] / FT
    assert s_int == pytest.approx(s_no, rel=0.02)
    assert s_int == pytest.approx(steady_sigma_ft_s('fig3_integral'), rel=0.02)
    # the commanded propeller speed is then identical too
    assert results['fig3_integral'].n[-1] == pytest.approx(results['fig3_no_integral'].n[-1],
                                                           rel=0.01)


# -- Fig. 5: measurement noise ---------------------------------------------------------------

def test_fig5_noise_barely_moves_the_position(summary):
    for case in ('fig5_noise_0.2', 'fig5_noise_0.5'):
        m = summary[case]
        assert m['late_p2p_ft'] < 0.5
        assert abs(m['final_error_ft']) < BAND_FT
        assert m['settling_time_s'] is not None


def test_fig5_propeller_chatter_grows_with_noise(summary):
    low, high = summary['fig5_noise_0.2'], summary['fig5_noise_0.5']
    assert low['late_rpm_std'] > 100.0          # the command does chatter with noise
    assert high['late_rpm_std'] > 1.4 * low['late_rpm_std']
    # the chatter is far larger, relative to the steady command, than the position motion
    assert high['late_p2p_ft'] > low['late_p2p_ft']


# -- Fig. 6 / 7: thruster lag ------------------------------------------------------------------

def test_fig6_long_thruster_lag_destabilises(summary):
    t02, t05, t10 = (summary[f'fig6_tau_{tau}'] for tau in (0.2, 0.5, 1.0))
    assert t02['settling_time_s'] is not None
    assert t02['late_p2p_ft'] < 0.5
    assert t05['overshoot_ft'] > t02['overshoot_ft']        # "more oscillatory"
    assert t10['settling_time_s'] is None
    assert t10['late_p2p_ft'] > 5 * t02['late_p2p_ft']
    assert t10['overshoot_ft'] > t05['overshoot_ft']


def test_fig7_thrust_is_lagged_and_bounded(results):
    r = results['fig6_tau_0.2']
    force_n = r.thrust * float(r.scenario.plant.mass)
    assert np.all(np.isfinite(force_n))
    assert force_n[0] == 0.0                              # propeller at rest, lagged thrust 0
    steady = -float(r.scenario.plant.current)
    hold_n = float(r.scenario.plant.alpha) * steady ** 2 * float(r.scenario.plant.mass)
    late = r.t >= r.t[-1] - 10.0
    assert np.mean(force_n[late]) == pytest.approx(hold_n, rel=0.2)   # holds against current


# -- Fig. 8: slow controller -------------------------------------------------------------------

def test_fig8_slow_controller_leaves_a_small_offset(summary):
    fe = summary['fig8_slow_controller']['final_error_ft']
    ref = summarize(simulate(fig8_reference()))      # same case, fast controller phi = 1
    assert 0.05 < abs(fe) < 1.0                       # small but clearly nonzero
    assert abs(fe) > 5 * abs(ref['final_error_ft'])
    assert abs(fe) > abs(summary['fig3_integral']['final_error_ft'])
    assert summary['fig8_slow_controller']['late_p2p_ft'] < 0.05    # steady offset


# -- Fig. 9 / 10: fast and slow Kalman filter --------------------------------------------------

def test_fig10_slow_filter_destabilises(summary):
    fast, slow = summary['fig9_fast_kf'], summary['fig10_slow_kf']
    assert fast['settling_time_s'] is not None
    assert fast['late_p2p_ft'] < 0.5
    assert slow['settling_time_s'] is None
    assert slow['late_p2p_ft'] > 10 * fast['late_p2p_ft']


def test_fig9_fast_filter_small_lag_fig10_slow_filter_large_lag(results):
    fast, slow = results['fig9_fast_kf'], results['fig10_slow_kf']
    lag_fast, lag_slow = velocity_lag_s(fast), velocity_lag_s(slow)
    assert lag_slow > 0.5
    assert lag_slow > 3 * lag_fast
    for r in (fast, slow):      # estimates "generally larger in magnitude than the actual"
        late = r.t >= r.t[-1] - 30.0
        assert np.std(r.xdot_est[late]) > np.std(r.xdot[late])


def test_fig10_slow_filter_smooths_the_noise(results):
    """The slow filter's estimates are smoother than the fast one's: the spread of their
    second differences (a high-pass that the ~0.3 Hz motion barely passes) is smaller."""
    def roughness(r, signal):
        late = r.t >= r.t[-1] - 30.0
        return float(np.std(np.diff(getattr(r, signal)[late], 2)))
    fast, slow = results['fig9_fast_kf'], results['fig10_slow_kf']
    for signal in ('x_est', 'xdot_est'):
        assert roughness(slow, signal) < 0.5 * roughness(fast, signal)


# -- determinism, API and CLI ------------------------------------------------------------------

def test_runs_are_deterministic(results):
    again = run_case('fig5_noise_0.5')
    np.testing.assert_array_equal(again.x, results['fig5_noise_0.5'].x)
    np.testing.assert_array_equal(again.n, results['fig5_noise_0.5'].n)


def test_summary_entries_have_exact_keys(summary):
    for m in summary.values():
        assert tuple(m) == SUMMARY_KEYS
        assert all(v is None or math.isfinite(v) for v in m.values())


def test_unknown_case_is_a_value_error_listing_allowed_names():
    with pytest.raises(ValueError) as exc:
        validate_cases(['fig3_integral', 'fig99'])
    assert 'fig99' in str(exc.value)
    assert all(name in str(exc.value) for name in PAPER_CASES)
    assert validate_cases(['fig10_slow_kf', 'fig3_integral']) == ['fig3_integral',
                                                                 'fig10_slow_kf']


def test_cli_reproduce_writes_figures_and_summary(tmp_path, capsys):
    out = tmp_path / 'paper'
    rc = cli.main(['reproduce', '--out', str(out), '--cases', 'fig3_integral',
                   'fig3_no_integral'])
    assert rc == 0
    for fig in ('fig3.png', 'fig4.png'):            # Fig. 4 reuses the Fig. 3 runs
        data = (out / fig).read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 10_000
    assert not (out / 'fig5.png').exists()
    doc = json.loads((out / 'summary.json').read_text())
    assert list(doc) == ['cases']
    assert list(doc['cases']) == ['fig3_integral', 'fig3_no_integral']
    for m in doc['cases'].values():
        assert list(m) == list(SUMMARY_KEYS)
    assert doc['cases']['fig3_no_integral']['settling_time_s'] is None
    captured = capsys.readouterr()
    assert 'fig3_no_integral' in captured.out               # the table
    assert captured.err.count('fig3_') >= 2                  # one progress line per case


def test_cli_no_plots_writes_only_the_summary(tmp_path, capsys):
    out = tmp_path / 'p'
    assert cli.main(['reproduce', '--out', str(out), '--cases', 'fig3_integral',
                     '--no-plots']) == 0
    assert sorted(p.name for p in out.iterdir()) == ['summary.json']


def test_cli_unknown_case_exits_2_with_one_line(tmp_path, capsys):
    out = tmp_path / 'x'
    rc = cli.main(['reproduce', '--out', str(out), '--cases', 'fig3_integral', 'nope'])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith('auv-servo: error:') and 'nope' in err and 'fig10_slow_kf' in err
    assert not out.exists()


def test_reproduce_returns_what_it_writes(tmp_path):
    doc = reproduce(tmp_path, cases=['fig3_integral'], progress=False, plots=False)
    assert json.loads((tmp_path / 'summary.json').read_text()) == doc
