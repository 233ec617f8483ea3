"""The sonar signal quality and multipath evidence: ``sonar_quality`` with and without the
quality rules, ``sonar_multipath`` with and without ``multipath_check`` and with a reflector,
and ``target_moved`` with the check, over seeds.

``python tools/quality_evidence.py`` runs the ensembles (:data:`SEEDS` seeds each, a few CPU
seconds), writes :data:`SUMMARY` and renders it into the two marked blocks of :data:`PAGE`
(:data:`QUALITY_BLOCK`, :data:`MULTIPATH_BLOCK`); ``--render`` only re-renders the page from
the committed summary and ``--check`` exits 1 when the page differs from that rendering.
``tests/test_evidence_pages.py`` checks the page against the summary (fast),
``tests/test_sonar_multipath.py`` the summary against a fresh run with its claims (evidence).

Every run: ``simulate`` (the numpy engine: the compiled one does not run these rules) over
the whole scenario. The estimate RMS error is over :data:`QUALITY_WINDOW_S`; the largest
error of a published estimate and the closest range over the whole run; the settling error of
``target_moved`` over :data:`MOVED_WINDOW_S`.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import evidence_block  # the block rewrite and command line of every evidence tool
from evidence_block import pm

REPO = Path(__file__).resolve().parents[1]
PAGE = Path('docs/sonar_quality.md')
SUMMARY = Path('docs/sonar_quality.json')
QUALITY_BLOCK, MULTIPATH_BLOCK = 'quality-evidence', 'multipath-evidence'
SEEDS = tuple(range(32))
QUALITY_WINDOW_S = (20.0, 60.0)
MOVED_WINDOW_S = (50.0, 60.0)
#: A published estimate is good when its error is at most this [m].
ERROR_LIMIT_M = 0.5
#: The reflector of the third multipath row [m].
REFLECTOR_M = 3.5


def published_error(run: Any) -> np.ndarray:
    """Per vehicle, the largest |estimate - truth| [m] at the samples where a new estimate
    was published (the recorded estimate changes)."""
    xe, x = np.asarray(run.x_est), np.asarray(run.x)
    new = np.vstack([np.isfinite(xe[:1]), np.diff(xe, axis=0) != 0]) & np.isfinite(xe)
    return np.where(new, np.abs(xe - x), 0.0).max(axis=0)


def _simulate(sc: Any) -> Any:
    from auv_plant_sim.sim.engine import simulate
    return simulate(sc, batch_shape=(len(SEEDS),), seed=list(SEEDS))


def _spread(values: np.ndarray, key: str, unit: str = '_m') -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {f'{key}_mean{unit}': float(v.mean()), f'{key}_sd{unit}': float(v.std())}


def _with_estimator(sc: Any, **changes: Any) -> Any:
    """``sc`` with its (tracking) estimator's ``changes``."""
    if sc.estimator is None:
        raise ValueError(f'{sc.name}: the evidence needs a tracking estimator')
    return sc.replace(estimator=sc.estimator.replace(**changes))


def quality() -> dict[str, Any]:
    """``sonar_quality`` with its rules (threshold, return variance as R) and with neither."""
    from auv_plant_sim.scenario.model import load_scenario
    sc: Any = load_scenario('sonar_quality')
    plain = _with_estimator(sc, max_return_variance=math.inf, use_return_variance=False)
    rms, runs = {}, {}
    for name, s in (('rules', sc), ('neither', plain)):
        runs[name] = _simulate(s)
        t = np.asarray(runs[name].t)
        k = (t >= QUALITY_WINDOW_S[0]) & (t <= QUALITY_WINDOW_S[1])
        err = np.asarray(runs[name].x_est)[k] - np.asarray(runs[name].x)[k]
        rms[name] = np.sqrt(np.nanmean(err ** 2, axis=0))
    counts = runs['rules'].counts
    return {'window_s': list(QUALITY_WINDOW_S),
            'low_quality_probability': sc.sonar.low_quality_probability,
            'low_quality_noise_m': sc.sonar.low_quality_noise,
            'max_return_variance_m2': sc.estimator.max_return_variance,
            **_spread(rms['rules'], 'rms_rules'), **_spread(rms['neither'], 'rms_neither'),
            'better': int(np.sum(rms['rules'] < rms['neither'])),
            **_spread(counts['low_quality'], 'dropped', ''),
            'dropped_min': int(np.min(counts['low_quality'])),
            'received_min': int(np.min(counts['received'])),
            'received_max': int(np.max(counts['received']))}


def _clear(run: Any, standoff: float) -> dict[str, Any]:
    """The published error and closest range of ``run``, and how many seeds keep each."""
    err, closest = published_error(run), np.min(-np.asarray(run.x), axis=0)
    # not counted when the check is off
    suspected = np.asarray(run.counts.get('multipath_suspected', np.zeros(len(SEEDS))))
    return {**_spread(err, 'error'), **_spread(closest, 'closest'),
            'error_ok': int(np.sum(err <= ERROR_LIMIT_M)),
            'closest_ok': int(np.sum(closest >= standoff)),
            **_spread(suspected, 'suspected', ''), 'suspected_in': int(np.sum(suspected > 0)),
            **_spread(run.counts['reacquired'], 'reacquired', ''),
            'reacquired_in': int(np.sum(run.counts['reacquired'] > 0))}


