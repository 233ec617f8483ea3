"""The paper's cases: every run of its "Simulation Results" section as a :class:`Scenario`.

Every case of the paper's "Simulation Results" section is a :class:`Scenario` built here in
code, from the paper's own units (ft, ft/s, rpm, s) converted to SI at the boundary. The
figures are drawn back in the paper's units. Settings that the paper does not state are
marked *assumption* below and in ``docs/paper_vs_ours.md``.

Common to every case (paper, "Simulation Results" unless noted):

* a 10.0 ft step in position command, commanded velocity and acceleration zero;
* initial water-relative speed zero ("released into the current");
* actual current u_cx = -4.0 ft/s;
* lambda1 = lambda2 = 1.0 (rad/s, rad/s^2), lambda2 = 0 for "without integral control";
* alpha = 1/18.8 1/ft and beta = 1/910024 ft/(s^2 rpm^2) (Fig. 2b normalisations,
  docs/control_law.md);
  the controller's alpha_hat and beta_hat equal them (only the current is mis-estimated);
* no propeller-speed limit (the paper names none): ``max_propeller_speed = inf``;
* eta = 1.0 ft/s^2 (*assumption*: the paper gives no value; it must exceed
  |delta f| = 0.80 ft/s^2 for the Fig. 3 current error, and it reproduces the "switching term
  saturated for about 12 s" of the Fig. 8 discussion);
* anti-windup clamp z_limit = 1.5 m s = 4.92 ft s (the core's default; *assumption*);
* plant, sonar and controller all at 100 Hz (*assumption*: the paper's Matlab step is not given).

Kalman filter tunings (eq. 14-15, constant-acceleration model, innovation gate open because
the paper's filter has none): "fast" ``process_noise = 10 m^2/s^5``, "slow" ``0.001``, both with
``measurement_noise = (0.5 ft)^2 / 3``, the variance of the paper's largest uniform noise.

The figures are single runs (seed 1); the claims are judged over seed ensembles, with the
robustness table and the stability story, by :mod:`auv_plant_sim.paper.judge`.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np


from auv_msgs_util.errors import UserError
from auv_plant_sim.metrics.run import scenario_metrics
from auv_plant_sim.metrics.schema import LATE_WINDOW_S, reported, schema_metrics
from auv_plant_sim.paper.units import FT_TO_M, RPM_TO_RAD_S
from auv_plant_sim.plant.dynamics import SurgeParams
from auv_plant_sim.plant.sonar import SonarParams
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim.result import SimulationResult
from auv_plant_sim.sim.engine import simulate
from auv_sonar_servo.range_estimator import RangeEstimatorParams
from auv_sonar_servo.sliding_mode import SlidingModeParams

FT = FT_TO_M
#: Newtons per pound-force.
LBF_TO_N = 4.4482216152605
#: The paper's position step [ft].
STEP_FT = 10.0
#: Stand-off from the target at the commanded position [m] (not in the paper; any value works).
STANDOFF_M = 2.0
#: Anti-windup clamp "off" for the wind-up case [m s] (the core needs a finite value).
NO_CLAMP_M_S = 1.0e6
#: Seed of every noisy case: one fixed draw, shared, so cases differ only in what they vary.
SEED = 1

ETA_FT_S2 = 1.0
CURRENT_FT_S = -4.0
LAMBDA1 = 1.0
LAMBDA2 = 1.0
#: Error variance of the paper's largest noise, uniform +-0.5 ft, in m^2 (used by both filters).
KF_MEASUREMENT_NOISE_M2 = (0.5 * FT) ** 2 / 3.0
KF_FAST_Q = 10.0      # m^2/s^5: "fast Kalman filter" (Fig. 5, 6, 7, 8, 9)
KF_SLOW_Q = 0.001     # m^2/s^5: "much slower filter" (Fig. 10)


def paper_filter(process_noise: float) -> RangeEstimatorParams:
    return RangeEstimatorParams(process_noise=process_noise,
                                measurement_noise=KF_MEASUREMENT_NOISE_M2,
                                gate_threshold=math.inf)


def paper_scenario(name: str, description: str, *, current_hat_ft_s: float,
                   lambda2: float = LAMBDA2, phi_ft_s: float = 1.0, noise_ft: float = 0.0,
                   tau_s: float = 0.0, estimator: RangeEstimatorParams | None,
                   duration_s: float = 60.0, z_limit_m_s: float = 1.5) -> Scenario:
    """A paper case from paper units: currents in ft/s, phi in ft/s, noise in ft, tau in s."""
    target = STANDOFF_M + STEP_FT * FT          # initial range: the vehicle starts at x = 0
    return Scenario(
        name=name, description=description, duration_s=duration_s, seed=SEED,
        initial_position_m=0.0, setpoint_m=-STANDOFF_M,
        plant=SurgeParams(current=CURRENT_FT_S * FT, tau=tau_s, max_propeller_speed=math.inf),
        sonar=SonarParams(target_position=target,
                          noise_model='uniform' if noise_ft > 0.0 else 'none',
                          noise_amplitude=noise_ft * FT),
        estimator=estimator,
        controller=SlidingModeParams(lambda1=LAMBDA1, lambda2=lambda2, eta=ETA_FT_S2 * FT,
                                     phi=phi_ft_s * FT, current_hat=current_hat_ft_s * FT,
                                     z_limit=z_limit_m_s, max_propeller_speed=math.inf),
        plant_rate_hz=100.0, sonar_rate_hz=100.0, control_rate_hz=100.0)


def _build_cases() -> dict[str, Scenario]:
    fast, slow = paper_filter(KF_FAST_Q), paper_filter(KF_SLOW_Q)
    cases = [
        # Fig. 3 / 4: "Perfect state measurements ... without any sensor noise or thruster
        # lags. The actual current simulated was -4.0 ft/sec, while the estimated current used
        # in the controller was -1.0 ft/sec"; "without integral control (lambda2 = 0)".
        # 120 s instead of 60 s: without integral action the vehicle creeps (eta only just
        # exceeds |delta f|) and reaches its steady offset only after about 90 s; Fig. 4's
        # claim is about that steady state.
        paper_scenario('fig3_integral', 'Fig. 3/4: perfect state, u_cx_hat = -1 ft/s, '
                       'lambda2 = 1', current_hat_ft_s=-1.0, estimator=None, duration_s=120.0),
        paper_scenario('fig3_no_integral', 'Fig. 3/4: perfect state, u_cx_hat = -1 ft/s, '
                       'lambda2 = 0', current_hat_ft_s=-1.0, lambda2=0.0, estimator=None,
                       duration_s=120.0),
        # Wind-up: "the effect of the anti-windup limit" the paper promises to demonstrate:
        # the Fig. 3 integral case with the clamp open (z_limit 1e6 m s: never reached).
        paper_scenario('fig3_windup', 'Fig. 3 wind-up: perfect state, lambda2 = 1, no '
                       'anti-windup clamp', current_hat_ft_s=-1.0, estimator=None,
                       duration_s=120.0, z_limit_m_s=NO_CLAMP_M_S),
        # Fig. 5: "setting u_cx = -4.0 and u_cx_hat = -3.0"; uniform noise "of 0.2 and then
        # 0.5 feet" on the position measurement before the (fast) Kalman filter.
        paper_scenario('fig5_noise_0.2', 'Fig. 5: noise +-0.2 ft, fast KF', current_hat_ft_s=-3.0,
                       noise_ft=0.2, estimator=fast),
        paper_scenario('fig5_noise_0.5', 'Fig. 5: noise +-0.5 ft, fast KF', current_hat_ft_s=-3.0,
                       noise_ft=0.5, estimator=fast),
        # Fig. 6: thruster lag tau = 0.2, 0.5, 1.0 s (eq. 12-13), "noise amplitude of 0.5 feet".
        # Fig. 7 reuses tau = 0.2 s (position and thruster force).
        *[paper_scenario(f'fig6_tau_{tau}', f'Fig. 6: thruster lag tau = {tau} s, noise +-0.5 ft,'
                         ' fast KF', current_hat_ft_s=-3.0, noise_ft=0.5, tau_s=tau,
                         estimator=fast) for tau in (0.2, 0.5, 1.0)],
        # Fig. 8: "a slow controller with phi = 20.0 and no measurement noise" (fast filter).
        paper_scenario('fig8_slow_controller', 'Fig. 8: phi = 20 ft/s, no noise, fast KF',
                       current_hat_ft_s=-3.0, phi_ft_s=20.0, estimator=fast),
        # Fig. 9 / 10: actual vs estimated x and xdot, noise +-0.5 ft, fast vs "much slower"
        # filter.
        paper_scenario('fig9_fast_kf', 'Fig. 9: fast KF (q = 10 m^2/s^5), noise +-0.5 ft',
                       current_hat_ft_s=-3.0, noise_ft=0.5, estimator=fast),
        paper_scenario('fig10_slow_kf', 'Fig. 10: slow KF (q = 0.001 m^2/s^5), noise +-0.5 ft',
                       current_hat_ft_s=-3.0, noise_ft=0.5, estimator=slow),
    ]
    return {sc.name: sc for sc in cases}


#: Case name -> Scenario, in the paper's order (the names: reproduce_args.PAPER_CASE_NAMES, for
#: ``--help`` without building the cases; tests/test_cli_imports.py checks they agree).
PAPER_CASES: dict[str, Scenario] = _build_cases()

#: The paper's units of the run-metrics schema's SI quantities
#: (:mod:`auv_plant_sim.metrics.schema`): name -> (paper name, SI units per paper unit); a name
#: not here (s, dimensionless, labels) keeps its name and value.
PAPER_UNITS: dict[str, tuple[str, float]] = {
    'final_error_m': ('final_error_ft', FT_TO_M),
    'overshoot_m': ('overshoot_ft', FT_TO_M),
    'settling_band_m': ('settling_band_ft', FT_TO_M),
    'late_p2p_m': ('late_p2p_ft', FT_TO_M),
    'late_propeller_std_rad_s': ('late_rpm_std', RPM_TO_RAD_S),
    'amplitude_first_m': ('window_p2p_first_ft', FT_TO_M),
    'amplitude_last_m': ('window_p2p_last_ft', FT_TO_M),
    'sigma_end_m_s': ('sigma_end_ft_s', FT_TO_M),
}


def paper_name(name: str) -> str:
    """The paper's name of a schema name (:data:`PAPER_UNITS`)."""
    return PAPER_UNITS.get(name, (name, 1.0))[0]


