"""The paper's claims judged over seed ensembles, their robustness and the stability notes.

Pure (no rclpy). ``auv-servo reproduce`` calls :func:`judge` for the ``claims``,
``robustness``, ``stability`` and ``analytic`` sections of ``summary.json``.

* **Ensembles.** Every case of :data:`~auv_plant_sim.reproduce.PAPER_CASES` (and the wind-up
  case) runs for ``window_s`` seconds with seeds ``SEED .. SEED + seeds - 1`` (noise-free cases
  are deterministic and run once). The runs of one sonar/estimator/rate configuration go in one
  vectorised batch ``(seeds, points)`` of ``closed_loop.simulate`` (the sweep engine's layout:
  each seed row its own sonar generator, each point column its own plant / controller values),
  and each run is judged by the sweep's :func:`~auv_plant_sim.sweep.run_metrics` (stability
  verdict over three late windows) plus the reproduce metrics in ft.
* **Claims.** :data:`CLAIMS`: one predicate per claim, evaluated per seed; ``holds_fraction`` is
  the fraction of seeds in which it holds, the verdict ``yes`` (>= 0.9), ``no`` (<= 0.1) or
  ``partly``. Thresholds are the paper's wording, never a number of one of our runs.
* **Robustness.** Each assumed parameter at x 0.5 and x 1.5 (:data:`ROBUST_PARAMS`), every
  claim re-judged on a smaller ensemble, next to the analytic conditions: ``eta > |delta f|``
  for Fig. 3 (:func:`drag_mismatch`) and the anti-windup offset of Fig. 8
  (:func:`clamp_offset`).
* **Stability.** :func:`~auv_plant_sim.linear_analysis.critical_tau` of the Fig. 6 loop with
  the fast filter and on perfect state, and the noise-free tau = 1.0 s and 1.5 s runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from auv_msgs_util.metrics import step_response_metrics
from auv_msgs_util.units import FT_TO_M, RPM_TO_RAD_S
from auv_plant_sim.closed_loop import Scenario, simulate
from auv_plant_sim.overrides import apply_overrides
from auv_plant_sim.sweep import run_metrics

FT = FT_TO_M
#: Seeds per noisy case and window [s] of ``auv-servo reproduce`` (stability claims need >= 300 s).
ENSEMBLE_SEEDS = 32
ENSEMBLE_WINDOW_S = 300.0
#: Seeds per noisy case and window [s] of each robustness variant (36 extra batches: the
#: estimator and rate variants cannot share one, so they run shorter than the claims).
ROBUST_SEEDS = 8
ROBUST_WINDOW_S = 120.0
#: Robustness factors applied to each assumed parameter.
ROBUST_FACTORS = (0.5, 1.5)
#: Verdict thresholds on the fraction of seeds in which a claim holds.
YES_FRACTION = 0.9
NO_FRACTION = 0.1
#: Late window of the reproduce metrics (p2p, rpm std) [s], as in reproduce.LATE_WINDOW_S.
LATE_WINDOW_S = 10.0
#: Anti-windup clamp "off" for the wind-up case [m s] (the core needs a finite value).
NO_CLAMP_M_S = 1.0e6
#: Memory budget of one batch's time histories [bytes].
BATCH_BYTES = 400 * 2 ** 20
#: Noise-free stability runs: duration [s] and window [s] of the windowed p2p.
STABILITY_DURATION_S = 480.0
STABILITY_WINDOW_S = 20.0
#: Fields that may differ between the points of one batch (plant and controller columns).
POINT_FIELDS = ('plant.tau', 'controller.lambda1', 'controller.lambda2', 'controller.eta',
                'controller.phi', 'controller.z_limit', 'controller.alpha_hat',
                'controller.current_hat')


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


# -- ensembles --------------------------------------------------------------------------------

def is_noisy(sc: Scenario) -> bool:
    """True when a case's runs differ by seed (sonar noise or faults feed an estimator)."""
    s = sc.sonar
    return sc.estimator is not None and (s.noise_model != 'none' or s.spike_probability > 0
                                         or s.dropout_probability > 0
                                         or s.bad_value_probability > 0)


def _point(sc: Scenario) -> tuple[float, ...]:
    return tuple(float(getattr(getattr(sc, n.split('.')[0]), n.split('.')[1]))
                 for n in POINT_FIELDS)


def _group_key(sc: Scenario) -> str:
    # Everything but the point fields: scenarios equal here share one batch.
    c = sc.controller
    return repr((sc.plant.replace(tau=0.0), sc.sonar, sc.estimator, sc.duration_s,
                 sc.plant_rate_hz, sc.sonar_rate_hz, sc.control_rate_hz, sc.truth_rate_hz,
                 sc.setpoint_m, sc.initial_position_m, sc.coast_timeout_s,
                 sc.estimate_timeout_s, sc.events, c.boundary_layer, c.beta_hat,
                 c.max_propeller_speed, c.setpoint_rate_limit, is_noisy(sc)))


