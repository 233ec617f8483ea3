"""The paper's Figures 3-10 drawn from simulated runs, in the paper's units (ft, rpm, s)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from auv_plant_sim.paper.units import RPM_TO_RAD_S
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim.result import SimulationResult
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.paper.args import FIGURES


from auv_plant_sim.paper.cases import (FT, KF_FAST_Q, LBF_TO_N, _initial_target_frame_m,
                                       paper_filter, paper_scenario, summarize)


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