def to_paper_units(metrics: dict[str, Any]) -> dict[str, Any]:
    """``metrics`` by schema name (SI) in the paper's names and units (:data:`PAPER_UNITS`);
    None stays None, arrays are divided elementwise."""
    out = {}
    for name, value in metrics.items():
        paper, per_unit = PAPER_UNITS.get(name, (name, 1.0))
        out[paper] = value if value is None or name not in PAPER_UNITS else value / per_unit
    return out


#: Keys of a :func:`summarize` entry.
SUMMARY_KEYS = tuple(paper_name(n) for n in reported('summarize'))
#: Decimals of the summary's values (the rest: 4).
SUMMARY_DIGITS = {'settling_time_s': 2, 'duration_s': 2, 'late_rpm_std': 1}


def validate_cases(cases: Iterable[str] | None) -> list[str]:
    """Return the requested case names in paper order; unknown names raise ValueError."""
    if cases is None:
        return list(PAPER_CASES)
    cases = list(cases)
    unknown = [c for c in cases if c not in PAPER_CASES]
    if unknown:
        raise UserError(f'unknown case {unknown[0]!r}: allowed are ' + ', '.join(PAPER_CASES))
    return [c for c in PAPER_CASES if c in cases]


def run_case(name: str) -> SimulationResult:
    """Simulate one paper case (deterministic: fixed seed)."""
    validate_cases([name])
    return simulate(PAPER_CASES[name])


