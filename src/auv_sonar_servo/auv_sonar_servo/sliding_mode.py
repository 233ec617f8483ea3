"""Sliding-mode position controller with integral action and anti-windup (pure numpy core).

Paper eq. (3)-(11), with the control law corrected as derived in docs/control_law.md (the
printed eq. 10 swaps lambda1/lambda2, flips the drag sign and puts beta^-1 outside the root)::

    x~ = x - x_com,   x~dot = xdot - xdot_com,   dz/dt = x~,  |z| <= z_limit
    sigma  = x~dot + lambda1 x~ + lambda2 z
    u_hat  = xdot - current_hat
    n2     = xddot_com - lambda1 x~dot - lambda2 x~ + alpha_hat u_hat|u_hat| - eta B(sigma/phi)
    n      = sign(n2) sqrt(|n2| / beta_hat),   clipped to +-max_propeller_speed

``B`` is the boundary layer, ``sat`` (eq. 9) or ``tanh``. With exact model estimates this gives
``dsigma/dt = -eta B(sigma/phi)``. While the output saturates the integrator is frozen.
The law and its integrator are one text, :func:`law_step`, that a node's controller runs on
Python floats, a batch on numpy arrays and the compiled closed loop per vehicle.

Beyond the paper (all off by default, then the code path above is unchanged):
``thruster_tau_hat`` compensates thruster lag (:mod:`auv_sonar_servo.lag_compensation`),
``disturbance_observer`` cancels an observed lumped disturbance and ``observer_state`` feeds
the law the observer's smooth state (:mod:`auv_sonar_servo.disturbance_observer`); with lag
compensation on (fixed or adaptive ``tau_hat``) the law's state is predicted by the
compensation's residual lag ``tau_r`` (:func:`~auv_sonar_servo.lag_compensation.predict_state`),
all in
:meth:`SlidingModeController.step`. Enabled live, the model thrust starts from zero.

All functions broadcast over a leading batch axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike

from auv_msgs_util.errors import UserError
from auv_msgs_util.validation import require_choice, require_range, require_range_array
from auv_sonar_servo import disturbance_observer as dob
from auv_sonar_servo import lag_estimator
from auv_sonar_servo.batch_ops import (ARRAY_OPS, SCALAR_OPS, maximum, minimum, specialise,
                                       sqrt, tanh, where)
from auv_sonar_servo.lag_compensation import (compensate, predict_state, propeller_speed,
                                              scheduled_rolloff, thrust_model_step)
from auv_sonar_servo.standoff import (DEFAULT_MAX_STANDOFF, DEFAULT_MIN_STANDOFF,
                                      check_standoff_interval, reference_step)

BOUNDARY_LAYERS = ('sat', 'tanh')

_ALPHA_SI = (1.0 / 18.8) / 0.3048
_BETA_SI = (1.0 / 910024.0) * 0.3048 / (2.0 * math.pi / 60.0) ** 2


@dataclass(frozen=True, eq=False)
class SlidingModeParams:
    """Controller gains and model estimates (SI units), validated on construction.

    Attributes
    ----------
    lambda1 : float
        Surface gain on the position error [1/s], > 0.
    lambda2 : float
        Surface gain on the integral of the error [1/s^2], >= 0 (0 disables integral action).
    eta : float
        Reaching-law switching strength [m/s^2], >= 0; stability needs eta > |delta f|.
    phi : float
        Boundary-layer width [m/s], > 0.
    boundary_layer : {'sat', 'tanh'}
        Smoothing of the switching term.
    z_limit : float
        Anti-windup clamp of the error integral [m s], > 0.
    alpha_hat, beta_hat : float
        Estimates of the drag [1/m] and thrust [m/(s^2 (rad/s)^2)] coefficients, > 0.
    current_hat : float
        Estimate of the ocean current [m/s].
    max_propeller_speed : float
        Output limit [rad/s], > 0 (``inf`` for none).
    min_standoff, max_standoff : float
        Allowed stand-off [m], ``0 < min_standoff < max_standoff``: a setpoint must lie in
        ``[-max_standoff, -min_standoff]`` (:func:`auv_sonar_servo.standoff.check_setpoint`).
    setpoint_rate_limit : float
        Largest commanded speed toward a new setpoint [m/s], >= 0; 0 (default) applies
        setpoints as steps.
    thruster_tau_hat : float
        Estimated thruster lag [s], >= 0; > ``thrust_rolloff`` compensates it
        (:mod:`auv_sonar_servo.lag_compensation`); 0 (default) is the paper's law.
    thrust_rolloff : float
        Time constant [s], > 0, with which the compensated thrust follows the law's demand.
    thruster_tau_adaptive : bool
        Estimate the lag online (:mod:`auv_sonar_servo.lag_estimator`: a bank of observers
        with lags 1/8 .. 5.7x ``thruster_tau_hat``); the compensation and the observer follow
        the estimate. Needs ``thruster_tau_hat > 0``; False (default) keeps ``tau_hat`` fixed.
    disturbance_observer : bool
        Cancel the observer's lumped disturbance estimate ``d_hat`` [m/s^2] in the law
        (:mod:`auv_sonar_servo.disturbance_observer`); False (default) is the paper's law.
    observer_state : bool
        Low-chatter control: the law uses the observer's position and speed instead of its
        inputs (the input-aware estimate is smooth without lag); False (default) = the paper.
    observer_process_noise : float
        Spectral density of the disturbance random walk q_d [m^2/s^5], > 0.
    observer_measurement_noise : float
        Variance of the position input seen by the observer [m^2], > 0.
    latency_horizon_s : float
        Largest estimate age [s] the sonar-latency predictor bridges, >= 0; 0 = off
        (:mod:`auv_sonar_servo.latency_predictor`, run by the controller pipeline).
    """

    lambda1: Any = 1.0
    lambda2: Any = 1.0
    eta: Any = 0.3048
    phi: Any = 0.3048
    boundary_layer: str = 'sat'
    z_limit: Any = 1.5
    alpha_hat: Any = _ALPHA_SI
    beta_hat: Any = _BETA_SI
    current_hat: Any = -1.0 * 0.3048
    max_propeller_speed: Any = 400.0
    min_standoff: Any = DEFAULT_MIN_STANDOFF
    max_standoff: Any = DEFAULT_MAX_STANDOFF
    setpoint_rate_limit: Any = 0.0
    thruster_tau_hat: Any = 0.0
    thrust_rolloff: Any = 0.2
    thruster_tau_adaptive: bool = False
    disturbance_observer: bool = False
    observer_state: bool = False
    observer_process_noise: Any = 0.01
    observer_measurement_noise: Any = 0.00774
    latency_horizon_s: float = 0.0

    def __post_init__(self) -> None:
        checks: dict[str, dict[str, Any]] = {
            'lambda1': dict(gt=0.0, unit='1/s'),
            'lambda2': dict(ge=0.0, unit='1/s^2'),
            'eta': dict(ge=0.0, unit='m/s^2'),
            'phi': dict(gt=0.0, unit='m/s'),
            'z_limit': dict(gt=0.0, unit='m s'),
            'alpha_hat': dict(gt=0.0, unit='1/m'),
            'beta_hat': dict(gt=0.0, unit='m/(s^2 (rad/s)^2)'),
            'current_hat': dict(unit='m/s'),
            'max_propeller_speed': dict(gt=0.0, unit='rad/s', allow_inf=True),
            'min_standoff': dict(gt=0.0, unit='m'),
            'max_standoff': dict(gt=0.0, unit='m'),
            'setpoint_rate_limit': dict(ge=0.0, unit='m/s'),
            'thruster_tau_hat': dict(ge=0.0, le=60.0, unit='s'),
            'thrust_rolloff': dict(gt=0.0, le=60.0, unit='s'),
            'observer_process_noise': dict(gt=0.0, unit='m^2/s^5'),
            'observer_measurement_noise': dict(gt=0.0, unit='m^2'),
        }
        for name, bounds in checks.items():
            object.__setattr__(self, name,
                               require_range_array(name, getattr(self, name), **bounds))
        require_choice('boundary_layer', self.boundary_layer, BOUNDARY_LAYERS)
        object.__setattr__(self, 'latency_horizon_s', require_range(
            'latency_horizon_s', self.latency_horizon_s, ge=0.0, le=60.0, unit='s'))
        for name in ('disturbance_observer', 'observer_state', 'thruster_tau_adaptive'):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f'{name} = {getattr(self, name)!r} is not allowed: must be '
                                 'true or false')
        check_standoff_interval(self.min_standoff, self.max_standoff)
        # decided once (params are replaced, never changed in place): a node asks every cycle
        object.__setattr__(self, '_scalar', all(isinstance(getattr(self, name), float) for name
                                                in ('lambda1', 'lambda2', 'eta', 'phi', 'z_limit',
                                                    'alpha_hat', 'beta_hat', 'current_hat',
                                                    'max_propeller_speed',
                                                    'setpoint_rate_limit')))
        object.__setattr__(self, '_law_params', (
            self.lambda1, self.lambda2, self.eta, self.phi, self.boundary_layer == 'tanh',
            self.alpha_hat, self.beta_hat, self.current_hat, self.max_propeller_speed))

    def replace(self, **changes: Any) -> 'SlidingModeParams':
        """Return a copy with some fields changed (validated again)."""
        return replace(self, **changes)

    @property
    def lag_compensated(self) -> bool:
        """True when some ``thruster_tau_hat > 0`` (lag compensation runs)."""
        tau = self.thruster_tau_hat     # (a plain float on a node's per-step path)
        return tau > 0.0 if isinstance(tau, float) else bool(np.any(np.asarray(tau) > 0.0))

    @property
    def beyond_paper(self) -> bool:
        """True when lag compensation, the observer or observer-state control is on."""
        return self.disturbance_observer or self.observer_state or self.lag_compensated

    @property
    def lag_adaptive(self) -> bool:
        """True when the online lag estimate runs (adaptive and some ``tau_hat > 0``)."""
        return self.thruster_tau_adaptive and self.lag_compensated

    @property
    def observer_on(self) -> bool:
        """True when the disturbance observer runs (for cancellation or for its state)."""
        return bool(self.disturbance_observer or self.observer_state)


class ControlOutput(NamedTuple):
    """One controller evaluation; every field has the batch shape (numpy scalars, float64 and
    bool_, from one controller's scalar path).

    Attributes
    ----------
    n : ndarray
        Propeller speed command after the limit [rad/s].
    n_unlimited : ndarray
        Command before the limit [rad/s].
    saturated : ndarray of bool
        True where the limit was active (the integrator was frozen).
    sigma : ndarray
        Sliding surface [m/s].
    lambda1_x_err : ndarray
        Term ``lambda1 x~`` [m/s].
    lambda2_z : ndarray
        Term ``lambda2 z`` [m/s].
    z : ndarray
        Error integral used in this evaluation [m s].
    switching : ndarray
        Switching term ``eta B(sigma/phi)`` [m/s^2].
    x_err, xdot_err : ndarray
        Position [m] and velocity [m/s] errors.
    """

    n: np.ndarray | np.float64
    n_unlimited: np.ndarray | np.float64
    saturated: np.ndarray | np.bool_
    sigma: np.ndarray | np.float64
    lambda1_x_err: np.ndarray | np.float64
    lambda2_z: np.ndarray | np.float64
    z: np.ndarray | np.float64
    switching: np.ndarray | np.float64
    x_err: np.ndarray | np.float64
    xdot_err: np.ndarray | np.float64


def sat(s: ArrayLike) -> np.ndarray:
    """Saturation ``clip(s, -1, 1)`` of the normalised surface ``s = sigma/phi`` (eq. 9)."""
    return np.clip(s, -1.0, 1.0)


def boundary_layer(s: ArrayLike, kind: str = 'sat') -> np.ndarray:
    """Smoothed sign of the normalised surface ``s``: ``sat`` (eq. 9) or ``tanh``."""
    if kind == 'sat':
        return sat(s)
    if kind == 'tanh':
        return np.tanh(s)
    raise UserError(f"boundary_layer = {kind!r} is not allowed: must be one of 'sat', 'tanh'")


def sliding_surface(x_err: ArrayLike, xdot_err: ArrayLike, z: ArrayLike,
                    lambda1: np.ndarray | float, lambda2: np.ndarray | float) -> np.ndarray:
    """Sliding surface ``sigma = x~dot + lambda1 x~ + lambda2 z`` [m/s] (eq. 6)."""
    return np.asarray(xdot_err) + lambda1 * np.asarray(x_err) + lambda2 * np.asarray(z)


def integrate_error(z: Any, x_err: Any, dt: Any, z_limit: Any, frozen: Any = False) -> Any:
    """One anti-windup integrator step: ``clip(z + dt x~, -z_limit, z_limit)`` (eq. 4, 11).

    Where ``frozen`` is true (output saturated) ``z`` is kept as it is. Floats or arrays.
    """
    return where(frozen, z, minimum(maximum(z + dt * x_err, -z_limit), z_limit))


def law_step(z: Any, x: Any, xdot: Any, dt: Any, x_com: Any, xdot_com: Any, xddot_com: Any,
             lambda1: Any, lambda2: Any, eta: Any, phi: Any, tanh_layer: bool, alpha_hat: Any,
             beta_hat: Any, current_hat: Any, max_propeller_speed: Any, z_limit: Any) -> tuple:
    """THE sliding-mode law (eq. 6-10, corrected) and its anti-windup integrator
    (:func:`integrate_error`), one text on Python floats (a node's controller), on arrays (a
    batch; the :mod:`~auv_sonar_servo.batch_ops` names) and compiled per vehicle
    (:mod:`auv_plant_sim.sim.compiled`).

    For the integral ``z`` [m s], estimated position ``x`` [m] and speed ``xdot`` [m/s] and
    the commanded position ``x_com`` [m], speed ``xdot_com`` [m/s] and acceleration
    ``xddot_com`` [m/s^2]; ``tanh_layer`` picks the boundary layer. ``z`` is re-clamped to
    ``+-z_limit`` first (the limit may have been lowered live). Returns ``(n, n_unlimited,
    saturated, sigma, lambda1_x_err, lambda2_z, z, switching, x_err, xdot_err, z_next)``: the
    :class:`ControlOutput` fields and the integral after ``dt`` [s] (held while the command
    saturates).
    """
    z = minimum(maximum(z, -z_limit), z_limit)
    x_err = x - x_com
    xdot_err = xdot - xdot_com
    l1x = lambda1 * x_err
    l2z = lambda2 * z
    sigma = xdot_err + l1x + l2z
    s = sigma / phi
    switching = eta * (tanh(s) if tanh_layer else minimum(maximum(s, -1.0), 1.0))
    u_hat = xdot - current_hat
    n2 = (xddot_com - lambda1 * xdot_err - lambda2 * x_err
          + alpha_hat * u_hat * abs(u_hat) - switching)
    root = sqrt(abs(n2) / beta_hat)
    n_unlimited = where(n2 < 0.0, -root, root)          # sign(n2) sqrt(|n2| / beta_hat)
    n = minimum(maximum(n_unlimited, -max_propeller_speed), max_propeller_speed)
    saturated = abs(n_unlimited) > max_propeller_speed
    z_next = integrate_error(z, x_err, dt, z_limit, saturated)
    return (n, n_unlimited, saturated, sigma, l1x, l2z, z, switching, x_err, xdot_err, z_next)


def control_law(params: SlidingModeParams, x: ArrayLike, xdot: ArrayLike, z: ArrayLike,
                x_com: ArrayLike = 0.0, xdot_com: ArrayLike = 0.0,
                xddot_com: ArrayLike = 0.0) -> ControlOutput:
    """Evaluate the sliding-mode law (:func:`law_step` on arrays, without the integrator step)
    for estimated position ``x`` [m] and speed ``xdot`` [m/s].

    Parameters
    ----------
    params : SlidingModeParams
        Gains and model estimates.
    x, xdot : array_like
        Estimated ground position [m] and speed [m/s].
    z : array_like
        Clamped error integral [m s].
    x_com, xdot_com, xddot_com : array_like
        Commanded position [m], speed [m/s] and acceleration [m/s^2].

    Returns
    -------
    ControlOutput
        The command and every term of the surface.
    """
    out = _ARRAY.law_step(np.asarray(z, dtype=float), np.asarray(x, dtype=float),
                          np.asarray(xdot, dtype=float), 0.0, x_com, xdot_com, xddot_com,
                          *_law_params(params), math.inf)     # z as given: no clamp
    return ControlOutput(*out[:10])


class SlidingModeController:
    """Stateful wrapper holding the error integral of a batch of controllers.

    Parameters
    ----------
    params : SlidingModeParams
        Gains and estimates; may be replaced between steps (``controller.params = ...``).
    batch_shape : tuple of int
        Number of independent controllers.
    """

    def __init__(self, params: SlidingModeParams, batch_shape: tuple[int, ...] = ()) -> None:
        self.params = params
        self.batch_shape = tuple(batch_shape)
        self.z = np.zeros(self.batch_shape)
        #: Rate-limited commanded position [m]; NaN until the first step with the limit on.
        self.x_ref = np.full(self.batch_shape, np.nan)
        self._reset_beyond()

    def reset(self) -> None:
        """Zero the error integral and forget the rate-limited commanded position."""
        self.z = np.zeros(self.batch_shape)
        self.x_ref = np.full(self.batch_shape, np.nan)
        self._reset_beyond()

    def _reset_beyond(self) -> None:
        #: Model thrust per unit mass of the commands sent [m/s^2] (lag compensation, observer).
        self.f_hat = np.zeros(self.batch_shape)
        self._f_interval = np.zeros(self.batch_shape)   # mean model thrust over the last dt
        self._f_start = np.zeros(self.batch_shape)
        self._dt_prev = 0.0
        self._saturated = np.zeros(self.batch_shape, dtype=bool)   # last command at its limit
        self.observer = dob.initial(self.batch_shape)
        #: Online lag estimate: the observer bank (None until adaptive control first runs).
        self.lag_bank: lag_estimator.LagBank | None = None

    @property
    def tau_estimate(self) -> np.ndarray:
        """The lag the compensation uses [s]: the online estimate when adaptive, else
        ``thruster_tau_hat``."""
        p = self.params
        if p.lag_adaptive and self.lag_bank is not None:
            return lag_estimator.tau_estimate(self.lag_bank, p.thruster_tau_hat)
        return np.broadcast_to(np.asarray(p.thruster_tau_hat, dtype=float),
                               self.batch_shape).copy()

    @property
    def tau_online(self) -> tuple[np.ndarray, np.ndarray]:
        """The online lag estimate [s] and its spread (:func:`lag_estimator.tau_log_spread`,
        dimensionless), NaN where the lag is not estimated online (``lag_adaptive`` off or
        ``thruster_tau_hat = 0``); before the first step the bank's equal-weight values."""
        p = self.params
        if not p.lag_adaptive:
            nan = np.full(self.batch_shape, np.nan)
            return nan, nan.copy()
        bank = self.lag_bank if self.lag_bank is not None else lag_estimator.initial(
            self.batch_shape)
        on = np.asarray(p.thruster_tau_hat) > 0.0
        tau = lag_estimator.tau_estimate(bank, np.where(on, p.thruster_tau_hat, 1.0))
        return np.where(on, tau, np.nan), np.where(on, lag_estimator.tau_log_spread(bank),
                                                   np.nan)

    @property
    def tau_log_uncertainty(self) -> np.ndarray:
        """Uncertainty of the online lag estimate (:func:`lag_estimator.tau_log_uncertainty`,
        dimensionless, in ln tau), NaN where the lag is not estimated online."""
        p = self.params
        if not p.lag_adaptive:
            return np.full(self.batch_shape, np.nan)
        bank = self.lag_bank if self.lag_bank is not None else lag_estimator.initial(
            self.batch_shape)
        return np.where(np.asarray(p.thruster_tau_hat) > 0.0,
                        lag_estimator.tau_log_uncertainty(bank), np.nan)

    @property
    def d_hat(self) -> np.ndarray:
        """Observer estimate of the lumped disturbance acceleration [m/s^2] (NaN when off)."""
        return self.observer.x[..., 2]

    @property
    def d_hat_variance(self) -> np.ndarray:
        """Variance of :attr:`d_hat` [m^2/s^4]."""
        return self.observer.P[..., 2, 2]

    def command_sent(self, n: ArrayLike, dt: float, replaces_step: bool = False) -> None:
        """Tell the controller that ``n`` [rad/s] was sent for the next ``dt`` [s] (failsafe).

        With ``replaces_step`` it replaces the command of this cycle's :meth:`step`; without
        (a node in failsafe, no step) the observer predicts over the cycle unmeasured. Only the
        model thrust and the observer of the beyond-the-paper features depend on it.
        """
        p = self.params
        if not p.beyond_paper:
            return
        if p.lag_adaptive and self.lag_bank is not None:
            self._saturated = np.abs(np.asarray(n, dtype=float)) >= p.max_propeller_speed
            if not replaces_step:
                nan = np.full(self.batch_shape, np.nan)
                self.lag_bank = lag_estimator.observe(
                    self.lag_bank, nan, nan, p.alpha_hat, p.current_hat, self._dt_prev,
                    p.observer_process_noise, p.observer_measurement_noise)
            self.lag_bank = lag_estimator.advance_thrust(self.lag_bank, n, p.beta_hat,
                                                         p.thruster_tau_hat, dt,
                                                         from_start=replaces_step)
            self.f_hat, self.observer = lag_estimator.mixed(self.lag_bank)
            self._dt_prev = dt
            return
        if replaces_step:
            self._advance_thrust(np.asarray(n, dtype=float), dt, self._f_start)
        else:
            if p.observer_on:
                nan = np.full(self.batch_shape, np.nan)
                self.observer = dob.step(self.observer, nan, nan, self._f_interval,
                                         p.alpha_hat, p.current_hat, self._dt_prev,
                                         p.observer_process_noise,
                                         p.observer_measurement_noise)
            self._advance_thrust(np.asarray(n, dtype=float), dt, self.f_hat)

    def _advance_thrust(self, n: np.ndarray, dt: float, f_start: np.ndarray) -> None:
        p = self.params
        self.f_hat = thrust_model_step(f_start, n, p.beta_hat, p.thruster_tau_hat, dt)
        self._f_interval = 0.5 * (f_start + self.f_hat)
        self._f_interval = np.where(np.asarray(p.thruster_tau_hat) > 0.0, self._f_interval,
                                    self.f_hat)
        self._dt_prev = dt

    def _step_beyond(self, x: ArrayLike, xdot: ArrayLike, dt: float, x_com: ArrayLike,
                     xdot_com: ArrayLike, xddot_com: ArrayLike) -> ControlOutput:
        # The paper's law with the observer, observer-state and lag-compensation extensions.
        p = self.params
        adaptive = p.lag_adaptive
        tau_law: ArrayLike = p.thruster_tau_hat
        if adaptive:
            if self.lag_bank is None:
                self.lag_bank = lag_estimator.initial(self.batch_shape)
            # a command at the propeller limit says nothing about the lag (every member's
            # thrust tends to the same limit thrust): the likelihoods are held after one
            excited = ~np.asarray(self._saturated, dtype=bool)
            self.lag_bank = lag_estimator.observe(
                self.lag_bank, x, xdot, p.alpha_hat, p.current_hat, self._dt_prev,
                p.observer_process_noise, p.observer_measurement_noise, excited)
            self.f_hat, self.observer = lag_estimator.mixed(self.lag_bank)
            tau_law = np.where(np.asarray(p.thruster_tau_hat) > 0.0,
                               lag_estimator.tau_estimate(self.lag_bank, p.thruster_tau_hat),
                               0.0)
        elif p.observer_on:
            self.observer = dob.step(self.observer, x, xdot, self._f_interval, p.alpha_hat,
                                     p.current_hat, self._dt_prev, p.observer_process_noise,
                                     p.observer_measurement_noise)
        x_law: ArrayLike
        xdot_law: ArrayLike
        if p.observer_state:
            x_law = np.where(np.isfinite(self.observer.x[..., 0]), self.observer.x[..., 0], x)
            xdot_law = np.where(np.isfinite(self.observer.x[..., 1]), self.observer.x[..., 1],
                                xdot)
        else:
            x_law, xdot_law = x, xdot
        tau_r = scheduled_rolloff(tau_law, p.thrust_rolloff)
        if p.lag_compensated:
            x_law, xdot_law = self._predicted(x_law, xdot_law, tau_law, tau_r)
        self.z = np.clip(self.z, -p.z_limit, p.z_limit)
        out = control_law(p, x_law, xdot_law, self.z, x_com, xdot_com, xddot_com)
        a_des = p.beta_hat * out.n_unlimited * np.abs(out.n_unlimited)
        if p.disturbance_observer:
            a_des = a_des - np.nan_to_num(self.d_hat)
        a_cmd = compensate(a_des, self.f_hat, tau_law, tau_r)
        n_unlimited = propeller_speed(a_cmd, p.beta_hat)
        n = np.clip(n_unlimited, -p.max_propeller_speed, p.max_propeller_speed)
        saturated = np.abs(n_unlimited) > p.max_propeller_speed
        self._f_start = self.f_hat
        if adaptive and self.lag_bank is not None:
            self.lag_bank = lag_estimator.advance_thrust(self.lag_bank, n, p.beta_hat,
                                                         p.thruster_tau_hat, dt)
            self.f_hat = lag_estimator.mixed(self.lag_bank)[0]
            self._dt_prev = dt
        else:
            self._advance_thrust(n, dt, self.f_hat)
        self.z = _ARRAY.integrate_error(self.z, out.x_err, dt, p.z_limit, saturated)
        self._saturated = saturated
        return out._replace(n=n, n_unlimited=n_unlimited, saturated=saturated)

    def _predicted(self, x: ArrayLike, xdot: ArrayLike, tau_law: ArrayLike,
                   tau_r: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        # The compensated thrust lags the demand by tau_r, whether tau_hat is fixed or
        # estimated online: the law sees its state tau_r ahead under the model acceleration
        # (lag_compensation.predict_state) wherever the lag is compensated (tau_law > 0).
        # The acceleration is the observer's where it runs, else the drag model's at the
        # law's own state (no disturbance estimate).
        p = self.params
        if p.observer_on:
            state = np.where(np.isfinite(self.observer.x), self.observer.x, 0.0)
        else:
            state = np.stack(np.broadcast_arrays(np.asarray(x, dtype=float),
                                                 np.asarray(xdot, dtype=float), 0.0), axis=-1)
        accel = dob.model_acceleration(state, self.f_hat, p.alpha_hat, p.current_hat)
        horizon = np.where(np.asarray(tau_law) > 0.0, tau_r, 0.0)
        return predict_state(x, xdot, accel, horizon)

    def _reference(self, x: ArrayLike, dt: float, x_com: ArrayLike,
                   xdot_com: ArrayLike) -> tuple[Any, Any]:
        # With setpoint_rate_limit > 0 the command ramps from where the vehicle was at the
        # first step (or from the previous command) toward x_com; otherwise x_com is a step.
        limit = self.params.setpoint_rate_limit
        if (limit == 0.0) if isinstance(limit, float) else not np.any(np.asarray(limit) > 0.0):
            if self.batch_shape or not np.isnan(self.x_ref):   # (limit switched off live)
                self.x_ref = np.full(self.batch_shape, np.nan)
            return x_com, xdot_com
        start = np.where(np.isnan(self.x_ref), np.asarray(x, dtype=float), self.x_ref)
        x_ref, xdot_ref = reference_step(start, x_com, limit, dt)
        self.x_ref = np.where(np.asarray(limit) > 0.0, x_ref, np.nan)
        on = np.asarray(limit) > 0.0
        xdot = np.where(on, xdot_ref, xdot_com)
        if np.ndim(x_ref) == 0:
            return float(x_ref), float(xdot)
        return x_ref, xdot

    def step(self, x: ArrayLike, xdot: ArrayLike, dt: float, x_com: ArrayLike = 0.0,
             xdot_com: ArrayLike = 0.0, xddot_com: ArrayLike = 0.0) -> ControlOutput:
        """Evaluate the law with the current integral, then advance the integral by ``dt`` [s]."""
        require_range('dt', dt, ge=0.0, unit='s')
        p = self.params
        x_com, xdot_com = self._reference(x, dt, x_com, xdot_com)
        if p.beyond_paper:
            return self._step_beyond(x, xdot, dt, x_com, xdot_com, xddot_com)
        if not self.batch_shape and _scalar_params(p) and all(
                isinstance(v, (float, int)) for v in (x, xdot, x_com, xdot_com, xddot_com)):
            # one controller on Python floats (a node's step): no numpy per-call overhead;
            # all Python numbers here (the isinstance check above, which mypy cannot narrow)
            sx, sxdot, sx_com, sxdot_com, sxddot_com = cast(
                tuple[float, float, float, float, float], (x, xdot, x_com, xdot_com, xddot_com))
            (n, n_unlimited, saturated, sigma, l1x, l2z, z, switching, x_err, xdot_err,
             z_next) = _SCALAR.law_step(float(self.z), float(sx), float(sxdot), dt,
                                        float(sx_com), float(sxdot_com), float(sxddot_com),
                                        *_law_params(p), p.z_limit)
            self.z = np.asarray(z_next)
            f = np.float64
            return ControlOutput(f(n), f(n_unlimited), np.bool_(saturated), f(sigma), f(l1x),
                                 f(l2z), f(z), f(switching), f(x_err), f(xdot_err))
        *terms, z_next = _ARRAY.law_step(self.z, np.asarray(x, dtype=float),
                                         np.asarray(xdot, dtype=float), dt, x_com, xdot_com,
                                         xddot_com, *_law_params(p), p.z_limit)
        self.z = z_next
        return ControlOutput(*terms)


def _law_params(p: SlidingModeParams) -> tuple:
    # law_step's parameters from lambda1 to max_propeller_speed (computed once, in
    # SlidingModeParams.__post_init__: params are replaced, never changed in place)
    return cast(tuple, p.__dict__['_law_params'])


def _scalar_params(p: SlidingModeParams) -> bool:
    # every law parameter a plain float (computed in SlidingModeParams.__post_init__)
    return cast(bool, p.__dict__['_scalar'])


# the rules specialised once: to Python floats (a node) and to numpy arrays (a batch)
_SCALAR = specialise(SCALAR_OPS, integrate_error, law_step)
_ARRAY = specialise(ARRAY_OPS, integrate_error, law_step)
