"""The paper's claims, judged per seed over an ensemble (:mod:`auv_plant_sim.paper.ensemble`),
and the analytic conditions they are compared with.

Pure (no rclpy). :data:`CLAIMS`: one predicate per claim, evaluated per seed;
``holds_fraction`` is the fraction of seeds in which it holds, the verdict ``yes`` (>= 0.9),
``no`` (<= 0.1) or ``partly``. Thresholds are the paper's wording, never a number of one of our
runs. Analytic conditions: ``eta > |delta f|`` for Fig. 3 (:func:`drag_mismatch`) and the
anti-windup offset of Fig. 8 (:func:`clamp_offset`). :func:`auv_plant_sim.paper.judge.judge`
puts the claims, robustness and stability sections of ``summary.json`` together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.paper.ensemble import FT, Ens

__all__ = ['YES_FRACTION', 'NO_FRACTION', 'drag_mismatch', 'clamp_offset', 'clamp_threshold',
           'analytic_conditions', 'Claim', 'CLAIMS', 'verdict', 'judge_claims']

#: Verdict thresholds on the fraction of seeds in which a claim holds.
YES_FRACTION = 0.9
NO_FRACTION = 0.1


# -- analytic conditions ----------------------------------------------------------------------

def drag_mismatch(sc: Scenario) -> float:
    """Drag mismatch ``delta f = alpha u|u| - alpha_hat u_hat|u_hat|`` at station [m/s^2].

    ``u = -current`` is the water-relative speed that holds station, ``u_hat`` the controller's.
    Without integral action the switching term must supply it, so the Fig. 3 loop reaches its
    offset only if ``eta > |delta f|``.
    """
    u = -float(sc.plant.current)
    u_hat = -float(sc.controller.current_hat)
    return float(sc.plant.alpha) * u * abs(u) - float(sc.controller.alpha_hat) * u_hat * abs(u_hat)


def clamp_offset(sc: Scenario) -> float:
    """Steady position error [m] left by the anti-windup clamp (Fig. 8).

    At rest inside the boundary layer ``(eta/phi) (lambda1 x~ + lambda2 z) = -delta f``; with the
    integral held at ``z = -z_limit`` by the clamp and ``dz/dt = x~`` otherwise,
    ``x~ = -(delta f - k lambda2 z_limit) / (lambda2 + k lambda1)`` when
    ``z_limit < phi delta f / (eta lambda2)`` (:func:`clamp_threshold`), else 0 (k = eta/phi).
    """
    c = sc.controller
    k = float(c.eta) / float(c.phi)
    lam1, lam2, zl = float(c.lambda1), float(c.lambda2), float(c.z_limit)
    df = drag_mismatch(sc)
    if lam2 == 0.0:
        return -df / (k * lam1)
    if zl >= clamp_threshold(sc):
        return 0.0
    return -math.copysign(abs(df) - k * lam2 * zl, df) / (lam2 + k * lam1)


def clamp_threshold(sc: Scenario) -> float:
    """Smallest ``z_limit`` [m s] that leaves no offset: ``phi |delta f| / (eta lambda2)``."""
    c = sc.controller
    lam2 = float(c.lambda2)
    if lam2 == 0.0:
        return math.inf
    return float(c.phi) * abs(drag_mismatch(sc)) / (float(c.eta) * lam2)


def analytic_conditions(cases: Mapping[str, Scenario]) -> dict[str, float]:
    """The ``analytic`` section of ``summary.json``: Fig. 3's eta against |delta f| and the
    no-integral offset, Fig. 8's clamp offset and threshold [ft, ft/s^2, m s]."""
    f3, f8 = cases['fig3_no_integral'], cases['fig8_slow_controller']
    return {
        'fig3_eta_ft_s2': round(float(f3.controller.eta) / FT, 4),
        'fig3_delta_f_ft_s2': round(abs(drag_mismatch(f3)) / FT, 4),
        'fig3_eta_exceeds_delta_f': bool(float(f3.controller.eta) > abs(drag_mismatch(f3))),
        'fig3_no_integral_offset_ft': round(clamp_offset(f3) / FT, 4),
        'fig8_clamp_offset_ft': round(clamp_offset(f8) / FT, 4),
        'fig8_clamp_threshold_m_s': round(clamp_threshold(f8), 4),
        'fig8_z_limit_m_s': round(float(f8.controller.z_limit), 4),
    }


# -- claims -----------------------------------------------------------------------------------

def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Broadcast a deterministic (one-run) metric against a per-seed one."""
    n = max(a.size, b.size)
    return np.broadcast_to(a, (n,)) if a.size == 1 else a, \
        np.broadcast_to(b, (n,)) if b.size == 1 else b


def _never_inf(v: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(v), v, np.inf)


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, judged per seed.

    ``holds(ens, cases)`` returns a boolean array over seeds; ``stats`` names the
    ``(case, metric)`` pairs reported as mean +- sd; ``stability`` marks claims that need a
    long window (>= 300 s).
    """

    key: str
    figure: str
    claim: str
    criterion: str
    cases: tuple[str, ...]
    holds: Callable[[Ens, Mapping[str, Scenario]], np.ndarray]
    stats: tuple[tuple[str, str], ...]
    stability: bool = False


