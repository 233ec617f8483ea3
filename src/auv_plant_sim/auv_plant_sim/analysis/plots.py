"""Plots of ``auv-servo analyze`` (``DIR/*.png``), several bags (or vehicles) overlaid.

``position.png``: position with the setpoint history as a step line, each segment's settling band
(:func:`~auv_plant_sim.metrics.step.settling_band`, as the metrics use it) shaded around its
setpoint and its settling time marked. ``propeller.png``: the command, its limits
(+-``max_propeller_speed``) and the plant's actual (lagged) speed, the propeller speed whose
bollard thrust is the recorded ``thruster/thrust``. ``sliding_surface.png``: the sliding-surface
terms (the paper's Fig. 4) with the +-``phi`` boundary layer. ``estimate.png``: estimate vs truth
with a +-2 sigma band. ``nis.png``: the NIS of every innovation (per-return statuses when they
carry it, else the ``/diagnostics`` samples) with the two-sided 95 % chi-square interval of one
degree of freedom and the gate. ``thruster_lag.png``: the online thruster-lag estimate when a bag
has one.

A parameter the plots need (``max_propeller_speed``, ``phi``, the plant's ``beta`` and ``mass``)
comes from ``params`` (given by the caller), else from what the bag shows
(:func:`bag_parameters`); a plot says "unknown" for one it does not have rather than guessing.
The functions that compute what is drawn are pure (numpy, scipy).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from auv_plant_sim.analysis.metrics import position_series
from auv_plant_sim.analysis.series import BagSeries, as_float
from auv_plant_sim.plant.dynamics import SurgeParams, propeller_speed_for_force

__all__ = ['write_plots', 'make_figures', 'setpoint_steps', 'start_time', 'settling_bands',
           'lagged_propeller_speed', 'chi2_interval', 'fraction_inside', 'bag_parameters',
           'PLOT_PARAMETERS', 'NIS_LEVEL']

#: The parameters the plots draw, with their units.
PLOT_PARAMETERS = {'max_propeller_speed': 'rad/s', 'phi': 'm/s', 'beta': 'm/(s^2 (rad/s)^2)',
                   'mass': 'kg'}
#: The controller's estimate of a plant parameter, in its ``/diagnostics``, used when the bag
#: does not show the plant's own value.
MODEL_ESTIMATES = {'beta': 'beta_hat', 'mass': 'mass_hat'}
#: Probability of the two-sided chi-square interval drawn on the NIS plot.
NIS_LEVEL = 0.95

#: A known parameter: ``(value, where it came from)``.
Known = dict[str, tuple[float, str]]


def setpoint_steps(segments: list[dict[str, Any]] | None,
                   t_end: float | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Times [s] and values [m] of the setpoint as a ``steps-post`` line from the segments'
    starts to ``t_end`` (None without segments)."""
    if not segments or t_end is None:
        return None
    ts = [float(g['t_start_s']) for g in segments]
    sp = [float(g['setpoint_m']) for g in segments]
    return np.asarray(ts + [max(t_end, ts[-1])]), np.asarray(sp + sp[-1:])


def settling_bands(segments: list[dict[str, Any]] | None,
                   t_end: float | None) -> list[dict[str, Any]]:
    """The settling band of each setpoint segment, as drawn on the position plot.

    Parameters
    ----------
    segments : list of dict or None
        The metrics' ``segments`` (:func:`~auv_plant_sim.metrics.step.segment_metrics`:
        ``t_start_s``, ``setpoint_m``, ``settling_band_m``, ``settling_time_s``).
    t_end : float or None
        End of the last segment [s] (the last position sample).

    Returns
    -------
    list of dict
        Per segment with a band: ``t0``, ``t1`` [s] (its start and the next one's, ``t_end``
        for the last), ``low``, ``high`` [m] (setpoint -+ band) and ``settled_at`` [s] (the
        absolute time it settled, None if it did not).
    """
    if not segments or t_end is None:
        return []
    out = []
    for i, g in enumerate(segments):
        band = g.get('settling_band_m')
        if band is None or not math.isfinite(band):
            continue
        t0 = float(g['t_start_s'])
        t1 = float(segments[i + 1]['t_start_s']) if i + 1 < len(segments) else max(t_end, t0)
        sp = float(g['setpoint_m'])
        settle = g.get('settling_time_s')
        out.append({'t0': t0, 't1': t1, 'low': sp - float(band), 'high': sp + float(band),
                    'settled_at': (t0 + float(settle)
                                   if settle is not None and math.isfinite(settle) else None)})
    return out


