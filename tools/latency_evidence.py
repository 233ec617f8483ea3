"""The sonar latency evidence: the compensated, uncompensated and zero-latency loops of
``sonar_latency`` over seeds, the simulated verdicts without jitter and the linear critical
latency per gain.

``python tools/latency_evidence.py`` runs the ensembles (:data:`SEEDS` seeds, under a CPU
minute), writes :data:`SUMMARY` and renders it into the marked block of :data:`PAGE`;
``--render`` only re-renders the page from the committed summary and ``--check`` exits 1 when
the page differs from that rendering. ``tests/test_evidence_pages.py`` checks the page against
the summary (fast), ``tests/test_sonar_latency.py`` the summary against a fresh run with its
claims (evidence).

Every simulated run: the numpy engine, the late window :data:`WINDOW_S` of the 60 s run, its
late peak-to-peak (p2p) and mean position. The zero-latency loop is the scenario with
``latency`` and ``latency_jitter`` 0 and no predictor (same seeds). The verdicts and the
linear critical latencies use :func:`auv_plant_sim.analysis.latency.with_latency` (``none``
raises the estimate timeout above the delay).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import evidence_block  # the block rewrite and command line of every evidence tool
from evidence_block import pm

REPO = Path(__file__).resolve().parents[1]
PAGE = Path('docs/sonar_latency.md')
SUMMARY = Path('docs/sonar_latency.json')
BLOCK = 'latency-evidence'
SCENARIO = 'sonar_latency'
SEEDS = tuple(range(1, 33))
WINDOW_S = (40.0, 60.0)
#: The compensated loop's claim: late p2p within this many times the zero-latency mean.
RATIO = 1.5
#: A seed has settled at the stand-off when its mean position is this close [m].
SETTLED_M = 0.1
#: The uncompensated loop oscillates: late p2p above this many times the zero-latency mean.
OSCILLATES_X = 10.0
#: The uncompensated loop's raised estimate timeout [s] (above the 0.8 s delay).
RAISED_TIMEOUT_S = 1.5
#: In failsafe throughout, the current carries the vehicle farther than this [m].
CARRIED_M = 50.0
#: The simulated verdicts without jitter: (mode, latency [s]); settled below, oscillating
#: above these late p2p [m].
VERDICTS = (('none', 0.4), ('none', 0.8), ('predictor', 1.2))
VERDICT_SETTLED_M = 0.5
VERDICT_OSCILLATES_M = 1.0
#: The linear critical latency: the gains k = eta/phi [1/s], the modes and the search end [s].
KS = (0.5, 1.0, 2.0)
MODES = ('none', 'predictor', 'arrival')
SEARCH_END_S = 1.7


def late(sc: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Late p2p [m], mean position in the window [m] and final position [m] per seed."""
    from auv_plant_sim.analysis.latency import late_p2p
    from auv_plant_sim.sim.engine import simulate
    run = simulate(sc, (len(SEEDS),), seed=list(SEEDS), record=['x'], engine='numpy')
    x = np.asarray(run.x)
    t = np.arange(x.shape[0]) / sc.plant_rate_hz
    sel = (t >= WINDOW_S[0]) & (t <= WINDOW_S[1])
    return late_p2p(t, x, WINDOW_S), x[sel].mean(axis=0), x[-1]


def zero_latency(sc: Any) -> Any:
    """``sc`` without latency, jitter or predictor."""
    return sc.replace(sonar=sc.sonar.replace(latency=0.0, latency_jitter=0.0),
                      controller=sc.controller.replace(latency_horizon_s=0.0))


def _spread(values: np.ndarray, key: str) -> dict[str, float]:
    return {f'{key}_mean_m': float(values.mean()), f'{key}_sd_m': float(values.std())}


def run() -> dict[str, Any]:
    """Every figure of the block, as a JSON-ready dict (counts are of the seeds)."""
    from auv_plant_sim.analysis.latency import critical_latency, with_latency
    from auv_plant_sim.scenario.model import load_scenario
    sc = load_scenario(SCENARIO)
    p_zero, _, _ = late(zero_latency(sc))
    zero = float(p_zero.mean())
    p_comp, mean, _ = late(sc)
    off = sc.replace(controller=sc.controller.replace(latency_horizon_s=0.0))
    p_none, _, _ = late(off.replace(estimate_timeout_s=RAISED_TIMEOUT_S))
    _, _, final = late(off)
    verdicts = []
    for mode, latency in VERDICTS:
        p2p, _, _ = late(with_latency(sc, latency, mode))
        verdicts.append({'mode': mode, 'latency_s': latency, **_spread(p2p, 'p2p'),
                         'settled': int(np.sum(p2p < VERDICT_SETTLED_M)),
                         'oscillating': int(np.sum(p2p > VERDICT_OSCILLATES_M))})
    linear: dict[str, Any] = {'k_per_s': list(KS)}
    for mode in MODES:
        crit = (critical_latency(sc, mode=mode, k=k, latency_max=SEARCH_END_S) for k in KS)
        linear[mode] = [None if np.isinf(c) else c for c in crit]
    return {
        'scenario': SCENARIO, 'seeds': len(SEEDS), 'first_seed': SEEDS[0],
        'window_s': list(WINDOW_S), 'duration_s': sc.duration_s, 'setpoint_m': sc.setpoint_m,
        'initial_position_m': sc.initial_position_m,
        'k_per_s': float(sc.controller.eta) / float(sc.controller.phi),
        'latency_s': sc.sonar.latency, 'jitter_s': sc.sonar.latency_jitter,
        'horizon_s': sc.controller.latency_horizon_s, 'plant_dt_s': 1.0 / sc.plant_rate_hz,
        'ratio': RATIO, 'settled_m': SETTLED_M, 'oscillates_x': OSCILLATES_X,
        'carried_m': CARRIED_M, 'verdict_settled_m': VERDICT_SETTLED_M,
        'verdict_oscillates_m': VERDICT_OSCILLATES_M, 'search_end_s': SEARCH_END_S,
        'zero': _spread(p_zero, 'p2p'),
        'compensated': {**_spread(p_comp, 'p2p'), 'ratio': float(p_comp.mean()) / zero,
                        'within': int(np.sum(p_comp <= RATIO * zero)),
                        **_spread(mean, 'position'),
                        'settled': int(np.sum(np.abs(mean - sc.setpoint_m) <= SETTLED_M))},
        'uncompensated': {'timeout_s': RAISED_TIMEOUT_S, **_spread(p_none, 'p2p'),
                          'oscillating': int(np.sum(p_none > OSCILLATES_X * zero))},
        'failsafe': {'timeout_s': sc.estimate_timeout_s, **_spread(final, 'final'),
                     'carried': int(np.sum(final < sc.initial_position_m - CARRIED_M))},
        'verdicts': verdicts, 'linear': linear}


