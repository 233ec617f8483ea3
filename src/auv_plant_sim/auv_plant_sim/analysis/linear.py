"""Linearised station-keeping loop and its critical thruster lag (pure core, no rclpy).

The closed loop of :mod:`auv_plant_sim.sim.numpy_loop` is linearised about its station-keeping
equilibrium (vehicle at the setpoint, ground speed 0 against the current) and analysed as the
sampled-data system the simulation runs:

* plant (``auv_plant_sim.plant.dynamics``), state ``[x, u, f_c]``: ``dx/dt = u + c``,
  ``du/dt = -alpha u|u| + f_c``, ``df_c/dt = (beta n|n| - f_c) / tau``; about
  ``u0 = -c`` the drag gives ``-2 alpha |u0| du``; the propeller command enters as the held
  ``beta n|n| = (beta / beta_hat) n2`` (exact while ``n2 > 0``), discretised by zero-order hold
  at the plant rate (``scipy.signal.cont2discrete``); ``tau = 0`` drops the lag state;
* controller (``sliding_mode.control_law``), linear in the boundary layer with gain
  ``k = eta/phi * B'(sigma0/phi)`` (``k = eta/phi`` for ``sat`` inside the layer):
  ``dn2 = -(lambda2 + k lambda1) dx - (lambda1 - 2 alpha_hat |u_hat0| + k) dv - k lambda2 dz``,
  then ``z += dt_c dx`` (the law uses the integral before the step), at the control rate;
* estimator (``range_estimator``): the constant-acceleration Kalman filter at its steady-state
  gain (``scipy.linalg.solve_discrete_are``) for ``q``, ``R`` and the sonar interval; the
  controller holds the newest posterior between returns. ``estimator = None`` feeds the
  controller the true state (perfect state).

Sonar latency (``sonar.latency`` plus half its ``latency_jitter``, the mean delay, rounded to
``D`` plant ticks): a register of the last ``D`` positions feeds the filter the position of
``D`` ticks before; the controller reads the held posterior (no compensation), its prediction
to arrival (``estimator.predict_to_arrival``: ``F(D dt)`` applied), or, with the law's
``latency_horizon_s > 0``, the latency predictor linearised (``dx' = v``, ``dv' = n2 -
2 alpha_hat |u_hat0| v`` over the commands held since the stamp, a register of them per tick).

At each plant tick the simulation's order is kept: sonar return and filter update, control
update, then the plant step under the held command. The product of these per-tick maps over
one period of the rates (lcm of the sonar and control dividers) is the monodromy matrix; the
loop is stable when its spectral radius is below 1. The critical lag is the smallest
``tau`` at which the spectral radius reaches 1 (``scipy.optimize.brentq`` on a bracket found
by a scan); the loop may be stable again above it, so :func:`unstable_bands` gives every
interval of ``tau`` where it is unstable (e.g. ``paper_tau`` at ``k = 2/s``, ``q = 1``:
``[0.068, 0.249)`` and from 1.18 s on). Saturation (boundary layer, propeller limit,
anti-windup clamp) is outside the linearisation: a nonlinear run may settle into a limit
cycle the linear model does not predict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence, cast

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import solve_discrete_are
from scipy.optimize import brentq
from scipy.signal import cont2discrete

from auv_msgs_util.errors import UserError
from auv_plant_sim.scenario.model import Scenario, load_scenario
from auv_sonar_servo.range_estimator import process_covariance, transition_matrix


class NoLinearEquilibrium(ValueError):
    """The loop has no station-keeping equilibrium inside its linear (unsaturated) region."""


@dataclass(frozen=True)
class Equilibrium:
    """Station-keeping operating point of the loop (SI units).

    Attributes
    ----------
    u0 : float
        Water-relative surge speed [m/s] (``-current``: ground speed zero).
    f0 : float
        Thrust per unit mass [m/s^2] balancing the drag, ``alpha u0|u0|``.
    n2_0 : float
        Controller's ``n2`` [m/s^2] giving that thrust.
    sigma0 : float
        Sliding surface [m/s] at the equilibrium.
    z0 : float
        Error integral [m s] (0 without integral action).
    x_err0 : float
        Position error [m] (non-zero only without integral action).
    k : float
        Effective boundary-layer gain ``eta/phi B'(sigma0/phi)`` [1/s].
    """

    u0: float
    f0: float
    n2_0: float
    sigma0: float
    z0: float
    x_err0: float
    k: float


def _scalar(value: object, name: str) -> float:
    arr = np.asarray(value, dtype=float)
    if arr.size != 1:
        raise UserError(f'{name} must be a single value for the linear analysis, got shape '
                         f'{arr.shape}')
    return float(arr.reshape(()))


def equilibrium(scenario: Scenario) -> Equilibrium:
    """Operating point of ``scenario``'s loop; ValueError if it lies outside the linear region.

    The equilibrium must exist without saturation: ``|n2 - alpha_hat u_hat|u_hat|| < eta``
    (inside the boundary layer's range), ``|z0| <= z_limit`` and the propeller below its limits.
    """
    p, c = scenario.plant, scenario.controller
    alpha, beta, current = (_scalar(p.alpha, 'plant.alpha'), _scalar(p.beta, 'plant.beta'),
                            _scalar(p.current, 'plant.current'))
    eta, phi = _scalar(c.eta, 'controller.eta'), _scalar(c.phi, 'controller.phi')
    lambda1, lambda2 = _scalar(c.lambda1, 'controller.lambda1'), _scalar(c.lambda2,
                                                                         'controller.lambda2')
    alpha_hat, beta_hat = _scalar(c.alpha_hat, 'controller.alpha_hat'), _scalar(
        c.beta_hat, 'controller.beta_hat')
    current_hat = _scalar(c.current_hat, 'controller.current_hat')
    u0 = -current
    f0 = alpha * u0 * abs(u0)
    n2_0 = f0 * beta_hat / beta
    u_hat0 = -current_hat
    switching0 = alpha_hat * u_hat0 * abs(u_hat0) - n2_0     # = eta B(sigma0/phi)
    if eta <= 0.0 or abs(switching0) >= eta:
        raise NoLinearEquilibrium(
            f'controller.eta = {eta} is not allowed for the linear analysis: the '
            f'equilibrium needs a switching term of {switching0:.4g} m/s^2, so '
            f'eta must exceed {abs(switching0):.4g} m/s^2')
    s0 = switching0 / eta
    if c.boundary_layer == 'sat':
        sigma0, slope = phi * s0, 1.0
    else:
        sigma0, slope = phi * math.atanh(s0), 1.0 - s0 * s0
    if lambda2 > 0.0:
        z0, x_err0 = sigma0 / lambda2, 0.0
        z_limit = _scalar(c.z_limit, 'controller.z_limit')
        if abs(z0) > z_limit:
            raise NoLinearEquilibrium(
                f'controller.z_limit = {z_limit} is not allowed for the linear '
                f'analysis: the equilibrium integral is {z0:.4g} m s')
    else:
        z0, x_err0 = 0.0, sigma0 / lambda1
    n0 = math.sqrt(abs(n2_0) / beta_hat)
    limit = min(_scalar(p.max_propeller_speed, 'plant.max_propeller_speed'),
                _scalar(c.max_propeller_speed, 'controller.max_propeller_speed'))
    if n0 >= limit:
        raise NoLinearEquilibrium(f'max_propeller_speed = {limit} is not allowed for the linear '
                         f'analysis: the equilibrium needs {n0:.4g} rad/s')
    return Equilibrium(u0=u0, f0=f0, n2_0=n2_0, sigma0=sigma0, z0=z0, x_err0=x_err0,
                       k=eta / phi * slope)


def kalman_gain(q: float, r: float, dt: float) -> np.ndarray:
    """Steady-state gain ``K`` (3,) of the constant-acceleration filter.

    Parameters
    ----------
    q : float
        White-jerk spectral density [m^2/s^5].
    r : float
        Range measurement variance [m^2].
    dt : float
        Sonar interval [s].
    """
    F = transition_matrix(dt)
    H = np.array([[1.0, 0.0, 0.0]])
    P = solve_discrete_are(F.T, H.T, process_covariance(dt, q), np.array([[r]]))
    return (P @ H.T / (H @ P @ H.T + r)).ravel()


def _plant(alpha: float, u0: float, gain: float, tau: float, dt: float) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    drag = 2.0 * alpha * abs(u0)
    if tau > 0.0:
        A = np.array([[0.0, 1.0, 0.0], [0.0, -drag, 1.0], [0.0, 0.0, -1.0 / tau]])
        B = np.array([[0.0], [0.0], [gain / tau]])
    else:
        A = np.array([[0.0, 1.0], [0.0, -drag]])
        B = np.array([[0.0], [gain]])
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(len(A)), np.zeros((len(A), 1))), dt, method='zoh')
    return Ad, Bd[:, 0]


def monodromy(scenario: Scenario) -> tuple[np.ndarray, float]:
    """Linear map of the loop's state over one period of the rates, and that period [s].

    The state is ``[plant (x, u[, f_c]), estimate (x, v, a) if any, z, held n2, the last D
    positions, the last commands (latency predictor)]``.
    """
    sc = scenario
    eq = equilibrium(sc)
    c = sc.controller
    dt = 1.0 / sc.plant_rate_hz
    sonar_div, control_div = sc.sonar_div, sc.control_div
    period = math.lcm(sonar_div, control_div)
    tau = _scalar(sc.plant.tau, 'plant.tau')
    gain = _scalar(sc.plant.beta, 'plant.beta') / _scalar(c.beta_hat, 'controller.beta_hat')
    Ad, Bd = _plant(_scalar(sc.plant.alpha, 'plant.alpha'), eq.u0, gain, tau, dt)
    ns = len(Ad)
    est = sc.estimator
    ne = 3 if est is not None else 0
    iz, iu = ns + ne, ns + ne + 1
    delay = (int(round((float(sc.sonar.latency) + 0.5 * float(sc.sonar.latency_jitter)) / dt))
             if ne else 0)
    predictor = bool(ne) and c.latency_horizon_s > 0.0
    n_cmd = delay + sonar_div if predictor else 0
    ir, ic = iu + 1, iu + 1 + delay          # position and command registers
    N = ns + ne + 2 + delay + n_cmd
    lambda1, lambda2 = float(c.lambda1), float(c.lambda2)
    d_ctrl = 2.0 * float(c.alpha_hat) * abs(float(c.current_hat))
    c_x, c_v, c_z = -(lambda2 + eq.k * lambda1), -(lambda1 - d_ctrl + eq.k), -eq.k * lambda2

    plant = np.eye(N)
    plant[:ns, :ns] = Ad
    plant[:ns, iu] = Bd
    for first, src, length in ((ir, 0, delay), (ic, iu, n_cmd)):   # shift in x, the command
        if length:
            plant[first:first + length] = 0.0
            plant[first, src] = 1.0
            plant[first + 1:first + length, first:first + length - 1] += np.eye(length - 1)
    sense = np.eye(N)
    if est is not None:
        dt_s = dt * sonar_div
        K = kalman_gain(float(est.process_noise), float(est.measurement_noise), dt_s)
        F = transition_matrix(dt_s)
        sense[ns:ns + 3, ns:ns + 3] = (np.eye(3) - np.outer(K, [1.0, 0.0, 0.0])) @ F
        sense[ns:ns + 3, ir + delay - 1 if delay else 0] = K
        ix, iv = ns, ns + 1
    else:
        ix, iv = 0, 1                    # ground speed u + c: its deviation is du
    def control_at(read: np.ndarray) -> np.ndarray:
        # the law on the (x, v) the rows of ``read`` (2 x N) give, its integral on that x
        control = np.eye(N)
        control[iu, :] = c_x * read[0] + c_v * read[1]
        control[iu, iz] += c_z
        control[iz, :] += dt * control_div * read[0]
        return control

    read = np.zeros((2, N))
    read[0, ix], read[1, iv] = 1.0, 1.0
    if est is not None and delay and est.predict_to_arrival and not predictor:
        read = np.zeros((2, N))
        read[:, ns:ns + 3] = transition_matrix(delay * dt)[:2]
    control = control_at(read)
    if predictor:
        Am, Bm = _plant(float(c.alpha_hat), -float(c.current_hat), 1.0, 0.0, dt)

    def predicted(age: int) -> np.ndarray:
        # the estimate carried over ``age`` ticks through the commands held in them
        out = read.copy()
        for i in range(age):
            out = Am @ out
            out[:, ic + age - 1 - i] += Bm
        return out

    phi_m = np.eye(N)
    for j in range(period):
        step = plant
        if j % control_div == 0:
            age = j - sonar_div * ((j - delay) // sonar_div)
            step = step @ (control_at(predicted(age)) if predictor else control)
        if ne and (j - delay) % sonar_div == 0:
            step = step @ sense
        phi_m = step @ phi_m
    return phi_m, period * dt


def spectral_radius(scenario: Scenario) -> float:
    """Largest eigenvalue modulus of :func:`monodromy` (< 1: the linearised loop is stable)."""
    return float(np.max(np.abs(np.linalg.eigvals(monodromy(scenario)[0]))))


def growth_rate(scenario: Scenario) -> float:
    """Growth rate of the slowest-decaying mode [1/s]: ``ln(rho) / period`` (> 0 unstable)."""
    phi_m, period = monodromy(scenario)
    return float(math.log(np.max(np.abs(np.linalg.eigvals(phi_m)))) / period)


def with_overrides(scenario: Scenario | str | Path, *, k: float | None = None,
                   q: float | None = None, perfect_state: bool = False) -> Scenario:
    """``scenario`` (or a shipped name / YAML path) with ``k`` (sets ``eta = k phi``, 1/s),
    ``q`` (``estimator.process_noise``, m^2/s^5) or perfect state applied."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if k is not None:
        if not (math.isfinite(k) and k > 0.0):
            raise UserError(f'k = {k} is not allowed: must be > 0 and finite (1/s)')
        sc = sc.replace(controller=sc.controller.replace(eta=k * float(sc.controller.phi)))
    if perfect_state:
        sc = sc.replace(estimator=None)
    elif q is not None:
        if sc.estimator is None:
            raise UserError('q is not allowed with a perfect-state scenario (estimator: perfect)')
        sc = sc.replace(estimator=sc.estimator.replace(process_noise=q))
    return sc


def unstable_bands(scenario: Scenario | str | Path, *, k: float | None = None,
                   q: float | None = None, perfect_state: bool = False,
                   tau_max: float = 20.0, xtol: float = 1e-6,
                   first_only: bool = False) -> list[tuple[float, float]]:
    """Every interval of thruster lag [s] over which the linearised loop is unstable.

    The spectral radius is scanned on ``0`` and 40 geometric points from 1 ms to ``tau_max``
    and each crossing of 1 refined by ``brentq`` (a band narrower than the scan's spacing,
    about 27 % of its lag, can be missed). Parameters as :func:`critical_tau`; with
    ``first_only`` the scan stops at the first band's start (its end is then NaN).

    Returns
    -------
    list of (float, float)
        ``(start, end)`` of each unstable band in increasing order; ``start`` is 0.0 where the
        loop is unstable without lag, ``end`` is ``inf`` where it stays unstable up to
        ``tau_max``. Empty: stable up to ``tau_max``.
    """
    sc = with_overrides(scenario, k=k, q=q, perfect_state=perfect_state)

    def margin(tau: float) -> float:
        return spectral_radius(sc.replace(plant=sc.plant.replace(tau=tau))) - 1.0

    grid = np.concatenate(([0.0], np.geomspace(1e-3, tau_max, 40)))
    bands: list[tuple[float, float]] = []
    prev_tau, prev_unstable = 0.0, margin(0.0) >= 0.0
    start: float | None = 0.0 if prev_unstable else None
    for tau in (float(t) for t in grid[1:]):
        if first_only and start is not None:
            return [(start, math.nan)]
        unstable = margin(tau) >= 0.0
        if unstable != prev_unstable:
            edge = float(brentq(margin, prev_tau, tau, xtol=xtol))
            if unstable:
                start = edge
            else:
                bands.append((cast(float, start), edge))
                start = None
        prev_tau, prev_unstable = tau, unstable
    if start is not None:
        bands.append((start, math.inf))
    return bands


def critical_tau(scenario: Scenario | str | Path, *, k: float | None = None,
                 q: float | None = None, perfect_state: bool = False,
                 tau_max: float = 20.0, xtol: float = 1e-6) -> float:
    """Smallest thruster lag [s] at which the linearised loop loses stability: the start of
    the first of its :func:`unstable_bands` (the loop may be stable again above its end).

    Parameters
    ----------
    scenario : Scenario, str or Path
        The loop (its ``plant.tau`` is ignored); a shipped scenario name or YAML path.
    k : float, optional
        Boundary-layer gain ``eta/phi`` [1/s] (sets ``eta``; default: the scenario's).
    q : float, optional
        Estimator process noise [m^2/s^5] (default: the scenario's).
    perfect_state : bool
        Analyse the loop on true state instead of the Kalman filter.
    tau_max : float
        Upper end of the search [s]; ``inf`` is returned if stable up to it.
    xtol : float
        Absolute tolerance of the root [s].

    Returns
    -------
    float
        Critical ``tau`` [s]; 0.0 if unstable already without lag, ``inf`` if stable up to
        ``tau_max``.
    """
    return critical_tau_of(unstable_bands(scenario, k=k, q=q, perfect_state=perfect_state,
                                          tau_max=tau_max, xtol=xtol, first_only=True))


def critical_tau_of(bands: Sequence[tuple[float, float]] | None) -> float:
    """The critical tau [s] of :func:`unstable_bands` ``bands``: the first band's start,
    ``inf`` for no band, NaN for None (no unsaturated equilibrium)."""
    return math.nan if bands is None else bands[0][0] if bands else math.inf


def in_bands(tau: ArrayLike, bands: Sequence[tuple[float, float]]) -> np.ndarray:
    """True where ``tau`` [s] lies in one of ``bands`` (:func:`unstable_bands`)."""
    t = np.asarray(tau, dtype=float)
    out = np.zeros(t.shape, dtype=bool)
    for lo, hi in bands:
        out |= (t >= lo) & (t < hi)
    return out


def format_bands(bands: Sequence[tuple[float, float]]) -> str:
    """``'[0.068, 0.249) s, [1.177, inf) s'``; ``'none'`` for no band."""
    return ', '.join(f'[{lo:.4g}, {hi:.4g}) s' for lo, hi in bands) or 'none'


def critical_tau_grid(scenario: Scenario | str | Path,
                      k_values: Iterable[float] | None = None,
                      q_values: Iterable[float] | None = None, *,
                      perfect_state: bool = False, tau_max: float = 20.0) -> np.ndarray:
    """Critical ``tau`` [s] over a ``k x q`` grid, shape ``(len(k_values), len(q_values))``.

    ``None`` for either axis uses the scenario's value (an axis of length 1). Points without
    an unsaturated equilibrium (:class:`NoLinearEquilibrium`, e.g. ``eta`` too small for the
    current-estimate error) are NaN.
    """
    bands = unstable_bands_grid(scenario, k_values, q_values, perfect_state=perfect_state,
                                tau_max=tau_max, first_only=True)
    return np.array([[critical_tau_of(b) for b in row] for row in bands], dtype=float)


def unstable_bands_grid(scenario: Scenario | str | Path,
                        k_values: Iterable[float] | None = None,
                        q_values: Iterable[float] | None = None, *,
                        perfect_state: bool = False, tau_max: float = 20.0,
                        first_only: bool = False) -> list[list[list[tuple[float, float]] | None]]:
    """:func:`unstable_bands` over a ``k x q`` grid: ``[i][j]`` for ``k_values[i]``,
    ``q_values[j]``, None where there is no unsaturated equilibrium. ``None`` for either axis
    uses the scenario's value (an axis of length 1), as :func:`critical_tau_grid`."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    ks = [None] if k_values is None else [float(v) for v in k_values]
    qs = [None] if q_values is None else [float(v) for v in q_values]
    out: list[list[list[tuple[float, float]] | None]] = []
    for k in ks:
        row: list[list[tuple[float, float]] | None] = []
        for q in qs:
            try:
                row.append(unstable_bands(sc, k=k, q=q, perfect_state=perfect_state,
                                          tau_max=tau_max, first_only=first_only))
            except NoLinearEquilibrium:
                row.append(None)
        out.append(row)
    return out


#: Scenario fields a critical-tau boundary can be drawn over (``k = eta/phi`` or ``q``).
BOUNDARY_FIELDS = ('controller.eta', 'controller.phi', 'estimator.process_noise')


def critical_tau_along(scenario: Scenario | str | Path, field: str, values: Iterable[float], *,
                       perfect_state: bool = False, tau_max: float = 20.0) -> np.ndarray:
    """Critical ``tau`` [s] for each value of one scenario ``field`` of :data:`BOUNDARY_FIELDS`.

    ``controller.eta`` / ``controller.phi`` set ``k = eta/phi`` with the other one kept,
    ``estimator.process_noise`` sets ``q``. Points without an unsaturated equilibrium are NaN.
    """
    if field not in BOUNDARY_FIELDS:
        raise UserError(f'{field} is not allowed: the linearised boundary is drawn over one '
                         'of ' + ', '.join(BOUNDARY_FIELDS))
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    eta, phi = float(sc.controller.eta), float(sc.controller.phi)
    out = []
    for v in values:
        kw = {'q': float(v)} if field == 'estimator.process_noise' else {
            'k': float(v) / phi if field == 'controller.eta' else eta / float(v)}
        try:
            out.append(critical_tau(sc, perfect_state=perfect_state, tau_max=tau_max, **kw))
        except NoLinearEquilibrium:
            out.append(math.nan)
    return np.array(out)


def boundary_label(scenario: Scenario) -> str:
    """Legend label of the linearised boundary on a map of ``scenario``: always the paper's
    law's (this module linearises the law without lag compensation, observer or observer
    state), said so when the scenario runs any of them."""
    label = r"paper's law: linearised critical $\tau$"
    return label + '\n(features on the map not modelled)' if scenario.controller.beyond_paper \
        else label


def overlay_boundary(ax: object, scenario: Scenario, x_field: str, x_values: Iterable[float],
                     y_field: str, y_values: Iterable[float]) -> None:
    """Draw the linearised critical-tau line on a sweep heat map (``auv-servo sweep
    --overlay-analytic``): one axis must be ``plant.tau``, the other a field of
    :data:`BOUNDARY_FIELDS`."""
    if 'plant.tau' not in (x_field, y_field):
        raise UserError(f'--overlay-analytic needs plant.tau on one axis, not {x_field} x '
                         f'{y_field}')
    other, values = (y_field, y_values) if x_field == 'plant.tau' else (x_field, x_values)
    values = np.asarray(list(values), dtype=float)
    tc = critical_tau_along(scenario, other, values)
    line = (tc, values) if x_field == 'plant.tau' else (values, tc)
    ax.plot(*line, 'w--', lw=2, label=boundary_label(scenario))  # type: ignore[attr-defined]


__all__ = ['NoLinearEquilibrium', 'Equilibrium', 'equilibrium', 'kalman_gain', 'monodromy',
           'spectral_radius', 'growth_rate', 'with_overrides', 'critical_tau',
           'unstable_bands', 'unstable_bands_grid', 'critical_tau_of', 'in_bands',
           'format_bands',
           'critical_tau_grid', 'critical_tau_along', 'boundary_label', 'overlay_boundary',
           'BOUNDARY_FIELDS']
