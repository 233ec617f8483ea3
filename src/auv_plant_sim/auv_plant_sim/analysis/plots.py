"""Plots of ``auv-servo analyze`` (``DIR/*.png``): position and setpoint, propeller speed,
sliding-surface terms (the paper's Fig. 4), estimate vs truth with a +-2 sigma band, NIS with
its gate, and the online thruster-lag estimate when a bag has one; several bags (or vehicles)
overlaid."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from auv_plant_sim.analysis.metrics import position_series
from auv_plant_sim.analysis.series import BagSeries

__all__ = ['write_plots', 'setpoint_steps', 'start_time']


def write_plots(runs: list[tuple[BagSeries, dict[str, Any]]], out: Path) -> list[Path]:
    """The five PNG plots of ``runs`` ((series, metrics) pairs, overlaid) in ``out``, a sixth
    (``thruster_lag.png``) when some bag has an online lag estimate; their paths."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    multi = len(runs) > 1
    t0s = [start_time(s) for s, _ in runs]
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    # position and setpoint
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, ((s, m), t0) in enumerate(zip(runs, t0s)):
        c = colors[i % len(colors)]
        t, x, src = position_series(s, m.get('target_position_m'))
        ax.plot(t - t0, x, color=c, lw=1.3,
                label=f'{s.name} ({src})' if multi else f'position ({src})')
        steps = setpoint_steps(m.get('segments'), float(t[-1]) if t.size else None)
        if steps is not None:
            ax.plot(steps[0] - t0, steps[1], color=c, ls='--', lw=1, drawstyle='steps-post',
                    label=f'{s.name} setpoint' if multi else 'setpoint')
    ax.set(xlabel='time [s]', ylabel='position in target frame [m]',
           title='Vehicle position and setpoint')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'position.png')

    # propeller speed
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, ((s, _m), t0) in enumerate(zip(runs, t0s)):
        ax.plot(s.cmd_t - t0, s.cmd, color=colors[i % len(colors)], lw=0.8,
                label=s.name if multi else 'propeller command')
    ax.set(xlabel='time [s]', ylabel='propeller speed [rad/s]', title='Propeller command')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'propeller.png')

    # sliding surface (Fig. 4)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    styles = {'sigma': '-', 'lambda1_x_err': '--', 'lambda2_z': ':'}
    labels = {'sigma': r'$\sigma$', 'lambda1_x_err': r'$\lambda_1\tilde{x}$',
              'lambda2_z': r'$\lambda_2 z$'}
    for i, ((s, _m), t0) in enumerate(zip(runs, t0s)):
        for key, ls in styles.items():
            if key in s.state:
                c = colors[i % len(colors)] if multi else colors[list(styles).index(key)]
                ax.plot(s.state_t - t0, s.state[key], color=c, ls=ls, lw=1.2,
                        label=f'{s.name} {labels[key]}' if multi else labels[key])
    ax.axhline(0.0, color='k', lw=0.6)
    ax.set(xlabel='time [s]', ylabel='sliding-surface terms [m/s]',
           title='Sliding surface terms (cf. paper Fig. 4)')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'sliding_surface.png')

    # estimate vs truth
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for i, ((s, m), t0) in enumerate(zip(runs, t0s)):
        c = colors[i % len(colors)]
        sd = np.sqrt(np.clip(s.est_var, 0.0, None))
        name = f'{s.name} ' if multi else ''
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
        a.legend(fontsize=8)
    save(fig, 'estimate.png')

    # NIS with gate
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, ((s, _m), t0) in enumerate(zip(runs, t0s)):
        c = colors[i % len(colors)]
        name = f'{s.name} ' if multi else ''
        ax.plot(s.diag_t - t0, s.nis, color=c, marker='.', ms=3, lw=0.8, label=f'{name}NIS')
        if s.gate.size:
            ax.plot(s.diag_t - t0, s.gate, color=c, ls='--', lw=1, label=f'{name}gate')
    ax.set_yscale('symlog', linthresh=1.0)
    ax.set(xlabel='time [s]', ylabel='NIS', title='Normalised innovation squared and gate')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'nis.png')

    # online thruster-lag estimate with its spread (x/÷ exp(log spread))
    if any(s.lag_t.size for s, _m in runs):
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for i, ((s, _m), t0) in enumerate(zip(runs, t0s)):
            if not s.lag_t.size:
                continue
            c = colors[i % len(colors)]
            name = f'{s.name} ' if multi else ''
            band = np.exp(s.lag_spread)
            ax.fill_between(s.lag_t - t0, s.lag_tau / band, s.lag_tau * band, color=c,
                            alpha=0.25, lw=0, label=f'{name}estimate ×/÷ exp(log spread)')
            ax.plot(s.lag_t - t0, s.lag_tau, color=c, lw=1.2, label=f'{name}estimate')
        ax.set(xlabel='time [s]', ylabel=r'thruster lag $\hat\tau$ [s]',
               title='Online thruster-lag estimate (/controller/lag_estimate)')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        save(fig, 'thruster_lag.png')
    return written


def setpoint_steps(segments: list[dict[str, Any]] | None,
                   t_end: float | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Times [s] and values [m] of the setpoint as a ``steps-post`` line from the segments'
    starts to ``t_end`` (None without segments)."""
    if not segments or t_end is None:
        return None
    ts = [float(g['t_start_s']) for g in segments]
    sp = [float(g['setpoint_m']) for g in segments]
    return np.asarray(ts + [max(t_end, ts[-1])]), np.asarray(sp + sp[-1:])


def start_time(s: BagSeries) -> float:
    """The first stamp [s] of any series of ``s`` (0 when empty): the plots' time origin."""
    starts = [a[0] for a in (s.truth_t, s.est_t, s.range_t, s.cmd_t) if a.size]
    return float(min(starts)) if starts else 0.0
