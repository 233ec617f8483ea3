"""``auv-servo reproduce``: the paper's Figures 3-10 from the pure cores (PNG + summary.json).

Every case of the paper's "Simulation Results" section is a :class:`Scenario` built here in
code, from the paper's own units (ft, ft/s, rpm, s) converted to SI at the boundary. The
figures are drawn back in the paper's units. Settings that the paper does not state are
marked *assumption* below and in ``docs/paper_vs_ours.md``.

Common to every case (paper, "Simulation Results" unless noted):

* a 10.0 ft step in position command, commanded velocity and acceleration zero;
* initial water-relative speed zero ("released into the current");
* actual current u_cx = -4.0 ft/s;
* lambda1 = lambda2 = 1.0 (rad/s, rad/s^2), lambda2 = 0 for "without integral control";
* alpha = 1/18.8 1/ft and beta = 1/910024 ft/(s^2 rpm^2) (Fig. 2b normalisations,
  docs/control_law.md);
  the controller's alpha_hat and beta_hat equal them (only the current is mis-estimated);
* no propeller-speed limit (the paper names none): ``max_propeller_speed = inf``;
* eta = 1.0 ft/s^2 (*assumption*: the paper gives no value; it must exceed
  |delta f| = 0.80 ft/s^2 for the Fig. 3 current error, and it reproduces the "switching term
  saturated for about 12 s" of the Fig. 8 discussion);
* anti-windup clamp z_limit = 1.5 m s = 4.92 ft s (the core's default; *assumption*);
* plant, sonar and controller all at 100 Hz (*assumption*: the paper's Matlab step is not given).

Kalman filter tunings (eq. 14-15, constant-acceleration model, innovation gate open because
the paper's filter has none): "fast" ``process_noise = 10 m^2/s^5``, "slow" ``0.001``, both with
``measurement_noise = (0.5 ft)^2 / 3``, the variance of the paper's largest uniform noise.

The figures are single runs (seed 1); the claims are judged over seed ensembles, with the
robustness table and the stability story, by :mod:`auv_plant_sim.paper_judge`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from auv_msgs_util.errors import UserError
from auv_msgs_util.metrics import BAND_FRACTION, NOISE_FLOOR_SIGMAS
from auv_msgs_util.units import FT_TO_M, RPM_TO_RAD_S
from auv_plant_sim.dynamics import SurgeParams
from auv_plant_sim.sonar import SonarParams
from auv_plant_sim.closed_loop import Scenario, SimulationResult, scenario_metrics, simulate
from auv_plant_sim.paper_ensemble import NO_CLAMP_M_S
from auv_plant_sim.paper_judge import judge
from auv_plant_sim.reproduce_args import (ENSEMBLE_SEEDS, ENSEMBLE_WINDOW_S, FIGURES,
                                          ROBUST_SEEDS, ROBUST_WINDOW_S, add_arguments)
from auv_sonar_servo.range_estimator import RangeEstimatorParams
from auv_sonar_servo.sliding_mode import SlidingModeParams

FT = FT_TO_M
#: Newtons per pound-force.
LBF_TO_N = 4.4482216152605
#: The paper's position step [ft].
STEP_FT = 10.0
#: Stand-off from the target at the commanded position [m] (not in the paper; any value works).
STANDOFF_M = 2.0
#: Window at the end of each run for the late peak-to-peak and rpm statistics [s].
LATE_WINDOW_S = 10.0
#: Seed of every noisy case: one fixed draw, shared, so cases differ only in what they vary.
SEED = 1

ETA_FT_S2 = 1.0
CURRENT_FT_S = -4.0
LAMBDA1 = 1.0
LAMBDA2 = 1.0
#: Error variance of the paper's largest noise, uniform +-0.5 ft, in m^2 (used by both filters).
KF_MEASUREMENT_NOISE_M2 = (0.5 * FT) ** 2 / 3.0
KF_FAST_Q = 10.0      # m^2/s^5: "fast Kalman filter" (Fig. 5, 6, 7, 8, 9)
KF_SLOW_Q = 0.001     # m^2/s^5: "much slower filter" (Fig. 10)


def paper_filter(process_noise: float) -> RangeEstimatorParams:
    return RangeEstimatorParams(process_noise=process_noise,
                                measurement_noise=KF_MEASUREMENT_NOISE_M2,
                                gate_threshold=math.inf)


def paper_scenario(name: str, description: str, *, current_hat_ft_s: float,
                   lambda2: float = LAMBDA2, phi_ft_s: float = 1.0, noise_ft: float = 0.0,
                   tau_s: float = 0.0, estimator: RangeEstimatorParams | None,
                   duration_s: float = 60.0, z_limit_m_s: float = 1.5) -> Scenario:
    """A paper case from paper units: currents in ft/s, phi in ft/s, noise in ft, tau in s."""
    target = STANDOFF_M + STEP_FT * FT          # initial range: the vehicle starts at x = 0
    return Scenario(
        name=name, description=description, duration_s=duration_s, seed=SEED,
        initial_position_m=0.0, setpoint_m=-STANDOFF_M,
        plant=SurgeParams(current=CURRENT_FT_S * FT, tau=tau_s, max_propeller_speed=math.inf),
        sonar=SonarParams(target_position=target,
                          noise_model='uniform' if noise_ft > 0.0 else 'none',
                          noise_amplitude=noise_ft * FT),
        estimator=estimator,
        controller=SlidingModeParams(lambda1=LAMBDA1, lambda2=lambda2, eta=ETA_FT_S2 * FT,
                                     phi=phi_ft_s * FT, current_hat=current_hat_ft_s * FT,
                                     z_limit=z_limit_m_s, max_propeller_speed=math.inf),
        plant_rate_hz=100.0, sonar_rate_hz=100.0, control_rate_hz=100.0)


def _build_cases() -> dict[str, Scenario]:
    fast, slow = paper_filter(KF_FAST_Q), paper_filter(KF_SLOW_Q)
    cases = [
        # Fig. 3 / 4: "Perfect state measurements ... without any sensor noise or thruster
        # lags. The actual current simulated was -4.0 ft/sec, while the estimated current used
        # in the controller was -1.0 ft/sec"; "without integral control (lambda2 = 0)".
        # 120 s instead of 60 s: without integral action the vehicle creeps (eta only just
        # exceeds |delta f|) and reaches its steady offset only after about 90 s; Fig. 4's
        # claim is about that steady state.
        paper_scenario('fig3_integral', 'Fig. 3/4: perfect state, u_cx_hat = -1 ft/s, '
                       'lambda2 = 1', current_hat_ft_s=-1.0, estimator=None, duration_s=120.0),
        paper_scenario('fig3_no_integral', 'Fig. 3/4: perfect state, u_cx_hat = -1 ft/s, '
                       'lambda2 = 0', current_hat_ft_s=-1.0, lambda2=0.0, estimator=None,
                       duration_s=120.0),
        # Wind-up: "the effect of the anti-windup limit" the paper promises to demonstrate:
        # the Fig. 3 integral case with the clamp open (z_limit 1e6 m s: never reached).
        paper_scenario('fig3_windup', 'Fig. 3 wind-up: perfect state, lambda2 = 1, no '
                       'anti-windup clamp', current_hat_ft_s=-1.0, estimator=None,
                       duration_s=120.0, z_limit_m_s=NO_CLAMP_M_S),
        # Fig. 5: "setting u_cx = -4.0 and u_cx_hat = -3.0"; uniform noise "of 0.2 and then
        # 0.5 feet" on the position measurement before the (fast) Kalman filter.
        paper_scenario('fig5_noise_0.2', 'Fig. 5: noise +-0.2 ft, fast KF', current_hat_ft_s=-3.0,
                       noise_ft=0.2, estimator=fast),
        paper_scenario('fig5_noise_0.5', 'Fig. 5: noise +-0.5 ft, fast KF', current_hat_ft_s=-3.0,
                       noise_ft=0.5, estimator=fast),
        # Fig. 6: thruster lag tau = 0.2, 0.5, 1.0 s (eq. 12-13), "noise amplitude of 0.5 feet".
        # Fig. 7 reuses tau = 0.2 s (position and thruster force).
        *[paper_scenario(f'fig6_tau_{tau}', f'Fig. 6: thruster lag tau = {tau} s, noise +-0.5 ft,'
                         ' fast KF', current_hat_ft_s=-3.0, noise_ft=0.5, tau_s=tau,
                         estimator=fast) for tau in (0.2, 0.5, 1.0)],
        # Fig. 8: "a slow controller with phi = 20.0 and no measurement noise" (fast filter).
        paper_scenario('fig8_slow_controller', 'Fig. 8: phi = 20 ft/s, no noise, fast KF',
                       current_hat_ft_s=-3.0, phi_ft_s=20.0, estimator=fast),
        # Fig. 9 / 10: actual vs estimated x and xdot, noise +-0.5 ft, fast vs "much slower"
        # filter.
        paper_scenario('fig9_fast_kf', 'Fig. 9: fast KF (q = 10 m^2/s^5), noise +-0.5 ft',
                       current_hat_ft_s=-3.0, noise_ft=0.5, estimator=fast),
        paper_scenario('fig10_slow_kf', 'Fig. 10: slow KF (q = 0.001 m^2/s^5), noise +-0.5 ft',
                       current_hat_ft_s=-3.0, noise_ft=0.5, estimator=slow),
    ]
    return {sc.name: sc for sc in cases}


#: Case name -> Scenario, in the paper's order (the names: reproduce_args.PAPER_CASE_NAMES, for
#: ``--help`` without building the cases; tests/test_cli_imports.py checks they agree).
PAPER_CASES: dict[str, Scenario] = _build_cases()

SUMMARY_KEYS = ('final_error_ft', 'overshoot_ft', 'settling_time_s', 'settling_band_ft',
                'late_p2p_ft', 'late_rpm_rms', 'duration_s')


def validate_cases(cases: Iterable[str] | None) -> list[str]:
    """Return the requested case names in paper order; unknown names raise ValueError."""
    if cases is None:
        return list(PAPER_CASES)
    cases = list(cases)
    unknown = [c for c in cases if c not in PAPER_CASES]
    if unknown:
        raise UserError(f'unknown case {unknown[0]!r}: allowed are ' + ', '.join(PAPER_CASES))
    return [c for c in PAPER_CASES if c in cases]


def run_case(name: str) -> SimulationResult:
    """Simulate one paper case (deterministic: fixed seed)."""
    validate_cases([name])
    return simulate(PAPER_CASES[name])


def _initial_target_frame_m(sc: Scenario) -> float:
    return sc.initial_position_m - sc.sonar.target_position


def _finite_or_none(value: float | None, digits: int = 4) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def summarize(result: SimulationResult) -> dict[str, Any]:
    """The summary.json entry of one run, in the paper's units (ft, s, rpm).

    Step metrics per setpoint segment of the scenario (:func:`~auv_plant_sim.closed_loop.
    scenario_metrics`, the rule of ``auv-servo run`` and sweeps): the overshoot is the
    largest segment's; ``settling_time_s`` the last segment's from its start, in the band of
    :func:`~auv_msgs_util.metrics.settling_band`: the larger of 2 % of the step and 2 sigma of
    the sonar noise (``settling_band_ft``; None if never settled);
    ``late_p2p_ft`` the position peak-to-peak and ``late_rpm_rms`` the standard deviation of the
    propeller speed over the last 10 s.
    """
    m = scenario_metrics(result.scenario, result.t, np.asarray(result.x),
                         command=np.asarray(result.n) / RPM_TO_RAD_S,
                         late_window=LATE_WINDOW_S, unit_m=FT)
    return {
        'final_error_ft': _finite_or_none(m['final_error']),
        'overshoot_ft': _finite_or_none(m['overshoot']),
        'settling_time_s': _finite_or_none(m['settling_time_s'], 2),
        'settling_band_ft': _finite_or_none(m['settling_band']),
        'late_p2p_ft': _finite_or_none(m['late_p2p']),
        'late_rpm_rms': _finite_or_none(m['late_command_std'], 1),
        'duration_s': _finite_or_none(m['duration_s'], 2),
    }


# -- plotting ------------------------------------------------------------------------------

def _position_ft(result: SimulationResult, x: np.ndarray | None = None) -> np.ndarray:
    """Position in ft measured from the start, as in the paper (0 -> 10 ft)."""
    x = result.x if x is None else x
    return (np.asarray(x) - _initial_target_frame_m(result.scenario)) / FT


def _command_ft(result: SimulationResult) -> float:
    sc = result.scenario
    return (sc.setpoint_m - _initial_target_frame_m(sc)) / FT


def _rpm(result: SimulationResult) -> np.ndarray:
    return np.asarray(result.n) / RPM_TO_RAD_S


def new_figure(rows: int, cols: int = 1, height: float = 3.0, width: float = 9.0,
                sharex: bool = True):
    # An explicit Agg canvas: no pyplot, no global backend switch, works headless.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height * rows), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    return fig, axes


def _position_axes(ax, results: Sequence[tuple[SimulationResult, str]], title: str) -> None:
    for result, label in results:
        ax.plot(result.t, _position_ft(result), label=label, lw=1.3)
    first = results[0][0]
    ax.axhline(_command_ft(first), color='k', ls='--', lw=0.9, label='command (10 ft)')
    ax.set_ylabel('position x [ft]')
    ax.set_title(title)
    ax.legend(loc='lower right', fontsize=8)


def _rpm_axes(ax, result: SimulationResult, label: str, **kw) -> None:
    ax.plot(result.t, _rpm(result), label=label, lw=0.8, **kw)
    ax.set_ylabel('propeller speed n [rpm]')


def _fig3(res: dict[str, SimulationResult]):
    a, b = res['fig3_integral'], res['fig3_no_integral']
    fig, ax = new_figure(2)
    _position_axes(ax[0, 0], [(a, r'with integral control ($\lambda_2$ = 1)'),
                              (b, r'without integral control ($\lambda_2$ = 0)')],
                   'Fig. 3  Response with and without integral control\n'
                   r'perfect state, $u_{cx}$ = -4 ft/s, $\hat u_{cx}$ = -1 ft/s, no noise, '
                   'no thruster lag')
    _rpm_axes(ax[1, 0], a, r'with integral ($\lambda_2$ = 1)')
    _rpm_axes(ax[1, 0], b, r'without integral ($\lambda_2$ = 0)')
    ax[1, 0].legend(loc='upper right', fontsize=8)
    ax[1, 0].set_title('propeller speed command')
    ax[1, 0].set_xlabel('time t [s]')
    return fig


def _fig3_windup(res: dict[str, SimulationResult]):
    on, off = res['fig3_integral'], res['fig3_windup']
    fig, ax = new_figure(2)
    s_on, s_off = (summarize(r)['settling_time_s'] for r in (on, off))
    _position_axes(ax[0, 0], [(on, f'anti-windup clamp z_limit = 1.5 m s (settles {s_on} s)'),
                              (off, f'no clamp (settles {s_off} s)')],
                   'Wind-up: Fig. 3 with integral control, with and without the anti-windup '
                   'limit')
    for r, lab in ((on, 'with clamp'), (off, 'without clamp')):
        ax[1, 0].plot(r.t, r.z / FT, label=lab, lw=1.2)
    ax[1, 0].set_ylabel('error integral z [ft s]')
    ax[1, 0].set_xlabel('time t [s]')
    ax[1, 0].legend(loc='lower right', fontsize=8)
    return fig


def _fig4(res: dict[str, SimulationResult]):
    fig, ax = new_figure(2, height=3.2)
    panels = [('fig3_integral', r'with integral control, $\lambda_2$ = 1'),
              ('fig3_no_integral', r'without integral control, $\lambda_2$ = 0')]
    for row, (name, label) in enumerate(panels):
        r = res[name]
        a = ax[row, 0]
        a.plot(r.t, r.sigma / FT, label=r'$\sigma(t)$', lw=1.6, color='k')
        a.plot(r.t, r.lambda1_x_err / FT, label=r'$\lambda_1 \tilde x(t)$', lw=1.2, ls='--')
        a.plot(r.t, r.lambda2_z / FT, label=r'$\lambda_2 z(t)$', lw=1.2, ls='-.')
        a.set_ylabel('sliding-surface terms [ft/s]')
        a.set_title(label + rf'   (steady $\sigma$ = {r.sigma[-1] / FT:.2f} ft/s)')
        a.legend(loc='lower right', fontsize=8)
    ax[1, 0].set_xlabel('time t [s]')
    fig.suptitle('Fig. 4  Behavior of sliding surface terms (Fig. 3 runs)')
    return fig


def _fig5(res: dict[str, SimulationResult]):
    a, b = res['fig5_noise_0.2'], res['fig5_noise_0.5']
    fig, ax = new_figure(3, height=2.7)
    _position_axes(ax[0, 0], [(a, r'noise $-0.2 < v(t) < 0.2$ ft'),
                              (b, r'noise $-0.5 < v(t) < 0.5$ ft')],
                   'Fig. 5  Response for noise levels of 0.2 and 0.5 ft (fast Kalman filter)\n'
                   r'$u_{cx}$ = -4 ft/s, $\hat u_{cx}$ = -3 ft/s')
    lim = 1.05 * max(np.abs(_rpm(a)).max(), np.abs(_rpm(b)).max())
    for i, (r, lab, col) in enumerate([(a, 'noise 0.2 ft', 'C0'), (b, 'noise 0.5 ft', 'C1')],
                                      start=1):
        _rpm_axes(ax[i, 0], r, lab, color=col)
        ax[i, 0].set_ylim(-lim, lim)
        ax[i, 0].legend(loc='upper right', fontsize=8)
        ax[i, 0].set_title(f'propeller speed command, {lab}')
    ax[2, 0].set_xlabel('time t [s]')
    return fig


def _fig6(res: dict[str, SimulationResult]):
    fig, ax = new_figure(2, height=3.2)
    runs = [(res[f'fig6_tau_{tau}'], rf'$\tau$ = {tau} s') for tau in (0.2, 0.5, 1.0)]
    _position_axes(ax[0, 0], runs, 'Fig. 6  Response to thruster lags of '
                   r'$\tau$ = 0.2, 0.5 and 1.0 s (noise 0.5 ft, fast Kalman filter)')
    for r, lab in runs:
        _rpm_axes(ax[1, 0], r, lab)
    ax[1, 0].legend(loc='upper right', fontsize=8)
    ax[1, 0].set_title('propeller speed command')
    ax[1, 0].set_xlabel('time t [s]')
    return fig


def _fig7(res: dict[str, SimulationResult]):
    r = res['fig6_tau_0.2']
    fig, ax = new_figure(2)
    _position_axes(ax[0, 0], [(r, r'$\tau$ = 0.2 s')],
                   'Fig. 7  Position and thruster force for noise level of '
                   r'$-0.5 < v(t) < 0.5$ ft ($\tau$ = 0.2 s)')
    force_n = np.asarray(r.thrust) * r.scenario.plant.mass
    ax[1, 0].plot(r.t, force_n, lw=0.8, color='C3', label=r'actual (lagged) thrust $f_c m$')
    ax[1, 0].set_ylabel('thrust force [N]')
    ax[1, 0].set_xlabel('time t [s]')
    ax[1, 0].set_title(f'propulsion force (vehicle mass {float(r.scenario.plant.mass):.0f} kg)')
    ax[1, 0].legend(loc='upper right', fontsize=8)
    sec = ax[1, 0].secondary_yaxis('right', functions=(lambda f: f / LBF_TO_N,
                                                       lambda f: f * LBF_TO_N))
    sec.set_ylabel('thrust force [lbf]')
    return fig


def fig8_reference() -> Scenario:
    """Fig. 8 with the fast controller (phi = 1 ft/s), drawn dashed for contrast only."""
    return paper_scenario('fig8_reference_phi_1', 'Fig. 8 reference: phi = 1 ft/s, no noise, '
                          'fast KF', current_hat_ft_s=-3.0, phi_ft_s=1.0,
                          estimator=paper_filter(KF_FAST_Q))


def _fig8(res: dict[str, SimulationResult]):
    r = res['fig8_slow_controller']
    ref = simulate(fig8_reference())
    fig, ax = new_figure(3, height=2.7)
    _position_axes(ax[0, 0], [(r, r'slow controller $\phi$ = 20 ft/s')],
                   r'Fig. 8  Response using a slow controller ($\phi$ = 20 ft/s, no noise, '
                   'fast Kalman filter)')
    ax[0, 0].plot(ref.t, _position_ft(ref), color='0.5', ls=':', lw=1.2,
                  label=r'for contrast: fast controller $\phi$ = 1 ft/s')
    ax[0, 0].legend(loc='lower right', fontsize=8)
    err = _position_ft(r) - _command_ft(r)
    ax[1, 0].plot(ref.t, _position_ft(ref) - _command_ft(ref), color='0.5', ls=':', lw=1.2,
                  label=r'$\phi$ = 1 ft/s')
    ax[1, 0].plot(r.t, err, lw=1.2, color='C0', label=r'$\phi$ = 20 ft/s')
    ax[1, 0].legend(loc='lower right', fontsize=8)
    ax[1, 0].axhline(0.0, color='k', ls='--', lw=0.9)
    ax[1, 0].set_ylim(-1.0, 1.0)
    ax[1, 0].set_ylabel(r'error $\tilde x$ [ft]')
    ax[1, 0].set_title(f'position error, zoomed: steady offset {err[-1]:+.2f} ft')
    _rpm_axes(ax[2, 0], ref, r'$\phi$ = 1 ft/s', color='0.5', ls=':')
    _rpm_axes(ax[2, 0], r, r'$\phi$ = 20 ft/s', color='C0')
    ax[2, 0].legend(loc='upper right', fontsize=8)
    ax[2, 0].set_title('propeller speed command')
    ax[2, 0].set_xlabel('time t [s]')
    return fig


def _fig_kf(r: SimulationResult, title: str):
    fig, ax = new_figure(2, height=3.2)
    ax[0, 0].plot(r.t, _position_ft(r), label=r'actual $x(t)$', lw=1.4, color='k')
    ax[0, 0].plot(r.t, _position_ft(r, r.x_est), label=r'estimated $\hat x(t)$', lw=0.8,
                  color='C1', alpha=0.85)
    ax[0, 0].axhline(_command_ft(r), color='k', ls='--', lw=0.9, label='command (10 ft)')
    ax[0, 0].set_ylabel('position x [ft]')
    ax[0, 0].set_title(title)
    ax[0, 0].legend(loc='lower right', fontsize=8)
    ax[1, 0].plot(r.t, r.xdot / FT, label=r'actual $\dot x(t)$', lw=1.4, color='k')
    ax[1, 0].plot(r.t, r.xdot_est / FT, label=r'estimated $x_1(t)$', lw=0.8, color='C1',
                  alpha=0.85)
    ax[1, 0].set_ylabel(r'velocity $\dot x$ [ft/s]')
    ax[1, 0].set_xlabel('time t [s]')
    ax[1, 0].legend(loc='lower right', fontsize=8)
    return fig


def _fig9(res: dict[str, SimulationResult]):
    return _fig_kf(res['fig9_fast_kf'], 'Fig. 9  Response using a fast Kalman filter '
                   r'($q$ = 10 m$^2$/s$^5$, noise 0.5 ft)')


def _fig10(res: dict[str, SimulationResult]):
    return _fig_kf(res['fig10_slow_kf'], 'Fig. 10  Response using a slow Kalman filter '
                   r'($q$ = 0.001 m$^2$/s$^5$, noise 0.5 ft)')


_DRAW = {'fig3': _fig3, 'fig3_windup': _fig3_windup, 'fig4': _fig4, 'fig5': _fig5,
         'fig6': _fig6, 'fig7': _fig7,
         'fig8': _fig8, 'fig9': _fig9, 'fig10': _fig10}


def draw_figures(results: dict[str, SimulationResult], out_dir: Path) -> list[Path]:
    """Write ``figN.png`` for every figure whose cases are all in ``results``."""
    written = []
    for fig_name, needed in FIGURES.items():
        if not all(c in results for c in needed):
            continue
        fig = _DRAW[fig_name](results)
        path = out_dir / f'{fig_name}.png'
        fig.savefig(path, dpi=110, metadata={'Software': None})
        written.append(path)
    return written


def check_ensemble_options(seeds: int, window_s: float, robust_seeds: int,
                           robust_window_s: float = ROBUST_WINDOW_S) -> None:
    """Refuse bad ensemble sizes with one line naming the option (UserError, a ValueError:
    ``auv-servo`` exits 2)."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise UserError(f'--seeds {seeds} is not allowed: must be an integer >= 1')
    if not (isinstance(window_s, (int, float)) and math.isfinite(window_s) and window_s >= 30.0):
        raise UserError(f'--window {window_s} is not allowed: must be a number >= 30 (s)')
    if not (isinstance(robust_window_s, (int, float)) and math.isfinite(robust_window_s)
            and robust_window_s >= 30.0):
        raise UserError(f'--robust-window {robust_window_s} is not allowed: must be a number '
                        '>= 30 (s)')
    if isinstance(robust_seeds, bool) or not isinstance(robust_seeds, int) \
            or not 0 <= robust_seeds <= seeds:
        raise UserError(f'--robust-seeds {robust_seeds} is not allowed: must be an integer in '
                        f'[0, --seeds = {seeds}] (0 skips the robustness table)')


