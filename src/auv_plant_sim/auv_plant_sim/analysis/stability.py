"""``auv-servo stability``: critical thruster lag of the linearised loop over a k x q grid.

Writes ``DIR/critical_tau.csv`` (one row per grid point: ``k_per_s``, ``q_m2_s5``,
``critical_tau_s``, the first lag at which the loop is unstable, and ``unstable_bands_s``,
every interval of lag where it is, as ``start-end`` separated by ``;``: the loop can be
stable again above its critical tau), ``DIR/stability.json`` (the spec and the table) and
``DIR/critical_tau.png`` (a map over k x q, or a line over k or q alone). With
``--overlay SWEEP_DIR`` it also draws the analytic boundary over the nonlinear sweep's map
``SWEEP_DIR/points.parquet`` (columns ``plant.tau``, ``controller.eta`` / ``controller.phi``
or ``estimator.process_noise``, ``fraction_stable``) into ``DIR/overlay.png`` with the
unstable bands, and lists the points where the two verdicts differ (linearised: stable
outside every band). The analysis itself is :mod:`linear_analysis`.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from auv_msgs_util.errors import UserError
from auv_plant_sim.scenario.model import SECTIONS, Scenario, load_scenario
from auv_plant_sim.analysis.linear import (boundary_label, critical_tau_of, format_bands, in_bands,
                                           unstable_bands, unstable_bands_grid, with_overrides)
from auv_plant_sim.analysis.stability_args import add_arguments as add_arguments  # re-exported

K_FIELDS = ('controller.eta', 'controller.phi')
Q_FIELD = 'estimator.process_noise'


def parse_values(option: str, text: str) -> list[float]:
    """``V1,V2,...``, ``LO:HI:N`` (linear) or ``LO:HI:N:log`` (geometric), all > 0."""
    allowed = f'{option} = {text!r} is not allowed: use V1,V2,... or LO:HI:N or LO:HI:N:log'
    try:
        if ':' in text:
            parts = text.split(':')
            if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3] != 'log'):
                raise ValueError
            lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
            if n < 1 or not lo <= hi:
                raise ValueError
            values = list((np.geomspace if len(parts) == 4 else np.linspace)(lo, hi, n))
        else:
            values = [float(v) for v in text.split(',')]
    except ValueError:
        raise UserError(allowed) from None
    if not values or not all(math.isfinite(v) and v > 0.0 for v in values):
        raise UserError(f'{option} = {text!r} is not allowed: values must be > 0 and finite')
    return [float(v) for v in values]


def _write_table(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open('w', newline='') as fh:
        writer = csv.DictWriter(fh, fieldnames=['k_per_s', 'q_m2_s5', 'critical_tau_s',
                                                'unstable_bands_s'])
        writer.writeheader()
        writer.writerows(rows)


def _plot_grid(path: Path, ks: list[float], qs: list[float], tc: np.ndarray,
               title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 5))
    shown = np.where(np.isfinite(tc), tc, np.nan)
    if len(ks) > 1 and len(qs) > 1:
        mesh = ax.pcolormesh(qs, ks, shown, shading='nearest', cmap='viridis')
        fig.colorbar(mesh, ax=ax, label=r'critical $\tau$ [s]')
        cs = ax.contour(qs, ks, shown, levels=[0.5, 1.0, 1.1], colors='w', linewidths=0.8)
        ax.clabel(cs, fmt='%.1f s', fontsize=7)
        ax.set_xscale('log')
        ax.set_xlabel(r'estimator process noise q [m$^2$/s$^5$]')
        ax.set_ylabel(r'boundary-layer gain k = $\eta/\phi$ [1/s]')
    elif len(qs) > 1:
        ax.plot(qs, shown[0], 'o-')
        ax.set_xscale('log')
        ax.set_xlabel(r'estimator process noise q [m$^2$/s$^5$]')
        ax.set_ylabel(r'critical $\tau$ [s]')
        ax.fill_between(qs, 0, shown[0], alpha=0.15, label='linearly stable')
        ax.legend()
    else:
        ax.plot(ks, shown[:, 0], 'o-')
        ax.set_xlabel(r'boundary-layer gain k = $\eta/\phi$ [1/s]')
        ax.set_ylabel(r'critical $\tau$ [s]')
        ax.fill_between(ks, 0, shown[:, 0], alpha=0.15, label='linearly stable')
        ax.legend()
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def read_points(sweep_dir: Path) -> dict[str, np.ndarray]:
    """Columns of ``SWEEP_DIR/points.parquet`` as float arrays."""
    path = sweep_dir / 'points.parquet'
    if not path.is_file():
        raise UserError(f'--overlay {str(sweep_dir)!r} is not allowed: {path} does not exist')
    import pyarrow.parquet as pq
    try:
        table = pq.read_table(path)
    except Exception as exc:  # any unreadable file is the user's input
        raise UserError(f'--overlay: {path} is not a readable Parquet file: '
                         f'{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}'
                         ) from None
    out = {}
    for name in table.column_names:
        try:
            out[name] = np.asarray(table.column(name).to_numpy(zero_copy_only=False),
                                   dtype=float)
        except (TypeError, ValueError):
            continue
    return out


def overlay(sc: Scenario, sweep_dir: Path, out_dir: Path, *, perfect_state: bool,
            tau_max: float) -> dict[str, Any]:
    """Analytic boundary over a sweep's ``plant.tau`` x (k or q) map; returns a summary."""
    cols = read_points(sweep_dir)
    for need in ('plant.tau', 'fraction_stable'):
        if need not in cols:
            raise UserError(f'--overlay: {sweep_dir}/points.parquet has no column {need!r}')
    fields = [c for c in cols if c.split('.')[0] in SECTIONS and '.' in c]
    swept = [c for c in fields if len(np.unique(cols[c])) > 1 and c != 'plant.tau']
    axis_k = [c for c in swept if c in K_FIELDS]
    axis_q = [c for c in swept if c == Q_FIELD]
    other = [c for c in swept if c not in K_FIELDS and c != Q_FIELD]
    if other or bool(axis_k) == bool(axis_q):
        raise UserError('--overlay needs a sweep over plant.tau and either k (controller.eta '
                         f'and/or controller.phi) or {Q_FIELD}; this one sweeps '
                         + (', '.join(['plant.tau'] + swept)))
    for c in fields:       # fixed fields of the sweep apply to the analysed scenario
        if c not in swept and c != 'plant.tau':
            section, name = c.split('.', 1)
            base = getattr(sc, section)
            if base is not None:
                sc = sc.replace(**{section: base.replace(**{name: float(cols[c][0])})})
    tau, frac = cols['plant.tau'], cols['fraction_stable']
    if axis_k:
        eta = cols.get('controller.eta', np.full_like(tau, float(sc.controller.eta)))
        phi = cols.get('controller.phi', np.full_like(tau, float(sc.controller.phi)))
        x, xlabel, key = eta / phi, r'k = $\eta/\phi$ [1/s]', 'k'
    else:
        x, xlabel, key = cols[Q_FIELD], r'q [m$^2$/s$^5$]', 'q'
    xs = np.unique(x)
    bands = [unstable_bands(sc, perfect_state=perfect_state, tau_max=tau_max,
                            **{key: float(v)}) for v in xs]
    tc = np.array([critical_tau_of(b) for b in bands])
    at = np.searchsorted(xs, x)
    tc_at = tc[at]
    # the linearised verdict at each point: stable outside every unstable band (the loop
    # may be stable again above its critical tau)
    analytic = np.array([not in_bands(t, bands[i]) for t, i in zip(tau, at)])
    nonlinear = frac >= 0.5
    # a point the sweep could not decide (half its seeds or more undetermined: too short a
    # run) is compared with nothing; a sweep from before the verdict has no such column
    undecided = cols.get('fraction_undetermined', np.zeros_like(frac)) >= 0.5
    differ = [dict(tau_s=float(t), **{key: float(v)}, fraction_stable=float(f),
                   critical_tau_s=float(c))
              for t, v, f, c, a, n, u in zip(tau, x, frac, tc_at, analytic, nonlinear, undecided)
              if a != n and not u]
    undetermined = [dict(tau_s=float(t), **{key: float(v)}, critical_tau_s=float(c))
                    for t, v, c, u in zip(tau, x, tc_at, undecided) if u]
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 5))
    taus = np.unique(tau)
    if len(xs) * len(taus) == len(tau):
        grid = np.full((len(taus), len(xs)), np.nan)
        grid[np.searchsorted(taus, tau), np.searchsorted(xs, x)] = frac
        mesh = ax.pcolormesh(xs, taus, grid, shading='nearest', cmap='RdYlGn', vmin=0, vmax=1)
    else:
        mesh = ax.scatter(x, tau, c=frac, cmap='RdYlGn', vmin=0, vmax=1, s=40)
    fig.colorbar(mesh, ax=ax, label='fraction of seeds stable (nonlinear sweep)')
    ax.plot(xs, np.where(np.isfinite(tc), tc, np.nan), 'k-', lw=2, label=boundary_label(sc))
    top = float(taus.max() + 0.05 * np.ptp(taus))
    segments = [(v, lo, min(hi, top)) for v, b in zip(xs, bands) for lo, hi in b]
    if segments:
        ax.vlines([v for v, _, _ in segments], [lo for _, lo, _ in segments],
                  [hi for _, _, hi in segments], colors='k', lw=5, alpha=0.35,
                  label='linearised: unstable bands of tau')
    ax.scatter([d[key] for d in differ], [d['tau_s'] for d in differ], marker='x', c='k',
               s=30, label='verdicts differ')
    if undetermined:
        ax.scatter([d[key] for d in undetermined], [d['tau_s'] for d in undetermined],
                   marker='s', facecolors='none', edgecolors='0.3', s=60,
                   label='undetermined (longer sweep --duration)')
    if key == 'q':
        ax.set_xscale('log')
    ax.set_xlabel(xlabel)
    ax.set_ylabel(r'thruster lag $\tau$ [s]')
    ax.set_ylim(taus.min() - 0.05 * np.ptp(taus), taus.max() + 0.05 * np.ptp(taus))
    ax.legend(fontsize=8)
    ax.set_title(f'{sc.name}: nonlinear sweep vs linearised boundary', fontsize=9)
    fig.tight_layout()
    fig.savefig(out_dir / 'overlay.png', dpi=110)
    plt.close(fig)
    return dict(sweep_dir=str(sweep_dir), axis=key, points=int(len(tau)),
                boundary={f'{v:g}': float(c) for v, c in zip(xs, tc)},
                unstable_bands_s={f'{v:g}': [[lo, hi if math.isfinite(hi) else 'inf']
                                             for lo, hi in b] for v, b in zip(xs, bands)},
                differ_count=len(differ), differ=differ,
                undetermined_count=len(undetermined), undetermined=undetermined)