def lagged_propeller_speed(thrust_n: Any, beta: float, mass: float) -> np.ndarray:
    """The propeller speed [rad/s] whose bollard thrust is the plant's actual thrust
    ``thrust_n`` [N]: ``sign(F) sqrt(|F| / (mass beta))``
    (:func:`~auv_plant_sim.plant.dynamics.propeller_speed_for_force`); ``beta`` in
    m/(s^2 (rad/s)^2), ``mass`` in kg."""
    return propeller_speed_for_force(thrust_n, SurgeParams(beta=float(beta), mass=float(mass)))


def chi2_interval(level: float = NIS_LEVEL, dof: int = 1) -> tuple[float, float]:
    """The two-sided ``level`` interval of a chi-square variable of ``dof`` degrees of freedom:
    ``(chi2.ppf((1 - level) / 2), chi2.ppf((1 + level) / 2))``."""
    from scipy.stats import chi2
    return (float(chi2.ppf((1.0 - level) / 2.0, dof)),
            float(chi2.ppf((1.0 + level) / 2.0, dof)))


def fraction_inside(values: Any, low: float, high: float) -> float | None:
    """Fraction of the finite ``values`` in ``[low, high]`` (None when none is finite)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return float(np.mean((v >= low) & (v <= high)))


def bag_parameters(s: BagSeries) -> Known:
    """The :data:`PLOT_PARAMETERS` a bag shows, each with where it came from.

    A name among the controller's last ``/diagnostics`` values is taken from there (``beta``
    and ``mass`` from its model estimates ``beta_hat`` and ``mass_hat`` otherwise). The
    command limit is otherwise known when the controller clipped a command: the law clips
    ``n_unlimited`` (``/controller/state``) to +-``max_propeller_speed``, so when some
    ``|n_unlimited|`` exceeds every ``|command|``, the largest ``|command|`` is the limit.
    """
    known: Known = {}
    for name in PLOT_PARAMETERS:
        v = as_float(s.controller_last.get(name))
        if math.isfinite(v) and v > 0:
            known[name] = (v, 'controller diagnostics')
        elif name in MODEL_ESTIMATES:     # the law's model of the plant (beta_hat, mass_hat)
            v = as_float(s.controller_last.get(MODEL_ESTIMATES[name]))
            if math.isfinite(v) and v > 0:
                known[name] = (v, f"controller's {MODEL_ESTIMATES[name]}")
    n_free = s.state.get('n_unlimited')
    if 'max_propeller_speed' not in known and n_free is not None and s.cmd.size:
        cmd = np.abs(s.cmd[np.isfinite(s.cmd)])
        free = np.abs(n_free[np.isfinite(n_free)])
        if cmd.size and free.size and float(free.max()) > float(cmd.max()) > 0.0:
            known['max_propeller_speed'] = (float(cmd.max()), 'commands clipped at it')
    return known


def _known(s: BagSeries, given: Mapping[str, float] | None) -> Known:
    known = bag_parameters(s)
    for name, v in (given or {}).items():
        if name in PLOT_PARAMETERS and v is not None and math.isfinite(float(v)):
            known[name] = (float(v), 'given')
    return known


def start_time(s: BagSeries) -> float:
    """The first stamp [s] of any series of ``s`` (0 when empty): the plots' time origin."""
    starts = [a[0] for a in (s.truth_t, s.est_t, s.range_t, s.cmd_t) if a.size]
    return float(min(starts)) if starts else 0.0