def reproduce(out_dir: Path, cases: Iterable[str] | None = None, progress: bool = True,
              plots: bool = True, *, claims: bool = True,
              seeds: int = ENSEMBLE_SEEDS,
              window_s: float = ENSEMBLE_WINDOW_S,
              robust_seeds: int = ROBUST_SEEDS,
              robust_window_s: float = ROBUST_WINDOW_S,
              beyond_seeds: int = 0) -> dict[str, Any]:
    """Run the paper cases, write the figures and ``summary.json`` into ``out_dir``.

    Returns the summary ``{"cases": {name: {...}}, ...}`` also written to ``summary.json``:
    the single-seed cases (the pictures) and, when every case runs and ``claims`` is true, the
    ensemble sections of :func:`auv_plant_sim.paper_judge.judge` (``claims``, ``analytic``,
    ``robustness``, ``fragile``, ``stability``; ``seeds`` per noisy case, ``window_s`` [s],
    ``robust_seeds`` per robustness variant, 0 = none, for ``robust_window_s`` [s]); with
    ``beyond_seeds > 0`` also the "beyond the paper" ensembles of that many seeds
    (:func:`auv_plant_sim.beyond.evidence`) under ``"beyond_the_paper"``, with their figures.
    """
    names = validate_cases(cases)
    check_ensemble_options(seeds, window_s, robust_seeds, robust_window_s)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    wall, cpu = time.perf_counter(), time.process_time()
    results: dict[str, SimulationResult] = {}
    for i, name in enumerate(names, start=1):
        start = time.perf_counter()
        results[name] = run_case(name)
        if progress:
            print(f'[{i}/{len(names)}] {name}: {time.perf_counter() - start:.1f} s',
                  file=sys.stderr, flush=True)
    summary: dict[str, Any] = {'cases': {name: summarize(r) for name, r in results.items()}}
    if plots:
        for path in draw_figures(results, out_dir):
            if progress:
                print(f'wrote {path}', file=sys.stderr, flush=True)
    if claims and names == list(PAPER_CASES):
        def say(text: str) -> None:
            if progress:
                print(f'{text} ({time.perf_counter() - wall:.0f} s so far)', file=sys.stderr,
                      flush=True)
        judged = judge(PAPER_CASES, seeds=seeds, window_s=float(window_s),
                                    robust_seeds=robust_seeds,
                                    robust_window_s=float(robust_window_s), first_seed=SEED,
                                    progress=say)
        judged['ensemble']['wall_time_s'] = round(time.perf_counter() - wall, 1)
        judged['ensemble']['cpu_time_s'] = round(time.process_time() - cpu, 1)
        judged['ensemble']['load_average_1min'] = round(os.getloadavg()[0], 2)
        summary.update(judged)
    if beyond_seeds > 0:
        from auv_plant_sim import beyond   # (imports this module)
        summary['beyond_the_paper'], beyond_results = beyond.evidence(beyond_seeds,
                                                                       progress=progress)
        for path in beyond.draw_figures(beyond_results, out_dir) if plots else ():
            if progress:
                print(f'wrote {path}', file=sys.stderr, flush=True)
    (out_dir / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary


def format_table(summary: dict[str, Any]) -> str:
    """A plain-text table of a summary (one row per case)."""
    head = ('case', 'final err ft', 'overshoot ft', 'settling s', '+-band ft', 'late p2p ft',
            'late rpm std', 'duration s')
    rows = [head]
    for name, m in summary['cases'].items():
        rows.append((name, *('-' if m[k] is None else f'{m[k]:g}' for k in SUMMARY_KEYS)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ['  '.join(c.ljust(w) if i == 0 else c.rjust(w)
                       for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, '  '.join('-' * w for w in widths))
    lines.append(f'settling band: the larger of {100 * BAND_FRACTION:g} % of the step and '
                 f'{NOISE_FLOOR_SIGMAS:g} sigma of the sonar noise')
    return '\n'.join(lines)


def format_claims(summary: dict[str, Any]) -> str:
    """A plain-text table of the ensemble claims (one row per claim)."""
    rows = [('figure', 'claim', 'seeds', 'window s', 'holds', 'verdict')]
    for c in summary['claims']:
        rows.append((c['figure'], c['claim'], str(c['seeds']), f"{c['window_s']:g}",
                     f"{c['holds_fraction']:.2f}", c['verdict']))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ['  '.join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    lines.insert(1, '  '.join('-' * w for w in widths))
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``auv-servo reproduce``: print the summary table, return 0."""
    if args.beyond_seeds < 0:
        raise UserError(f'--beyond-seeds = {args.beyond_seeds} is not allowed: must be >= 0')
    summary = reproduce(args.out, cases=args.cases, progress=True, plots=not args.no_plots,
                        claims=not args.no_claims, seeds=args.seeds, window_s=args.window,
                        robust_seeds=args.robust_seeds, robust_window_s=args.robust_window,
                        beyond_seeds=0 if args.cases else args.beyond_seeds)
    print(format_table(summary))
    if 'claims' in summary:
        print()
        print(format_claims(summary))
    print(f'\nsummary: {Path(args.out) / "summary.json"}')
    return 0


__all__ = ['PAPER_CASES', 'FIGURES', 'paper_scenario', 'run_case', 'summarize', 'reproduce',
           'draw_figures', 'format_table', 'format_claims', 'check_ensemble_options',
           'validate_cases', 'add_arguments', 'run']