def _sweep_scenario(sweep_dir: str | None) -> str | None:
    """The scenario a sweep ran (``summary.json``: ``spec.scenario`` or ``scenario``), if any."""
    if not sweep_dir:
        return None
    try:
        doc = json.loads((Path(sweep_dir) / 'summary.json').read_text())
    except (OSError, ValueError):
        return None
    spec = doc.get('spec') if isinstance(doc, dict) else None
    for where in (spec, doc):
        if isinstance(where, dict) and isinstance(where.get('scenario'), str):
            return where['scenario']
    return None


def run(args: argparse.Namespace) -> int:
    """Run ``auv-servo stability``; returns the exit status."""
    ks = parse_values('--k', args.k) if args.k else None
    qs = parse_values('--q', args.q) if args.q else None
    if not (math.isfinite(args.tau_max) and args.tau_max > 0.0):
        raise UserError(f'--tau-max = {args.tau_max} is not allowed: must be > 0 (s)')
    sc = load_scenario(args.scenario or _sweep_scenario(args.overlay) or 'paper_step')
    if args.perfect_state and qs is not None:
        raise UserError('--q is not allowed with --perfect-state (there is no filter)')
    if sc.estimator is None and qs is not None:
        raise UserError(f'--q is not allowed: scenario {sc.name!r} has no estimator')
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    k_axis = ks or [float(sc.controller.eta) / float(sc.controller.phi)]
    q_axis = qs or [float(sc.estimator.process_noise) if sc.estimator is not None
                    and not args.perfect_state else math.nan]
    grid = unstable_bands_grid(sc, ks, qs, perfect_state=args.perfect_state,
                               tau_max=args.tau_max)
    tc = np.array([[critical_tau_of(b) for b in row] for row in grid], dtype=float)
    points = [(k, q, grid[i][j]) for i, k in enumerate(k_axis) for j, q in enumerate(q_axis)]
    rows = [dict(k_per_s=k, q_m2_s5=q, critical_tau_s=critical_tau_of(b),
                 unstable_bands_s='' if b is None else ';'.join(
                     f'{lo:.6g}-{hi:.6g}' for lo, hi in b))
            for k, q, b in points]
    _write_table(out / 'critical_tau.csv', rows)
    state = 'perfect state' if args.perfect_state else 'Kalman filter'
    title = (f'{sc.name}: critical thruster lag of the linearised loop\n({state}; '
             f'plant {sc.plant_rate_hz:g} Hz, sonar {sc.sonar_rate_hz:g} Hz, '
             f'control {sc.control_rate_hz:g} Hz)')
    _plot_grid(out / 'critical_tau.png', k_axis, q_axis, tc, title)
    summary: dict[str, Any] = dict(
        scenario=sc.name, perfect_state=args.perfect_state, tau_max_s=args.tau_max,
        rates_hz=dict(plant=sc.plant_rate_hz, sonar=sc.sonar_rate_hz,
                      control=sc.control_rate_hz),
        k_per_s=k_axis, q_m2_s5=q_axis,
        critical_tau_s=[[r if math.isfinite(r) else str(r) for r in row] for row in tc.tolist()],
        unstable_bands_s=[None if b is None else
                          [[lo, hi if math.isfinite(hi) else 'inf'] for lo, hi in b]
                          for _, _, b in points])
    for row, (_, _, b) in zip(rows, points):
        q_text = (f"q = {row['q_m2_s5']:8.4g} m^2/s^5" if math.isfinite(row['q_m2_s5'])
                  else 'perfect state')
        bands_text = ('no equilibrium' if b is None
                      else 'unstable for tau in ' + format_bands(b))
        print(f"k = {row['k_per_s']:8.4g} 1/s   {q_text}   "
              f"critical tau = {row['critical_tau_s']:.4f} s; {bands_text}")
    if args.overlay:
        base = with_overrides(sc, perfect_state=args.perfect_state)
        summary['overlay'] = overlay(base, Path(args.overlay), out,
                                     perfect_state=args.perfect_state, tau_max=args.tau_max)
        o = summary['overlay']
        print(f"overlay: {o['points']} sweep points, {o['differ_count']} where the nonlinear "
              f"verdict (fraction_stable >= 0.5) differs from the linearised one"
              + (f", {o['undetermined_count']} undetermined (not compared: rerun the sweep "
                 'with a longer --duration)' if o['undetermined_count'] else ''))
    (out / 'stability.json').write_text(json.dumps(summary, indent=2) + '\n')
    print(f'wrote {out}/critical_tau.csv, critical_tau.png, stability.json'
          + (', overlay.png' if args.overlay else ''))
    return 0
