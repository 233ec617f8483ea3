"""The thruster models' evidence: what a thruster other than the predictor's first-order lag
costs the lag-compensated loop, and each model's stability over the nominal lag.

``python tools/thruster_evidence.py`` runs the ensembles (:data:`SEEDS` seeds each, a few CPU
minutes), writes :data:`SUMMARY` and renders its tables into the marked blocks of
:data:`PAGE`; ``--render`` only re-renders the page from the committed summary and ``--check``
exits 1 when the page differs from that rendering. ``tests/test_evidence_pages.py`` checks
the page against the summary (fast), ``tests/test_thruster_models.py`` the summary against a
fresh run with its claims (evidence).

Every run: the ``beyond_lag_tau1`` setting (the paper step, -4 ft/s current, +-0.5 ft sonar
noise, 20 Hz sonar and control) for :data:`DURATION_S` s, its lag estimate and observer state
off, so the controller's predictor is the fixed first-order lag ``thruster_tau_hat``.
Settling: the scenario metrics' settling time (noise-floor band); late peak-to-peak over the
last :data:`LATE_WINDOW_S` s; a run is stable when that peak-to-peak is at most
:data:`STABLE_P2P_M` m.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import evidence_block  # the block rewrite and command line of every evidence tool

REPO = Path(__file__).resolve().parents[1]
PAGE = Path('docs/thruster_models.md')
SUMMARY = Path('docs/thruster_models.json')
SEEDS = 32
DURATION_S = 120.0
LATE_WINDOW_S = 10.0
STABLE_P2P_M = 0.5
#: The compensated loop's nominal lag [s] (plant ``tau`` and ``thruster_tau_hat``).
TAU_S = 1.0
#: The plants of the mismatch table: plant overrides of the base scenario.
PLANTS: dict[str, dict[str, Any]] = {
    'first_order': {},
    'zero_order': dict(thruster_model='zero_order', tau=0.0),
    'yoerger': dict(thruster_model='yoerger'),
    'bessa': dict(thruster_model='bessa'),
    'deadband 50 rad/s': dict(deadband=50.0),
    'reverse ratio 0.5': dict(reverse_thrust_ratio=0.5),
    'rate limit 2 m/s^3': dict(thrust_rate_limit=2.0),
    'rate limit 0.5 m/s^3': dict(thrust_rate_limit=0.5),
}
#: The stability map: the models with a lag, over the nominal lag ``tau`` [s].
MAP_MODELS = ('first_order', 'yoerger', 'bessa')
MAP_TAUS = (0.25, 0.5, 1.0, 2.0, 4.0)
BLOCK = 'thruster-evidence'
BEGIN, END = evidence_block.markers(BLOCK)


def base_scenario() -> Any:
    """The scenario every run varies (see the module docstring)."""
    from auv_plant_sim.scenario.model import load_scenario
    base = load_scenario('beyond_lag_tau1')
    ctl = base.controller.replace(thruster_tau_adaptive=False, observer_state=False)
    return dataclasses.replace(base, duration_s=DURATION_S, controller=ctl)


def ensemble(sc: Any) -> dict[str, float]:
    """:data:`SEEDS` seeds of ``sc``: the fractions settled and stable, the settling time
    [s] (mean and sd over the settled runs, NaN if none) and the late peak-to-peak [m]."""
    from auv_plant_sim.metrics.run import scenario_metrics
    from auv_plant_sim.sim.engine import simulate
    r = simulate(sc, (SEEDS,), record=('x',), seed=list(range(1, SEEDS + 1)))
    x = np.moveaxis(np.asarray(r.history('x')), 0, -1)
    m = scenario_metrics(sc, np.asarray(r.t), x, late_window=LATE_WINDOW_S)
    ts = np.asarray(m['settling_time_s'], dtype=float)
    p2p = np.asarray(m['late_p2p'], dtype=float)
    settled = np.isfinite(ts)
    stable = np.isfinite(p2p) & (p2p <= STABLE_P2P_M)
    return {'settled': float(settled.mean()), 'stable': float(stable.mean()),
            'settling_mean_s': float(ts[settled].mean()) if settled.any() else math.nan,
            'settling_sd_s': float(ts[settled].std()) if settled.any() else math.nan,
            'p2p_mean_m': float(np.nanmean(p2p)), 'p2p_sd_m': float(np.nanstd(p2p))}


def run() -> dict[str, Any]:
    """The mismatch table (each plant, with and without compensation) and the stability map
    (fraction stable per model, nominal lag and law)."""
    base = base_scenario()
    paper = base.controller.replace(thruster_tau_hat=0.0)
    table = []
    for name, changes in PLANTS.items():
        plant = base.plant.replace(**changes)
        row: dict[str, Any] = {'plant': name}
        for law, ctl in (('compensated', base.controller), ('paper', paper)):
            row[law] = ensemble(dataclasses.replace(base, plant=plant, controller=ctl))
        table.append(row)
    stability = []
    for model in MAP_MODELS:
        for tau in MAP_TAUS:
            plant = base.plant.replace(thruster_model=model, tau=tau)
            comp = base.controller.replace(thruster_tau_hat=tau)
            stability.append({'model': model, 'tau_s': tau, **{
                law: ensemble(dataclasses.replace(base, plant=plant, controller=ctl))['stable']
                for law, ctl in (('compensated', comp), ('paper', paper))}})
    return {'seeds': SEEDS, 'duration_s': DURATION_S, 'late_window_s': LATE_WINDOW_S,
            'stable_p2p_m': STABLE_P2P_M, 'tau_s': TAU_S, 'mismatch': table,
            'stability': stability}


def _cell(s: dict[str, float]) -> str:
    ts = ('never' if math.isnan(s['settling_mean_s']) else
          f"{s['settling_mean_s']:.1f} ± {s['settling_sd_s']:.1f}")
    return (f"{s['settled']:.2f} | {ts} | {s['p2p_mean_m']:.3f} ± {s['p2p_sd_m']:.3f} | "
            f"{s['stable']:.2f}")


def render(summary: dict[str, Any]) -> str:
    """The page's block: the mismatch table and the stability map, from ``summary``."""
    lines = [f"{summary['seeds']} seeds (1 .. {summary['seeds']}) x {summary['duration_s']:g} s "
             f"each; late window the last {summary['late_window_s']:g} s; stable: late "
             f"peak-to-peak <= {summary['stable_p2p_m']:g} m. Compensated: "
             f"`thruster_tau_hat = {summary['tau_s']:g} s` (a first-order predictor); paper: "
             '`thruster_tau_hat = 0`.', '',
             '| plant | law | settled | settling time [s] | late p2p [m] | stable |',
             '|---|---|---|---|---|---|']
    for row in summary['mismatch']:
        for law in ('compensated', 'paper'):
            lines.append(f"| {row['plant']} | {law} | {_cell(row[law])} |")
    lines += ['', 'Fraction of seeds stable, by nominal lag `tau` (compensated with '
              '`thruster_tau_hat = tau`):', '',
              '| model | ' + ' | '.join(f'tau {t:g} s' for t in MAP_TAUS) + ' |',
              '|---|' + '---|' * len(MAP_TAUS)]
    for model in MAP_MODELS:
        cells = {r['tau_s']: r for r in summary['stability'] if r['model'] == model}
        lines.append(f'| {model} | ' + ' | '.join(
            f"{cells[t]['compensated']:.2f} (paper {cells[t]['paper']:.2f})"
            for t in MAP_TAUS) + ' |')
    return '\n'.join(lines)


def rewrite(text: str, summary: dict[str, Any]) -> str:
    """``text`` with the block between :data:`BEGIN` and :data:`END` rendered anew."""
    return evidence_block.rewrite_block(text, BLOCK, render(summary))


def main(argv: Sequence[str] | None = None) -> int:
    return evidence_block.main(argv, doc=__doc__, run=run, rewrite=rewrite, page=REPO / PAGE,
                               summary=REPO / SUMMARY)


if __name__ == '__main__':
    sys.exit(main())