def _fig3_offset(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    m = e['fig3_no_integral']
    analytic = clamp_offset(c['fig3_no_integral']) / FT
    return (np.abs(m['final_error_ft'] - analytic) <= 0.05 * abs(analytic)) \
        & (m['late_p2p_ft'] < 0.05) & np.isfinite(m['final_error_ft'])


def _fig3_removes(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    return np.abs(e['fig3_integral']['final_error_ft']) < 0.02 * _step_ft(c['fig3_integral'])


def _step_ft(sc: Scenario) -> float:
    return abs(sc.setpoint_m - (sc.initial_position_m - sc.sonar.target_position)) / FT


def _fig3_faster(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    a, b = _pair(_never_inf(e['fig3_integral']['settling_time_s']),
                 _never_inf(e['fig3_no_integral']['settling_time_s']))
    return np.isfinite(a) & (a < b)


def _fig4_sigma(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    a, b = e['fig3_integral']['sigma_end_ft_s'], e['fig3_no_integral']['sigma_end_ft_s']
    return np.abs(a - b) <= 0.02 * np.maximum(np.abs(a), np.abs(b))


def _fig5_position(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    ok = np.ones(e['fig5_noise_0.5']['late_p2p_ft'].size, dtype=bool)
    for case in ('fig5_noise_0.2', 'fig5_noise_0.5'):
        m = e[case]
        ok &= (m['late_p2p_ft'] < 0.05 * _step_ft(c[case])) & np.isfinite(m['settling_time_s'])
    return ok


def _fig5_propeller(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    return e['fig5_noise_0.5']['late_rpm_std'] > e['fig5_noise_0.2']['late_rpm_std']


def _stable_settled(case: str) -> Callable[[Ens, Mapping[str, Scenario]], np.ndarray]:
    def holds(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
        m = e[case]
        return (m['stable'] > 0.5) & np.isfinite(m['settling_time_s'])
    return holds


def _unstable(case: str) -> Callable[[Ens, Mapping[str, Scenario]], np.ndarray]:
    def holds(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
        return e[case]['stable'] < 0.5
    return holds


def _fig6_more_oscillatory(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    return e['fig6_tau_0.5']['overshoot_ft'] > e['fig6_tau_0.2']['overshoot_ft']


def _fig6_worse(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    return e['fig6_tau_1.0']['late_p2p_ft'] >= 5.0 * e['fig6_tau_0.2']['late_p2p_ft']


def _fig8_offset(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    fe = np.abs(e['fig8_slow_controller']['final_error_ft'])
    return (fe > 0.05) & (fe < 1.0) & (e['fig8_slow_controller']['late_p2p_ft'] < 0.05)


def _windup(e: Ens, c: Mapping[str, Scenario]) -> np.ndarray:
    on, off = _pair(_never_inf(e['fig3_integral']['settling_time_s']),
                    _never_inf(e['fig3_windup']['settling_time_s']))
    return np.isfinite(on) & (on < off)


CLAIMS: tuple[Claim, ...] = (
    Claim('fig3_offset', 'Fig. 3', 'Without integral control a steady offset remains',
          'no-integral final error within 5 % of the analytic -phi delta f/(eta lambda1), '
          'late p2p < 0.05 ft', ('fig3_no_integral',), _fig3_offset,
          (('fig3_no_integral', 'final_error_ft'),)),
    Claim('fig3_removes', 'Fig. 3', 'The integral term removes the offset',
          '|final error| < 2 % of the step', ('fig3_integral',), _fig3_removes,
          (('fig3_integral', 'final_error_ft'),)),
    Claim('fig3_faster', 'Fig. 3', 'With integral control the response is faster',
          'settles, and before the no-integral run', ('fig3_integral', 'fig3_no_integral'),
          _fig3_faster, (('fig3_integral', 'settling_time_s'),
                         ('fig3_no_integral', 'settling_time_s'))),
    Claim('fig4_sigma', 'Fig. 4', 'The steady sigma is the same with and without integral '
          'control', 'final sigma within 2 %', ('fig3_integral', 'fig3_no_integral'),
          _fig4_sigma, (('fig3_integral', 'sigma_end_ft_s'),
                        ('fig3_no_integral', 'sigma_end_ft_s'))),
    Claim('windup', 'Fig. 3 (wind-up)', 'The anti-windup limit shortens the transient',
          'settles earlier with the clamp than without (z_limit 1e6 m s)',
          ('fig3_integral', 'fig3_windup'), _windup,
          (('fig3_integral', 'settling_time_s'), ('fig3_windup', 'settling_time_s'))),
    Claim('fig5_position', 'Fig. 5', 'Positioning is only slightly affected by noise',
          'both noise levels settle, late p2p < 5 % of the step',
          ('fig5_noise_0.2', 'fig5_noise_0.5'), _fig5_position,
          (('fig5_noise_0.2', 'late_p2p_ft'), ('fig5_noise_0.5', 'late_p2p_ft'))),
    Claim('fig5_propeller', 'Fig. 5', 'The propeller chatter grows with the noise',
          'late rpm std larger at +-0.5 ft than at +-0.2 ft (same seed)',
          ('fig5_noise_0.2', 'fig5_noise_0.5'), _fig5_propeller,
          (('fig5_noise_0.2', 'late_rpm_std'), ('fig5_noise_0.5', 'late_rpm_std'))),
    Claim('fig6_tau_0.2', 'Fig. 6', 'tau = 0.2 s is quite good', 'stable and settles',
          ('fig6_tau_0.2',), _stable_settled('fig6_tau_0.2'),
          (('fig6_tau_0.2', 'late_p2p_ft'), ('fig6_tau_0.2', 'settling_time_s')), True),
    Claim('fig6_tau_0.5', 'Fig. 6', 'tau = 0.5 s becomes more oscillatory',
          'overshoot larger than at tau = 0.2 s (same seed)', ('fig6_tau_0.2', 'fig6_tau_0.5'),
          _fig6_more_oscillatory, (('fig6_tau_0.2', 'overshoot_ft'),
                                   ('fig6_tau_0.5', 'overshoot_ft'))),
    Claim('fig6_tau_1.0', 'Fig. 6', 'tau = 1.0 s is unstable',
          'not stable by the sweep verdict (the late windows\' p2p not within the noise '
          'floor)', ('fig6_tau_1.0',), _unstable('fig6_tau_1.0'),
          (('fig6_tau_1.0', 'window_p2p_last_ft'), ('fig6_tau_1.0', 'decay_ratio')), True),
    Claim('fig6_tau_1.0_vs_0.2', 'Fig. 6', 'tau = 1.0 s oscillates far more than tau = 0.2 s',
          'late p2p >= 5x that at tau = 0.2 s (same seed)', ('fig6_tau_0.2', 'fig6_tau_1.0'),
          _fig6_worse, (('fig6_tau_1.0', 'late_p2p_ft'), ('fig6_tau_0.2', 'late_p2p_ft')), True),
    Claim('fig8_offset', 'Fig. 8', 'A slow controller (phi = 20) leaves a small offset',
          '0.05 ft < |final error| < 1 ft, steady', ('fig8_slow_controller',), _fig8_offset,
          (('fig8_slow_controller', 'final_error_ft'),)),
    Claim('fig9_stable', 'Fig. 9', 'With a fast filter the loop is stable', 'stable and settles',
          ('fig9_fast_kf',), _stable_settled('fig9_fast_kf'),
          (('fig9_fast_kf', 'late_p2p_ft'),), True),
    Claim('fig10_unstable', 'Fig. 10', 'A slow filter makes the loop unstable',
          'not stable by the sweep verdict', ('fig10_slow_kf',), _unstable('fig10_slow_kf'),
          (('fig10_slow_kf', 'window_p2p_last_ft'), ('fig10_slow_kf', 'late_rpm_std')), True),
)


def verdict(fraction: float) -> str:
    """``yes`` (>= YES_FRACTION), ``no`` (<= NO_FRACTION) or ``partly``."""
    if fraction >= YES_FRACTION:
        return 'yes'
    if fraction <= NO_FRACTION:
        return 'no'
    return 'partly'


def _stat(values: np.ndarray) -> dict[str, Any]:
    v = np.asarray(values, dtype=float)
    finite = v[np.isfinite(v)]
    return {'mean': round(float(finite.mean()), 4) if finite.size else None,
            'sd': round(float(finite.std(ddof=1)), 4) if finite.size > 1 else
            (0.0 if finite.size == 1 else None),
            'n': int(v.size), 'n_finite': int(finite.size)}


def judge_claims(ens: Ens, cases: Mapping[str, Scenario], window_s: float) -> list[dict]:
    """One ``summary.json`` ``claims`` entry per claim of :data:`CLAIMS`."""
    out = []
    for cl in CLAIMS:
        holds = np.asarray(cl.holds(ens, cases), dtype=bool)
        frac = float(holds.mean())
        out.append({
            'key': cl.key, 'claim': cl.claim, 'figure': cl.figure, 'criterion': cl.criterion,
            'cases': list(cl.cases), 'seeds': int(holds.size), 'window_s': window_s,
            'holds_fraction': round(frac, 4), 'verdict': verdict(frac),
            'stats': {f'{case}.{metric}': _stat(ens[case][metric]) for case, metric in cl.stats},
        })
    return out
