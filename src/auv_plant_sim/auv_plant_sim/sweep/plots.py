"""Plots of an ``auv-servo sweep``: heat maps of a 2-D grid with the stable / unstable boundary
(where half the seeds stay stable) and the undetermined points hatched (half the seeds or
more undetermined: the runs were too short to decide), line plots with +-1 sd bands for a 1-D
grid (undetermined points marked on each panel). Axes carry the swept field's unit
(:func:`field_unit`), colour bars and panels the metric's (:func:`metric_unit`, from
:mod:`auv_plant_sim.metrics.schema`); legends sit outside the data."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from auv_plant_sim.metrics.schema import SCHEMA
from auv_plant_sim.scenario.model import Scenario

__all__ = ['plot_sweep', 'sweep_figures', 'field_unit', 'metric_unit', 'axis_label',
           'FIELD_UNITS', 'PLOTTED', 'UNDETERMINED_SHOWN']

#: A point is drawn as undetermined when at least this fraction of its seeds is.
UNDETERMINED_SHOWN = 0.5
#: (column, colour-bar / axis label without its unit) of the plotted point metrics.
PLOTTED = (('fraction_stable', 'fraction of seeds stable'),
           ('fraction_undetermined', 'fraction of seeds undetermined'),
           ('late_p2p_m_mean', 'late-window p2p position'),
           ('settling_time_s_mean', 'settling time of settled runs'),
           ('late_propeller_std_rad_s_mean', 'late propeller std'),
           ('final_error_m_mean', 'final error'))

_PROBABILITY = '1'
#: SI unit of a swept ``SECTION.FIELD`` (the unit its validator names); ``scenario.*`` fields
#: carry theirs as a name suffix (:func:`field_unit`).
FIELD_UNITS: dict[str, str] = {
    **{f'plant.{k}': u for k, u in (
        ('alpha', '1/m'), ('beta', 'm/(s^2 (rad/s)^2)'), ('current', 'm/s'), ('tau', 's'),
        ('max_propeller_speed', 'rad/s'), ('mass', 'kg'), ('deadband', 'rad/s'),
        ('thrust_rate_limit', 'm/s^3'), ('thruster_reference_speed', 'rad/s'))},
    **{f'controller.{k}': u for k, u in (
        ('lambda1', '1/s'), ('lambda2', '1/s^2'), ('eta', 'm/s^2'), ('phi', 'm/s'),
        ('z_limit', 'm s'), ('alpha_hat', '1/m'), ('beta_hat', 'm/(s^2 (rad/s)^2)'),
        ('current_hat', 'm/s'), ('max_propeller_speed', 'rad/s'), ('min_standoff', 'm'),
        ('max_standoff', 'm'), ('setpoint_rate_limit', 'm/s'), ('thruster_tau_hat', 's'),
        ('thrust_rolloff', 's'), ('observer_process_noise', 'm^2/s^5'),
        ('observer_measurement_noise', 'm^2'), ('latency_horizon_s', 's'))},
    **{f'estimator.{k}': u for k, u in (
        ('process_noise', 'm^2/s^5'), ('measurement_noise', 'm^2'), ('gate_threshold', '1'),
        ('min_range', 'm'), ('max_range', 'm'), ('max_return_variance', 'm^2'),
        ('multipath_rate_tolerance', 'm/s'), ('multipath_hold_s', 's'))},
    **{f'sonar.{k}': u for k, u in (
        ('target_position', 'm'), ('noise_amplitude', 'm'), ('spike_probability', _PROBABILITY),
        ('spike_min', 'm'), ('spike_max', 'm'), ('dropout_probability', _PROBABILITY),
        ('dropout_duration', 's'), ('bad_value_probability', _PROBABILITY),
        ('stamp_disorder_probability', _PROBABILITY), ('min_range', 'm'), ('max_range', 'm'),
        ('field_of_view', 'rad'), ('variance_per_m', 'm^2/m'), ('low_quality_noise', 'm'),
        ('multipath_range', 'm'), ('latency', 's'), ('latency_jitter', 's'))},
}
_SUFFIX_UNITS = (('_hz', 'Hz'), ('_s', 's'), ('_m', 'm'))


def field_unit(name: str) -> str:
    """SI unit of the swept field ``name`` (``SECTION.FIELD``): :data:`FIELD_UNITS`, else a
    ``scenario.*_s`` / ``_m`` / ``_hz`` suffix; ``''`` when not known (a count, or unlisted)."""
    if name in FIELD_UNITS:
        return FIELD_UNITS[name]
    if name.startswith('scenario.'):
        for suffix, unit in _SUFFIX_UNITS:
            if name.endswith(suffix):
                return unit
    return ''


def metric_unit(column: str) -> str:
    """SI unit of a ``points.parquet`` column: ``fraction_<name>`` is ``'1'``, ``<name>_mean``
    and ``<name>_sd`` carry the unit of ``<name>`` in the run-metrics schema; ``''`` if not
    known."""
    if column.startswith('fraction_'):
        return '1'
    for suffix in ('_mean', '_sd'):
        if column.endswith(suffix):
            column = column[:-len(suffix)]
    q = SCHEMA.get(column)
    return q.unit if q is not None else ''


def axis_label(text: str, unit: str) -> str:
    """``'text [unit]'`` (``text`` alone without a unit)."""
    return f'{text} [{unit}]' if unit else text


def _outside_legend(ax: Any, below: bool = False) -> None:
    if not ax.get_legend_handles_labels()[0]:
        return
    if below:       # under the axes (the colour bar holds the right)
        ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.14), fontsize=7, ncol=2,
                  facecolor='0.75', edgecolor='none', framealpha=1.0)   # shows a white line
    else:
        ax.legend(loc='upper left', bbox_to_anchor=(1.02, 1.0), fontsize=7, borderaxespad=0.0)


def _edges(values: np.ndarray) -> np.ndarray:
    if values.size == 1:
        return np.array([values[0] - 0.5, values[0] + 0.5])
    mid = 0.5 * (values[1:] + values[:-1])
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])


def plottable(spec: Any) -> bool:
    """Whether :func:`plot_sweep` draws anything for ``spec``: a numeric grid of one or two
    fields without random fields."""
    grid = list(spec.grid)
    return not spec.random and 0 < len(grid) <= 2 and not any(
        isinstance(v, str) for _, values in grid for v in values)


def import_pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (imported once: about half a
    second the first time, which a sweep with a ``--jobs`` pool spends while the pool's fork
    server starts, on the core that is idle then)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_sweep(points: Any, spec: Any, scenario: Scenario, out: Path,
               overlay: Callable[..., None] | None = None) -> list[str]:
    """Write the plots that fit the sweep's shape into ``out``; return their file names.

    Only numeric grids without random fields are plotted (2-D: heat maps, 1-D: line plots).
    """
    figs = sweep_figures(points, spec, scenario, overlay)
    import matplotlib.pyplot as plt
    for name, fig in figs.items():
        fig.tight_layout()
        fig.savefig(out / name, dpi=110, bbox_inches='tight')
        plt.close(fig)
    return list(figs)


def sweep_figures(points: Any, spec: Any, scenario: Scenario,
                  overlay: Callable[..., None] | None = None) -> dict[str, Any]:
    """The figures of :func:`plot_sweep` by file name (``points``: the points table)."""
    if not plottable(spec):
        return {}
    plt = import_pyplot()
    grid = [(name, values) for name, values in spec.grid]
    cols = {name: points.column(name).to_numpy(zero_copy_only=False)
            for name in points.column_names}
    figs: dict[str, Any] = {}
    if len(grid) == 1:
        (name, values), = grid
        x = cols[name].astype(float)
        order = np.argsort(x)
        fig, axes = plt.subplots(len(PLOTTED), 1, figsize=(7.5, 2.2 * len(PLOTTED)),
                                 sharex=True)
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
            ax.set_ylabel(axis_label(label, metric_unit(col)), fontsize=8)
            ax.grid(alpha=0.3)
        if np.all(x > 0) and x.max() >= 100 * x.min():   # e.g. a process-noise decade sweep
            axes[-1].set_xscale('log')
        handles: dict[str, Any] = {}     # one legend for the panels, right of the top one
        for ax in axes:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                handles.setdefault(lab, h)
        if handles:
            axes[0].legend(list(handles.values()), list(handles), loc='upper left',
                           bbox_to_anchor=(1.02, 1.0), fontsize=7, borderaxespad=0.0)
        axes[-1].set_xlabel(axis_label(name, field_unit(name)))
        fig.suptitle(f'{scenario.name}: {spec.seeds} seeds, {scenario.duration_s:g} s')
        figs['lines.png'] = fig
        return figs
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
        fig, ax = plt.subplots(figsize=(6.4, 5.2))
        lo, hi = (0.0, 1.0) if col.startswith('fraction') else (None, None)
        mesh = ax.pcolormesh(*edges, np.ma.masked_invalid(z), shading='flat',
                             cmap='RdYlGn' if col == 'fraction_stable' else 'viridis',
                             vmin=lo, vmax=hi)
        fig.colorbar(mesh, ax=ax, label=axis_label(label, metric_unit(col)))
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
        ax.set_xlabel(axis_label(xn, field_unit(xn)))
        ax.set_ylabel(axis_label(yn, field_unit(yn)))
        if logs[0]:
            ax.set_xscale('log')
        if logs[1]:
            ax.set_yscale('log')
        ax.set_title(f'{scenario.name}: {label}\n{spec.seeds} seeds, {scenario.duration_s:g} s'
                     ', black line: stable/unstable boundary', fontsize=9)
        _outside_legend(ax, below=True)
        figs[f'map_{col}.png'] = fig
    return figs