def multipath() -> dict[str, Any]:
    """``sonar_multipath`` with the check, without it and with a reflector instead of the
    second bounce; ``target_moved`` with the check."""
    from auv_plant_sim.scenario.model import load_scenario
    sc = load_scenario('sonar_multipath')
    standoff = float(sc.controller.min_standoff)
    plain = _with_estimator(sc, multipath_check=False)
    reflector = sc.replace(sonar=sc.sonar.replace(multipath_mode='reflector',
                                                  multipath_range=REFLECTOR_M))
    moved = load_scenario('target_moved')
    moved = _with_estimator(moved, multipath_check=True)
    run = _simulate(moved)
    t = np.asarray(run.t)
    late = (t >= MOVED_WINDOW_S[0]) & (t <= MOVED_WINDOW_S[1])
    err = np.max(np.abs(np.asarray(run.x)[late] - moved.setpoint_m), axis=0)
    reacquired = run.counts['reacquired']
    return {'min_standoff_m': standoff, 'error_limit_m': ERROR_LIMIT_M,
            'reflector_m': REFLECTOR_M, 'duration_s': sc.duration_s,
            'check': _clear(_simulate(sc), standoff),
            'plain': _clear(_simulate(plain), standoff),
            'reflector': _clear(_simulate(reflector), standoff),
            'moved': {'window_s': list(MOVED_WINDOW_S), **_spread(err, 'error'),
                      'error_ok': int(np.sum(err < ERROR_LIMIT_M)),
                      'reacquired_once': int(np.sum(reacquired == 1)),
                      'reacquired_in': int(np.sum(reacquired >= 1))}}


def run() -> dict[str, Any]:
    """Every figure of the two blocks, as a JSON-ready dict (counts are of the seeds)."""
    return {'seeds': len(SEEDS), 'first_seed': SEEDS[0], 'quality': quality(),
            'multipath': multipath()}


def _seeds(s: dict[str, Any]) -> str:
    return f"seeds {s['first_seed']}-{s['first_seed'] + s['seeds'] - 1}"


def render_quality(s: dict[str, Any]) -> str:
    """The signal-quality block, from the summary ``s``."""
    q, n = s['quality'], s['seeds']
    returns = (f"{q['received_min']}" if q['received_min'] == q['received_max']
               else f"{q['received_min']}-{q['received_max']}")
    return (f"`sonar_quality` ({100 * q['low_quality_probability']:g} % of the returns with "
            f"{q['low_quality_noise_m']:g} m extra noise, threshold "
            f"{q['max_return_variance_m2']:g} m², return variance as R), {_seeds(s)}, window "
            f"{q['window_s'][0]:g}-{q['window_s'][1]:g} s, estimate RMS error against the "
            f"truth: {pm(q['rms_rules_mean_m'], q['rms_rules_sd_m'])} m with the rules, "
            f"{pm(q['rms_neither_mean_m'], q['rms_neither_sd_m'])} m with neither, better in "
            f"{q['better']} of {n} seeds; {pm(q['dropped_mean'], q['dropped_sd'])} of "
            f"{returns} returns dropped (at least {q['dropped_min']}).")


def _row(name: str, r: dict[str, Any], n: int) -> str:
    holds = (f"{r['error_ok']} of {n} seeds" if r['error_ok'] == r['closest_ok'] else
             f"error {r['error_ok']} of {n} seeds, range {r['closest_ok']} of {n}")
    return (f"| {name} | {pm(r['error_mean_m'], r['error_sd_m'])} m | "
            f"{pm(r['closest_mean_m'], r['closest_sd_m'])} m | {holds} |")


def render_multipath(s: dict[str, Any]) -> str:
    """The multipath block, from the summary ``s``."""
    m, n = s['multipath'], s['seeds']
    c, mv = m['check'], m['moved']
    return '\n'.join([
        f"{_seeds(s).capitalize()}, the whole run (0-{m['duration_s']:g} s), `simulate`'s "
        f"numpy engine; holds: every published estimate within {m['error_limit_m']:g} m of "
        f"the truth and the range never below `min_standoff` {m['min_standoff_m']:g} m:", '',
        '| | largest error of a published estimate | closest range | holds in |',
        '|---|---|---|---|',
        _row('`sonar_multipath`', c, n),
        _row('same, `multipath_check: false`', m['plain'], n),
        _row(f"same windows, reflector at {m['reflector_m']:g} m", m['reflector'], n), '',
        f"With the check `multipath_suspected` is counted in {c['suspected_in']} of {n} seeds "
        f"({pm(c['suspected_mean'], c['suspected_sd'])} re-acquires refused: returns past "
        "`reacquire_count` that did not agree with the motion); "
        f"without it the filter re-acquires on the echo in {m['plain']['reacquired_in']} of "
        f"{n} seeds ({pm(m['plain']['reacquired_mean'], m['plain']['reacquired_sd'])} "
        f"re-acquires). `target_moved` with `multipath_check: true`: re-acquired once in "
        f"{mv['reacquired_once']} of {n} seeds, |x - setpoint| over "
        f"{mv['window_s'][0]:g}-{mv['window_s'][1]:g} s {pm(mv['error_mean_m'], mv['error_sd_m'])}"
        f" m, below {m['error_limit_m']:g} m in {mv['error_ok']} of {n} seeds."])


def rewrite(text: str, summary: dict[str, Any]) -> str:
    """``text`` with both blocks rendered anew from ``summary``."""
    text = evidence_block.rewrite_block(text, QUALITY_BLOCK, render_quality(summary))
    return evidence_block.rewrite_block(text, MULTIPATH_BLOCK, render_multipath(summary))


def main(argv: Sequence[str] | None = None) -> int:
    return evidence_block.main(argv, doc=__doc__, run=run, rewrite=rewrite, page=REPO / PAGE,
                               summary=REPO / SUMMARY)


if __name__ == '__main__':
    sys.exit(main())
