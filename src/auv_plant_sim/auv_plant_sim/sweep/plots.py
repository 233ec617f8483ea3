"""Plots of an ``auv-servo sweep``: heat maps of a 2-D grid with the stable / unstable boundary
(where half the seeds stay stable) and the undetermined points hatched (half the seeds or
more undetermined: the runs were too short to decide), line plots with +-1 sd bands for a 1-D
grid (undetermined points marked on each panel)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from auv_plant_sim.scenario.model import Scenario

#: A point is drawn as undetermined when at least this fraction of its seeds is.
UNDETERMINED_SHOWN = 0.5
#: (column, colour-bar / axis label) of the plotted point metrics.
PLOTTED = (('fraction_stable', 'fraction of seeds stable'),
           ('fraction_undetermined', 'fraction of seeds undetermined'),
           ('late_p2p_m_mean', 'late-window p2p position [m]'),
           ('settling_time_s_mean', 'settling time of settled runs [s]'),
           ('late_propeller_std_rad_s_mean', 'late propeller std [rad/s]'),
           ('final_error_m_mean', 'final error [m]'))


def _edges(values: np.ndarray) -> np.ndarray:
    if values.size == 1:
        return np.array([values[0] - 0.5, values[0] + 0.5])
    mid = 0.5 * (values[1:] + values[:-1])
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])


def plot_sweep(points: Any, spec: Any, scenario: Scenario, out: Path,
               overlay: Callable[..., None] | None = None) -> list[str]:
    """Write the plots that fit the sweep's shape into ``out``; return their file names.

    Only numeric grids without random fields are plotted (2-D: heat maps, 1-D: line plots).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    grid = [(name, values) for name, values in spec.grid]
    if spec.random or not grid or len(grid) > 2 \
            or any(isinstance(v, str) for _, values in grid for v in values):
        return []
    cols = {name: points.column(name).to_numpy(zero_copy_only=False)
            for name in points.column_names}
    files: list[str] = []
    if len(grid) == 1:
        (name, values), = grid
        x = cols[name].astype(float)
        order = np.argsort(x)
        fig, axes = plt.subplots(len(PLOTTED), 1, figsize=(6, 2.2 * len(PLOTTED)), sharex=True)
        und = cols['fraction_undetermined'][order] >= UNDETERMINED_SHOWN
        for ax, (col, label) in zip(axes, PLOTTED):
            y = cols[col][order]
            ax.plot(x[order], y, 'o-')
            if und.any():
                ax.plot(x[order][und], y[und], 's', mfc='none', mec='0.4', ms=9,
                        label='undetermined (longer --duration)')
            sd_col = col[:-5] + '_sd' if col.endswith('_mean') else None
            if sd_col in cols:
                sd = cols[sd_col][order]
                ax.fill_between(x[order], y - sd, y + sd, alpha=0.25, label='+-1 sd')
            if und.any() or sd_col in cols:
                ax.legend(loc='best', fontsize=7)
            ax.set_ylabel(label, fontsize=8)
            ax.grid(alpha=0.3)
        if np.all(x > 0) and x.max() >= 100 * x.min():   # e.g. a process-noise decade sweep
            axes[-1].set_xscale('log')
        axes[-1].set_xlabel(name)
        fig.suptitle(f'{scenario.name}: {spec.seeds} seeds, {scenario.duration_s:g} s')
        fig.tight_layout()
        fig.savefig(out / 'lines.png', dpi=110)
        plt.close(fig)
        return ['lines.png']
    (xn, xv), (yn, yv) = grid
    xs, ys = np.array(sorted(xv), dtype=float), np.array(sorted(yv), dtype=float)
    xi = np.searchsorted(xs, cols[xn].astype(float))
    yi = np.searchsorted(ys, cols[yn].astype(float))
    stable = np.full((ys.size, xs.size), np.nan)
    stable[yi, xi] = cols['fraction_stable']
    undetermined = np.zeros((ys.size, xs.size))
    undetermined[yi, xi] = cols['fraction_undetermined'] >= UNDETERMINED_SHOWN
    # the boundary runs between decided points only (an undetermined point is not unstable)
    decided = np.where(undetermined > 0, np.nan, stable)
    boundary = (xs.size > 1 and ys.size > 1 and bool(np.isfinite(decided).any())
                and np.nanmin(decided) < 0.5 < np.nanmax(decided))
    # a positive axis spanning >= 2 decades (e.g. process noise) is drawn on a log scale
    logs = [bool(v.size > 1 and np.all(v > 0) and v.max() >= 100 * v.min()) for v in (xs, ys)]
    edges = [10 ** _edges(np.log10(v)) if lg else _edges(v) for v, lg in zip((xs, ys), logs)]
    for col, label in PLOTTED:
        z = np.full((ys.size, xs.size), np.nan)
        z[yi, xi] = cols[col]
        fig, ax = plt.subplots(figsize=(6.4, 4.8))
        mesh = ax.pcolormesh(*edges, np.ma.masked_invalid(z), shading='flat',
                             cmap='RdYlGn' if col == 'fraction_stable' else 'viridis',
                             **(dict(vmin=0.0, vmax=1.0) if col.startswith('fraction') else {}))
        fig.colorbar(mesh, ax=ax, label=label)
        if boundary:
            ax.contour(xs, ys, np.ma.masked_invalid(decided), levels=[0.5], colors='k',
                       linewidths=2)
            ax.plot([], [], 'k-', lw=2, label='nonlinear: half the seeds stable')
        if undetermined.any():   # too short to decide: grey on the stable map, hatched
            from matplotlib.patches import Rectangle
            grey = col == 'fraction_stable'
            for j, i in zip(*np.nonzero(undetermined)):
                ax.add_patch(Rectangle((edges[0][i], edges[1][j]),
                                       edges[0][i + 1] - edges[0][i],
                                       edges[1][j + 1] - edges[1][j], hatch='//',
                                       facecolor='0.75' if grey else 'none', edgecolor='0.2',
                                       lw=0.0))
            ax.add_patch(Rectangle((edges[0][0], edges[1][0]), 0, 0, hatch='//',   # legend
                                   facecolor='0.75' if grey else 'none', edgecolor='0.2',
                                   lw=0.0, label='undetermined (longer --duration)'))
        if overlay is not None:
            overlay(ax, scenario, xn, xs, yn, ys)
        ax.set_xlabel(xn)
        ax.set_ylabel(yn)
        if logs[0]:
            ax.set_xscale('log')
        if logs[1]:
            ax.set_yscale('log')
        ax.set_title(f'{scenario.name}: {label}\n{spec.seeds} seeds, {scenario.duration_s:g} s'
                     ', black line: stable/unstable boundary', fontsize=9)
        handles, _ = ax.get_legend_handles_labels()
        if handles:
            ax.legend(loc='best', fontsize=7)
        fig.tight_layout()
        name = f'map_{col}.png'
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)
    return files
