"""Figures of an ``auv-servo tune``: every trial's objective against its propeller chatter
(``pareto.png``) and the pick and the defaults over the uncertain fields on the held-out
plants (``robustness.png``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ['plot_pareto', 'plot_robustness']


def _pyplot() -> Any:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_pareto(trials: Sequence[dict[str, Any]], best: dict[str, Any] | None,
                path: Path) -> str:
    """Objective vs mean late propeller std [rad/s] of every trial, feasible and infeasible
    apart, the defaults (trial 0) and the pick marked; the file name written."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for feasible, style in ((True, dict(c='tab:blue', marker='o', label='feasible')),
                            (False, dict(c='tab:gray', marker='x', label='infeasible'))):
        sel = [t for t in trials if t['feasible'] == feasible
               and np.isfinite(t['objective']) and np.isfinite(t['late_propeller_std_rad_s'])]
        ax.scatter([t['late_propeller_std_rad_s'] for t in sel], [t['objective'] for t in sel],
                   s=16, alpha=0.7, **style)
    for t, label, colour in ((trials[0] if trials else None, 'defaults (trial 0)', 'tab:red'),
                             (best, 'pick', 'tab:green')):
        if t is not None and np.isfinite(t['objective']):
            ax.scatter([t['late_propeller_std_rad_s']], [t['objective']], s=140,
                       facecolors='none', edgecolors=colour, linewidths=2,
                       label=f"{label}: trial {t['number']}")
    ax.set_xlabel('late propeller std, mean over the runs [rad/s]')
    ax.set_ylabel('objective (mean over the runs)')
    ax.set_title('tune: every trial (search samples x seeds)')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def plot_robustness(spec: Any, samples: Sequence[tuple[float, ...]],
                    runs: dict[str, np.ndarray], path: Path) -> str:
    """Per uncertain field (one panel each; the nominal plant without them), the held-out IAE
    [m s] of the defaults (row 0 of ``runs``) and the pick (row 1) at each plant sample,
    averaged over seeds, an unstable or undetermined seed drawn as a cross; the file name."""
    plt = _pyplot()
    names = list(spec.uncertain_names) or ['nominal plant']
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), squeeze=False)
    x_all = np.array(samples, dtype=float).reshape(len(samples), -1)
    for k, (ax, name) in enumerate(zip(axes[0], names)):
        x = x_all[:, k] if spec.uncertain else np.zeros(len(samples))
        for row, label, colour in ((0, 'defaults', 'tab:red'), (1, 'pick', 'tab:green')):
            if row >= runs['stable'].shape[0]:
                continue
            iae = np.asarray(runs['iae_m_s'][row], dtype=float)
            stable = runs['stable'][row].astype(bool).all(axis=-1)
            y = np.nanmean(np.where(np.isfinite(iae), iae, np.nan), axis=-1)
            ax.scatter(x[stable], y[stable], s=14, c=colour, marker='o',
                       label=f'{label}, stable ({int(stable.sum())}/{stable.size})')
            ax.scatter(x[~stable], y[~stable], s=30, c=colour, marker='x',
                       label=f'{label}, not stable ({int((~stable).sum())})')
        ax.set_xlabel(name)
        ax.set_ylabel('held-out IAE, mean over seeds [m s]')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle('tune: defaults and pick on the held-out plants')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name