def _outside_legend(ax: Any) -> None:
    """The axes' legend right of it, never over the data."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)


def _note(ax: Any, lines: list[str]) -> None:
    if lines:
        ax.text(0.0, -0.16, '; '.join(lines), transform=ax.transAxes, fontsize=7.5,
                va='top', ha='left', color='0.3')


def make_figures(runs: list[tuple[BagSeries, dict[str, Any]]],
                 params: Sequence[Mapping[str, float] | None] | None = None) -> dict[str, Any]:
    """The figures of ``runs`` ((series, metrics) pairs, overlaid), by file name.

    ``params`` holds, per run, parameters the bag may not show (names of
    :data:`PLOT_PARAMETERS`, SI units; they win over the bag's).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    multi = len(runs) > 1
    t0s = [start_time(s) for s, _ in runs]
    given = list(params) if params is not None else [None] * len(runs)
    knowns = [_known(s, g) for (s, _m), g in zip(runs, given)]
    figs: dict[str, Any] = {}

    def prefix(s: BagSeries) -> str:
        return f'{s.name} ' if multi else ''

    # position, setpoint and settling bands
    fig, ax = plt.subplots(figsize=(9.5, 4.5))
    for i, ((s, m), t0) in enumerate(zip(runs, t0s)):
        c = colors[i % len(colors)]
        t, x, src = position_series(s, m.get('target_position_m'))
        t_end = float(t[-1]) if t.size else None
        for k, b in enumerate(settling_bands(m.get('segments'), t_end)):
            ax.fill_between([b['t0'] - t0, b['t1'] - t0], b['low'], b['high'], color=c,
                            alpha=0.15, lw=0, label=f'{prefix(s)}settling band' if k == 0
                            else None)
            if b['settled_at'] is not None:
                ax.axvline(b['settled_at'] - t0, color=c, ls=':', lw=1,
                           label=f'{prefix(s)}settled' if k == 0 else None)
                ax.annotate(f"{b['settled_at'] - b['t0']:.2f} s",
                            (b['settled_at'] - t0, b['high']), xytext=(3, 3),
                            textcoords='offset points', fontsize=7, color=c)
        ax.plot(t - t0, x, color=c, lw=1.3,
                label=f'{s.name} ({src})' if multi else f'position ({src})')
        steps = setpoint_steps(m.get('segments'), t_end)
        if steps is not None:
            ax.plot(steps[0] - t0, steps[1], color=c, ls='--', lw=1, drawstyle='steps-post',
                    label=f'{prefix(s)}setpoint')
    ax.set(xlabel='time [s]', ylabel='position in target frame [m]',
           title='Vehicle position, setpoint and settling band')
    ax.grid(alpha=0.3)
    _outside_legend(ax)
    figs['position.png'] = fig

    # propeller speed: command, limits, actual (lagged)
    fig, ax = plt.subplots(figsize=(9.5, 4.5))
    notes = []
    for i, ((s, _m), t0, known) in enumerate(zip(runs, t0s, knowns)):
        c = colors[i % len(colors)]
        ax.plot(s.cmd_t - t0, s.cmd, color=c, lw=0.8, alpha=0.8,
                label=f'{prefix(s)}command')
        if s.thrust_t.size and 'beta' in known and 'mass' in known:
            ax.plot(s.thrust_t - t0, lagged_propeller_speed(s.thrust_n, known['beta'][0],
                                                            known['mass'][0]),
                    color=c if multi else 'k', lw=1.3,
                    label=f'{prefix(s)}actual (lagged, from thruster/thrust)')
        elif s.thrust_t.size:
            notes.append(f"{prefix(s)}actual speed unknown: the plant's beta and mass are not "
                         'in the bag')
        else:
            notes.append(f'{prefix(s)}actual speed: no thruster/thrust in the bag')
        if 'max_propeller_speed' in known:
            lim, src = known['max_propeller_speed']
            if math.isfinite(lim):
                for sign in (1, -1):
                    ax.axhline(sign * lim, color=c if multi else 'r', ls='--', lw=1,
                               label=f'{prefix(s)}limit ±{lim:g} rad/s ({src})'
                               if sign > 0 else None)
        else:
            notes.append(f'{prefix(s)}limit unknown (not in the bag)')
    ax.set(xlabel='time [s]', ylabel='propeller speed [rad/s]',
           title='Propeller command, limits and actual speed')
    ax.grid(alpha=0.3)
    _outside_legend(ax)
    _note(ax, notes)
    figs['propeller.png'] = fig

    # sliding surface (Fig. 4) and the boundary layer
    fig, ax = plt.subplots(figsize=(9.5, 4.5))
    styles = {'sigma': '-', 'lambda1_x_err': '--', 'lambda2_z': ':'}
    labels = {'sigma': r'$\sigma$', 'lambda1_x_err': r'$\lambda_1\tilde{x}$',
              'lambda2_z': r'$\lambda_2 z$'}
    notes = []
    for i, ((s, _m), t0, known) in enumerate(zip(runs, t0s, knowns)):
        for key, ls in styles.items():
            if key in s.state:
                c = colors[i % len(colors)] if multi else colors[list(styles).index(key)]
                ax.plot(s.state_t - t0, s.state[key], color=c, ls=ls, lw=1.2,
                        label=f'{s.name} {labels[key]}' if multi else labels[key])
        if 'phi' in known:
            phi, src = known['phi']
            c = colors[i % len(colors)] if multi else '0.4'
            ax.axhspan(-phi, phi, color=c, alpha=0.15, lw=0,
                       label=f'{prefix(s)}boundary layer $\\pm\\phi$ = ±{phi:.4g} m/s ({src})')
            for sign in (1, -1):
                ax.axhline(sign * phi, color=c, ls='--', lw=0.9)
        else:
            notes.append(f'{prefix(s)}boundary layer phi unknown (not in the bag)')
    ax.axhline(0.0, color='k', lw=0.6)
    ax.set(xlabel='time [s]', ylabel='sliding-surface terms [m/s]',
           title='Sliding surface terms (cf. paper Fig. 4)')
    ax.grid(alpha=0.3)
    _outside_legend(ax)
    _note(ax, notes)
    figs['sliding_surface.png'] = fig

    # estimate vs truth
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9.5, 6.5), sharex=True)
    for i, ((s, m), t0) in enumerate(zip(runs, t0s)):
        c = colors[i % len(colors)]
        sd = np.sqrt(np.clip(s.est_var, 0.0, None))
        name = prefix(s)
        ax.fill_between(s.est_t - t0, s.est_x - 2 * sd, s.est_x + 2 * sd, color=c, alpha=0.25,
                        lw=0, label=f'{name}estimate $\\pm 2\\sigma$')
        ax.plot(s.est_t - t0, s.est_x, color=c, lw=1, label=f'{name}estimate')
        tp = m.get('target_position_m')
        if s.truth_t.size and tp is not None:
            ax.plot(s.truth_t - t0, s.truth_x - tp, color='k' if not multi else c, ls='--',
                    lw=1, label=f'{name}truth')
            if s.est_t.size:
                err = s.est_x - (np.interp(s.est_t, s.truth_t, s.truth_x) - tp)
                ax2.plot(s.est_t - t0, err, color=c, lw=0.8, label=f'{name}error')
                ax2.fill_between(s.est_t - t0, -2 * sd, 2 * sd, color=c, alpha=0.2, lw=0,
                                 label=f'{name}$\\pm 2\\sigma$')
    errs = [np.abs(s.est_x - (np.interp(s.est_t, s.truth_t, s.truth_x) - m['target_position_m']))
            for s, m in runs if s.est_t.size and s.truth_t.size
            and m.get('target_position_m') is not None]
    if errs:
        lim = 1.5 * max(float(np.percentile(e, 99)) for e in errs)
        if lim > 0:
            ax2.set_ylim(-lim, lim)
    ax.set(ylabel='position in target frame [m]', title='Range estimate vs truth')
    ax2.set(xlabel='time [s]', ylabel='estimate - truth [m]')
    for a in (ax, ax2):
        a.grid(alpha=0.3)
        _outside_legend(a)
    figs['estimate.png'] = fig

    # NIS of every innovation, the chi-square interval and the gate
    fig, ax = plt.subplots(figsize=(9.5, 4.5))
    low, high = chi2_interval()
    notes = []
    for i, ((s, _m), t0) in enumerate(zip(runs, t0s)):
        c = colors[i % len(colors)]
        name = prefix(s)
        if np.isfinite(s.status_nis).any():
            t, nis, what = s.status_t, s.status_nis, 'every return'
        else:
            t, nis, what = s.diag_t, s.nis, 'diagnostics samples'
        inside = fraction_inside(nis, low, high)
        share = f': {100 * inside:.1f} % in the 95 % interval' if inside is not None else ''
        ax.plot(t - t0, nis, color=c, marker='.', ms=3, lw=0, label=f'{name}NIS ({what}){share}')
        if s.gate.size:
            gate = s.gate[np.isfinite(s.gate)]
            ax.plot(s.diag_t - t0, s.gate, color=c, ls='--', lw=1,
                    label=f'{name}gate' + (f' {gate[-1]:.4g}' if gate.size else ''))
        if what != 'every return' and s.status_t.size:
            notes.append(f'{name}range_estimator/return_status carries no NIS: the NIS of '
                         'every innovation needs one there')
    for bound, lab in ((low, f'chi2(1) {100 * (1 - NIS_LEVEL) / 2:g} %'),
                       (high, f'chi2(1) {100 * (1 + NIS_LEVEL) / 2:g} %')):
        ax.axhline(bound, color='0.3', ls='-.', lw=1, label=f'{lab} = {bound:.4g}')
    ax.set_yscale('log')
    ax.set(xlabel='time [s]', ylabel='NIS [1]',
           title='Normalised innovation squared, 95 % chi-square interval (1 dof) and gate')
    ax.grid(alpha=0.3)
    _outside_legend(ax)
    _note(ax, notes)
    figs['nis.png'] = fig

    # online thruster-lag estimate with its spread (x/÷ exp(log spread))
    if any(s.lag_t.size for s, _m in runs):
        fig, ax = plt.subplots(figsize=(9.5, 4.5))
        for i, ((s, _m), t0) in enumerate(zip(runs, t0s)):
            if not s.lag_t.size:
                continue
            c = colors[i % len(colors)]
            name = prefix(s)
            band = np.exp(s.lag_spread)
            ax.fill_between(s.lag_t - t0, s.lag_tau / band, s.lag_tau * band, color=c,
                            alpha=0.25, lw=0, label=f'{name}estimate ×/÷ exp(log spread)')
            ax.plot(s.lag_t - t0, s.lag_tau, color=c, lw=1.2, label=f'{name}estimate')
        ax.set(xlabel='time [s]', ylabel=r'thruster lag $\hat\tau$ [s]',
               title='Online thruster-lag estimate (/controller/lag_estimate)')
        ax.grid(alpha=0.3)
        _outside_legend(ax)
        figs['thruster_lag.png'] = fig
    return figs


def write_plots(runs: list[tuple[BagSeries, dict[str, Any]]], out: Path,
                params: Sequence[Mapping[str, float] | None] | None = None) -> list[Path]:
    """The five PNG plots of ``runs`` ((series, metrics) pairs, overlaid) in ``out``, a sixth
    (``thruster_lag.png``) when some bag has an online lag estimate; their paths.
    ``params``: see :func:`make_figures`."""
    figs = make_figures(runs, params)     # selects the Agg backend before pyplot loads
    import matplotlib.pyplot as plt

    written: list[Path] = []
    for name, fig in figs.items():
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110, bbox_inches='tight')
        plt.close(fig)
        written.append(path)
    return written