def run_seed_metrics(t: np.ndarray, x: np.ndarray, n: np.ndarray, x_est: np.ndarray,
                     sigma_end: float, sc: Scenario, window_s: float) -> dict[str, float]:
    """Per-run metrics: the sweep's (m, verdict) and the reproduce ones (ft, rpm).

    ``window_s`` is the verdict window of :func:`~auv_plant_sim.sweep.run_metrics` [s].
    """
    initial = sc.initial_position_m - sc.sonar.target_position
    control_div = int(round(sc.plant_rate_hz / sc.control_rate_hz))
    v = run_metrics(t, x, n, x_est, sc.setpoint_m, initial, window_s, control_div,
                    1.0 / sc.control_rate_hz, sc.estimator is not None)
    m = step_response_metrics(t, x / FT, sc.setpoint_m / FT, initial / FT,
                              command=n / RPM_TO_RAD_S, late_window=LATE_WINDOW_S,
                              noise_std=math.sqrt(sc.sonar.noise_variance) / FT)
    settle = m['settling_time_s']
    return {
        'final_error_ft': m['final_error'], 'overshoot_ft': m['overshoot'],
        'settling_time_s': math.nan if settle is None else settle,
        'late_p2p_ft': m['late_p2p'], 'late_rpm_std': m['late_command_std'],
        'window_p2p_first_ft': v['amplitude_first_m'] / FT,
        'window_p2p_last_ft': v['amplitude_last_m'] / FT,
        'decay_ratio': v['decay_ratio'], 'stable': float(v['stable']),
        'sigma_end_ft_s': sigma_end / FT,
    }


def run_ensemble(cases: Mapping[str, Scenario], seeds: Sequence[int],
                 window_s: float) -> dict[str, dict[str, np.ndarray]]:
    """Run every case for ``window_s`` s over ``seeds`` (once if noise-free).

    Returns ``{case: {metric: array over seeds}}``. Cases sharing a sonar / estimator / rate
    configuration run in one batch ``(seeds, points)``.
    """
    verdict_window = max(10.0, window_s / 15.0)
    cases = {k: sc.replace(duration_s=window_s) for k, sc in cases.items()}
    groups: dict[str, list[str]] = {}
    for name, sc in cases.items():
        groups.setdefault(_group_key(sc), []).append(name)
    out: dict[str, dict[str, list[float]]] = {}
    for names in groups.values():
        base = cases[names[0]]
        run_seeds = [int(s) for s in seeds] if is_noisy(base) else [int(seeds[0])]
        points = sorted({_point(cases[n]) for n in names})
        rows = int(round(window_s * base.plant_rate_hz)) + 1
        max_runs = max(1, BATCH_BYTES // (15 * 8 * rows))
        per_points = max(1, min(len(points), max_runs))
        for i in range(0, len(points), per_points):
            block = points[i:i + per_points]
            per_seeds = max(1, max_runs // len(block))
            values = {f: np.array([p[j] for p in block]) for j, f in enumerate(POINT_FIELDS)}
            sc = apply_overrides(base, values, where='ensemble')
            for s0 in range(0, len(run_seeds), per_seeds):
                block_seeds = run_seeds[s0:s0 + per_seeds]
                res = simulate(sc, (len(block_seeds), len(block)), seed=block_seeds)
                for name in names:
                    if _point(cases[name]) not in block:
                        continue
                    p = block.index(_point(cases[name]))
                    acc = out.setdefault(name, {})
                    for j in range(len(block_seeds)):
                        m = run_seed_metrics(res.t, res.x[:, j, p], res.n[:, j, p],
                                             res.x_est[:, j, p], float(res.sigma[-1, j, p]),
                                             cases[name], verdict_window)
                        for key, value in m.items():
                            acc.setdefault(key, []).append(value)
    return {name: {k: np.asarray(v, dtype=float) for k, v in out[name].items()}
            for name in cases}


# -- claims -----------------------------------------------------------------------------------

Ens = Mapping[str, Mapping[str, np.ndarray]]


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
          'not stable by the sweep verdict (last window p2p > 10 % of the step and not '
          'shrinking)', ('fig6_tau_1.0',), _unstable('fig6_tau_1.0'),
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


# -- robustness -------------------------------------------------------------------------------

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
    from auv_plant_sim.reproduce import KF_FAST_Q, KF_SLOW_Q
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


def _analytic(cases: Mapping[str, Scenario]) -> dict[str, float]:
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
                     'analytic': _analytic(vc),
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


# -- stability story --------------------------------------------------------------------------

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
    from auv_plant_sim.linear_analysis import critical_tau
    quiet = tau_case.replace(sonar=tau_case.sonar.replace(noise_model='none',
                                                          noise_amplitude=0.0),
                             duration_s=duration_s)
    out: dict[str, Any] = {
        'critical_tau_fast_filter_s': round(critical_tau(quiet), 4),
        'critical_tau_perfect_state_s': round(critical_tau(quiet, perfect_state=True), 4),
        'paper_unstable_tau_s': 1.0, 'window_s': STABILITY_WINDOW_S,
        'duration_s': duration_s, 'runs': {}}
    taus = np.array([1.0, 1.5])
    res = simulate(apply_overrides(quiet, {'plant.tau': taus}, where='stability'), (1, 2),
                   seed=[1])
    perfect = simulate(quiet.replace(estimator=None, plant=quiet.plant.replace(tau=1.0)))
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
                           'claims': claims, 'analytic': _analytic(cases)}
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


__all__ = ['CLAIMS', 'Claim', 'ENSEMBLE_SEEDS', 'ENSEMBLE_WINDOW_S', 'ROBUST_SEEDS',
           'ROBUST_WINDOW_S',
           'ROBUST_PARAMS', 'ROBUST_FACTORS', 'NO_CLAMP_M_S', 'drag_mismatch', 'clamp_offset',
           'clamp_threshold', 'is_noisy', 'run_ensemble', 'run_seed_metrics', 'judge_claims',
           'verdict', 'variant_cases', 'robustness', 'fragility', 'stability_story', 'judge']
