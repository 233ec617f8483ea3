"""Robustness of the paper's claims: each assumed parameter at x 0.5 and x 1.5
(:data:`ROBUST_PARAMS`), every claim of :data:`~auv_plant_sim.paper.claims.CLAIMS` re-judged on a
smaller ensemble, next to the analytic conditions.

Pure (no rclpy).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.paper.claims import analytic_conditions, judge_claims
from auv_plant_sim.paper.ensemble import Ens, run_ensemble
# seeds per noisy case and window [s] of each variant: shown by auv-servo reproduce --help
from auv_plant_sim.paper.args import ROBUST_SEEDS, ROBUST_WINDOW_S

__all__ = ['ROBUST_SEEDS', 'ROBUST_WINDOW_S', 'ROBUST_FACTORS', 'ROBUST_PARAMS',
           'variant_cases', 'robustness', 'fragility']

#: Robustness factors applied to each assumed parameter.
ROBUST_FACTORS = (0.5, 1.5)


def _scale_controller(field: str) -> Callable[[Scenario, float], Scenario]:
    def apply(sc: Scenario, f: float) -> Scenario:
        return sc.replace(controller=sc.controller.replace(
            **{field: f * float(getattr(sc.controller, field))}))
    return apply


def _scale_filter(field: str, only: str | None = None) -> Callable[[Scenario, float], Scenario]:
    def apply(sc: Scenario, f: float) -> Scenario:
        est = sc.estimator
        if est is None or (only is not None and float(est.process_noise) != _kf_q(only)):
            return sc
        return sc.replace(estimator=est.replace(**{field: f * float(getattr(est, field))}))
    return apply


def _scale_control_rate(sc: Scenario, f: float) -> Scenario:
    control = sc.control_rate_hz * f
    plant = sc.plant_rate_hz
    while abs(plant / control - round(plant / control)) > 1e-9:
        plant += sc.plant_rate_hz    # the smallest multiple of the plant rate it divides
    return sc.replace(control_rate_hz=control, plant_rate_hz=plant)


def _scale_plant_rate(sc: Scenario, f: float) -> Scenario:
    plant = sc.plant_rate_hz * f
    rates = {}
    for name in ('sonar_rate_hz', 'control_rate_hz', 'truth_rate_hz'):
        r = min(getattr(sc, name), plant)
        rates[name] = r if abs(plant / r - round(plant / r)) < 1e-9 else plant
    return sc.replace(plant_rate_hz=plant, **rates)


def _kf_q(which: str) -> float:
    from auv_plant_sim.paper.cases import KF_FAST_Q, KF_SLOW_Q
    return KF_FAST_Q if which == 'fast' else KF_SLOW_Q


#: Assumed parameter -> (what it scales, how). Rates: sonar and control run on plant ticks, so
#: control x 1.5 (150 Hz) raises the plant to 300 Hz, and plant x 0.5 / 1.5 moves all three.
ROBUST_PARAMS: dict[str, tuple[str, Callable[[Scenario, float], Scenario]]] = {
    'eta': ('controller.eta', _scale_controller('eta')),
    'z_limit': ('controller.z_limit (not the wind-up case)', _scale_controller('z_limit')),
    'alpha_hat': ('controller.alpha_hat (alpha_hat = alpha assumed)',
                  _scale_controller('alpha_hat')),
    'q_fast': ('estimator.process_noise of the fast filter',
               _scale_filter('process_noise', 'fast')),
    'q_slow': ('estimator.process_noise of the slow filter',
               _scale_filter('process_noise', 'slow')),
    'R': ('estimator.measurement_noise', _scale_filter('measurement_noise')),
    'control_rate': ('control_rate_hz (plant raised to a multiple)', _scale_control_rate),
    'plant_rate': ('plant_rate_hz (sonar and control with it)', _scale_plant_rate),
}


def variant_cases(cases: Mapping[str, Scenario], param: str, factor: float) -> dict[str,
                                                                                     Scenario]:
    """``cases`` with one assumed parameter scaled (the wind-up case keeps its open clamp)."""
    apply = ROBUST_PARAMS[param][1]
    out = {}
    for name, sc in cases.items():
        out[name] = sc if (name == 'fig3_windup' and param == 'z_limit') else apply(sc, factor)
    return out


def robustness(cases: Mapping[str, Scenario], base_ens: Ens, seeds: Sequence[int],
               window_s: float, progress: Callable[[str], None] | None = None,
               params: Sequence[str] | None = None) -> dict:
    """Every claim re-judged with each assumed parameter at each factor of ROBUST_FACTORS.

    One batch per configuration: all variants' scenarios run in one :func:`run_ensemble`
    call; a variant that leaves a case unchanged reuses ``base_ens`` (same seeds and window).
    ``params`` limits the table to some of :data:`ROBUST_PARAMS` (default: all).
    """
    base_repr = {name: repr(sc) for name, sc in cases.items()}
    todo: dict[str, Scenario] = {}
    variants: dict[tuple[str, float], dict[str, str]] = {}
    for param in (ROBUST_PARAMS if params is None else params):
        for f in ROBUST_FACTORS:
            vc = variant_cases(cases, param, f)
            where = {}
            for name, sc in vc.items():
                if repr(sc) == base_repr[name]:
                    where[name] = ''
                else:
                    key = f'{param}x{f}:{name}'
                    todo[key] = sc
                    where[name] = key
            variants[(param, f)] = where
    if progress:
        progress(f'robustness: {len(todo)} variant cases x {len(seeds)} seeds x {window_s:g} s')
    ens = run_ensemble(todo, seeds, window_s)
    rows = []
    for (param, f), where in variants.items():
        vc = variant_cases(cases, param, f)
        e = {name: (ens[key] if key else base_ens[name]) for name, key in where.items()}
        claims = judge_claims(e, vc, window_s)
        rows.append({'param': param, 'factor': f, 'scales': ROBUST_PARAMS[param][0],
                     'analytic': analytic_conditions(vc),
                     'claims': {c['key']: {'holds_fraction': c['holds_fraction'],
                                           'verdict': c['verdict']} for c in claims}})
    return {'seeds': len(seeds), 'window_s': window_s, 'factors': list(ROBUST_FACTORS),
            'variants': rows}


def fragility(claims: Sequence[dict], robust: Mapping[str, Any]) -> dict[str, list[str]]:
    """For each claim, the variants (``param x factor``) under which its verdict changes."""
    base = {c['key']: c['verdict'] for c in claims}
    out: dict[str, list[str]] = {k: [] for k in base}
    for row in robust['variants']:
        for key, c in row['claims'].items():
            if c['verdict'] != base[key]:
                out[key].append(f"{row['param']} x {row['factor']:g}: {c['verdict']}")
    return out