def _initial_target_frame_m(sc: Scenario) -> float:
    return sc.initial_position_m - sc.sonar.target_position


def _finite_or_none(value: float | None, digits: int = 4) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def summarize(result: SimulationResult) -> dict[str, Any]:
    """The summary.json entry of one run, in the paper's units (ft, s, rpm).

    Step metrics per setpoint segment of the scenario (:func:`~auv_plant_sim.metrics.run.
    scenario_metrics`, the rule of ``auv-servo run`` and sweeps), by the summarize names of
    the run-metrics schema in SI, in the paper's units by :func:`to_paper_units`: the
    overshoot is the largest segment's; ``settling_time_s`` the last segment's from its start,
    in the band of :func:`~auv_plant_sim.metrics.step.settling_band`: the larger of 2 % of the
    step and 2 sigma of the sonar noise (``settling_band_ft``; None if never settled);
    ``late_p2p_ft`` the position peak-to-peak and ``late_rpm_std`` the standard deviation of the
    propeller speed over the late window (:data:`~auv_plant_sim.metrics.schema.LATE_WINDOW_S`).
    Rounded to :data:`SUMMARY_DIGITS` decimals.
    """
    m = scenario_metrics(result.scenario, result.t, np.asarray(result.x),
                         command=np.asarray(result.n), late_window=LATE_WINDOW_S)
    paper = to_paper_units(schema_metrics('summarize', m))
    return {k: _finite_or_none(v, SUMMARY_DIGITS.get(k, 4)) for k, v in paper.items()}
