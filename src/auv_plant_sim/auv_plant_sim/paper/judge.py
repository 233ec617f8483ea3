"""``auv-servo reproduce``'s judgement of the paper: :func:`judge` puts together the
``ensemble``, ``claims``, ``analytic``, ``robustness``, ``fragile`` and ``stability`` sections
of ``summary.json``.

Pure (no rclpy). Claims: :mod:`auv_plant_sim.paper.claims` over the ensembles of
:mod:`auv_plant_sim.paper.ensemble`; robustness: :mod:`auv_plant_sim.paper.robustness`.
Stability (:func:`stability_story`): :func:`~auv_plant_sim.analysis.linear.critical_tau` of the
Fig. 6 loop with the fast filter and on perfect state, and the noise-free tau = 1.0 s and
1.5 s runs.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import numpy as np

from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.scenario.overrides import apply_overrides
from auv_plant_sim.paper.claims import (CLAIMS, NO_FRACTION, YES_FRACTION, analytic_conditions,
                                        judge_claims)
from auv_plant_sim.paper.ensemble import (FT, ENSEMBLE_SEEDS, ENSEMBLE_WINDOW_S, _engine,
                                           run_ensemble)
from auv_plant_sim.paper.robustness import ROBUST_SEEDS, ROBUST_WINDOW_S, fragility, robustness

__all__ = ['STABILITY_DURATION_S', 'STABILITY_WINDOW_S', 'stability_story', 'judge']

#: Noise-free stability runs: duration [s] and window [s] of the windowed p2p.
STABILITY_DURATION_S = 480.0
STABILITY_WINDOW_S = 20.0


def _windowed_p2p(t: np.ndarray, x: np.ndarray, start: float, window: float) -> list[float]:
    edges = np.arange(start, t[-1] + 1e-9, window)
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (t >= a - 1e-9) & (t < b - 1e-9)
        out.append(round(float(np.ptp(x[sel])) / FT, 4))
    return out


def _period_s(t: np.ndarray, x: np.ndarray, start: float) -> float | None:
    sel = t >= start
    y = x[sel] - np.mean(x[sel])
    up = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    if up.size < 3:
        return None
    return round(float(np.mean(np.diff(t[sel][up]))), 3)


def stability_story(tau_case: Scenario,
                    duration_s: float = STABILITY_DURATION_S) -> dict[str, Any]:
    """Critical tau (linearised, fast filter and perfect state) and noise-free tau runs.

    ``tau_case`` is the Fig. 6 scenario; noise is switched off and the runs last
    ``duration_s`` with the windowed p2p every :data:`STABILITY_WINDOW_S`; "late" is the
    second half.
    """
    from auv_plant_sim.analysis.linear import critical_tau
    quiet = tau_case.replace(sonar=tau_case.sonar.replace(noise_model='none',
                                                          noise_amplitude=0.0),
                             duration_s=duration_s)
    out: dict[str, Any] = {
        'critical_tau_fast_filter_s': round(critical_tau(quiet), 4),
        'critical_tau_perfect_state_s': round(critical_tau(quiet, perfect_state=True), 4),
        'paper_unstable_tau_s': 1.0, 'window_s': STABILITY_WINDOW_S,
        'duration_s': duration_s, 'runs': {}}
    taus = np.array([1.0, 1.5])
    # only the position is judged: kept alone, through the compiled loop where it runs (the
    # same positions bit for bit, ensemble._engine)
    tau_runs = apply_overrides(quiet, {'plant.tau': taus}, where='stability')
    res = simulate(tau_runs, (1, 2), seed=[1], record=('x',), engine=_engine(tau_runs))
    perfect_case = quiet.replace(estimator=None, plant=quiet.plant.replace(tau=1.0))
    perfect = simulate(perfect_case, record=('x',), engine=_engine(perfect_case))
    runs = {'tau_1.0_fast_filter': res.x[:, 0, 0], 'tau_1.5_fast_filter': res.x[:, 0, 1],
            'tau_1.0_perfect_state': perfect.x}
    half = duration_s / 2
    for name, x in runs.items():
        p2p = _windowed_p2p(res.t, np.asarray(x), 0.0, STABILITY_WINDOW_S)
        late = p2p[int(half // STABILITY_WINDOW_S):]
        out['runs'][name] = {'window_p2p_ft': p2p, 'late_p2p_min_ft': min(late),
                             'late_p2p_max_ft': max(late),
                             'period_s': _period_s(res.t, np.asarray(x), half)}
    return out


def judge(cases: Mapping[str, Scenario], *, seeds: int = ENSEMBLE_SEEDS,
          window_s: float = ENSEMBLE_WINDOW_S, robust_seeds: int = ROBUST_SEEDS,
          robust_window_s: float = ROBUST_WINDOW_S, robust_params: Sequence[str] | None = None,
          first_seed: int = 1, stability: bool = True,
          progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The ``ensemble``, ``claims``, ``analytic``, ``robustness``, ``fragile`` and
    ``stability`` sections of ``summary.json``.

    ``cases`` must hold every case a claim names (:data:`CLAIMS`). The claims run ``seeds``
    seeds for ``window_s`` s; the robustness table ``robust_seeds`` seeds (0 skips it) for
    ``robust_window_s`` s, judged against a baseline of the same size; ``stability = False``
    skips the stability story.
    """
    names = sorted({c for cl in CLAIMS for c in cl.cases})
    missing = [n for n in names if n not in cases]
    if missing:
        raise ValueError(f'claims need case {missing[0]!r}')
    cases = {n: cases[n] for n in names}
    seed_list = list(range(first_seed, first_seed + seeds))
    if progress:
        progress(f'ensemble: {len(cases)} cases x {seeds} seeds x {window_s:g} s')
    ens = run_ensemble(cases, seed_list, window_s)
    claims = judge_claims(ens, cases, window_s)
    out: dict[str, Any] = {'ensemble': {'seeds': seeds, 'first_seed': first_seed,
                                        'window_s': window_s,
                                        'yes_fraction': YES_FRACTION,
                                        'no_fraction': NO_FRACTION},
                           'claims': claims, 'analytic': analytic_conditions(cases)}
    if robust_seeds > 0:
        rs = seed_list[:robust_seeds]
        if progress:
            progress(f'robustness baseline: {len(cases)} cases x {robust_seeds} seeds x '
                     f'{robust_window_s:g} s')
        base = run_ensemble(cases, rs, robust_window_s)
        base_claims = judge_claims(base, cases, robust_window_s)
        out['robustness'] = robustness(cases, base, rs, robust_window_s, progress,
                                       robust_params)
        out['robustness']['baseline'] = {c['key']: {'holds_fraction': c['holds_fraction'],
                                                    'verdict': c['verdict']}
                                         for c in base_claims}
        out['fragile'] = fragility(base_claims, out['robustness'])
    if stability:
        if progress:
            progress('stability: critical tau and noise-free tau = 1.0, 1.5 s runs')
        out['stability'] = stability_story(cases['fig6_tau_1.0'])
    return out