def _of(count: int, s: dict[str, Any]) -> str:
    return f"{count} of {s['seeds']}"


def _crit(value: float | None, s: dict[str, Any]) -> str:
    return (f"stable to {s['search_end_s']:g} s (the search end)" if value is None
            else f'{value:g} s')


def render(s: dict[str, Any]) -> str:
    """The page's block, from the summary ``s``."""
    z, c, u, f = s['zero'], s['compensated'], s['uncompensated'], s['failsafe']
    lines = [
        f"{s['seeds']} seeds ({s['first_seed']}-{s['first_seed'] + s['seeds'] - 1}), the "
        f"late window {s['window_s'][0]:g}-{s['window_s'][1]:g} s of the {s['duration_s']:g} s "
        'run, the late peak-to-peak (p2p) of the position, mean ± sd over the seeds; the '
        'zero-latency loop is the same scenario with `latency` and `latency_jitter` 0 and no '
        'predictor (`latency_horizon_s` 0; same '
        f"seeds): late p2p {pm(z['p2p_mean_m'], z['p2p_sd_m'])} m.", '',
        f"* compensated (`{s['scenario']}`: latency {s['latency_s']:g} s, jitter "
        f"{s['jitter_s']:g} s, `latency_horizon_s` {s['horizon_s']:g} s, `k = "
        f"{s['k_per_s']:g} /s`): mean late p2p {c['ratio']:.2f} times the zero-latency loop's "
        f"({pm(c['p2p_mean_m'], c['p2p_sd_m'])} m); {_of(c['within'], s)} seeds "
        f"({c['within'] / s['seeds']:.2f}) within {s['ratio']:g} times the zero-latency mean; "
        f"mean position in the window {pm(c['position_mean_m'], c['position_sd_m'])} m for a "
        f"setpoint of {s['setpoint_m']:g} m, within {s['settled_m']:g} m of it in "
        f"{_of(c['settled'], s)} seeds.",
        f"* uncompensated, estimate timeout raised to {u['timeout_s']:g} s: late p2p "
        f"{pm(u['p2p_mean_m'], u['p2p_sd_m'])} m, above {s['oscillates_x']:g} times the "
        f"zero-latency mean in {_of(u['oscillating'], s)} seeds. With the scenario's "
        f"{f['timeout_s']:g} s timeout: final position {pm(f['final_mean_m'], f['final_sd_m'])}"
        f" m from a start at {s['initial_position_m']:g} m, more than {s['carried_m']:g} m "
        f"away in {_of(f['carried'], s)} seeds.",
        '* simulated without jitter (`analysis.latency.with_latency`; `none` with the estimate '
        'timeout raised above the delay):', '',
        f"  | handling | latency [s] | late p2p [m] | seeds below {s['verdict_settled_m']:g} m |"
        f" seeds above {s['verdict_oscillates_m']:g} m |",
        '  |---|---|---|---|---|']
    for v in s['verdicts']:
        lines.append(f"  | {v['mode']} | {v['latency_s']:g} | {pm(v['p2p_mean_m'], v['p2p_sd_m'])}"
                     f" | {_of(v['settled'], s)} | {_of(v['oscillating'], s)} |")
    lin = s['linear']
    lines += ['', 'The linear critical latency (`analysis.latency.critical_latency`, the first '
              f"unstable delay on the plant-tick grid of {s['plant_dt_s']:g} s, searched to "
              f"{s['search_end_s']:g} s) per gain:", '',
              '| k = eta/phi [1/s] | uncompensated (`none`) | latency predictor | '
              'command-blind `predict_to_arrival` |', '|---|---|---|---|']
    for i, k in enumerate(lin['k_per_s']):
        mark = ' (the scenario)' if k == s['k_per_s'] else ''
        lines.append(f'| {k:g}{mark} | ' + ' | '.join(_crit(lin[m][i], s) for m in MODES)
                     + ' |')
    return '\n'.join(lines)


def rewrite(text: str, summary: dict[str, Any]) -> str:
    """``text`` with the block :data:`BLOCK` rendered anew from ``summary``."""
    return evidence_block.rewrite_block(text, BLOCK, render(summary))


def main(argv: Sequence[str] | None = None) -> int:
    return evidence_block.main(argv, doc=__doc__, run=run, rewrite=rewrite, page=REPO / PAGE,
                               summary=REPO / SUMMARY)


if __name__ == '__main__':
    sys.exit(main())
