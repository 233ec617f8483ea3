"""Surge dynamics of the NPS AUV II with ocean current and thruster lag (pure numpy core).

Equations (paper eq. 1, 2, 12, 13; SI units)::

    du/dt   = -alpha u|u| + f_c                      water-relative surge speed u [m/s]
    dx/dt   = u + current                            ground position x [m]
    df_c/dt = -(1/tau) f_c + (beta/tau) n|n|         lagged thrust per unit mass f_c [m/s^2]

With ``tau == 0`` the thrust follows the propeller at once, ``f_c = beta n|n|`` (eq. 1).
That is the default ``thruster_model = 'first_order'``; :class:`SurgeParams` also selects a
``zero_order``, a ``yoerger`` and a ``bessa`` thruster, a deadband, a reverse/forward thrust
ratio and a thrust rate limit (:func:`thruster_rk4`; ``docs/thruster_models.md``).

Every function works on a leading batch axis: the state is an array of shape ``(..., 3)``
holding ``[x, u, f_c]`` and the propeller speed ``n`` broadcasts against ``state[..., 0]``,
so the same code steps one vehicle in a ROS node and 10,000 in a parameter sweep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, SupportsFloat, cast

import numpy as np
from numpy.typing import ArrayLike

from auv_msgs_util.validation import require_range_array
from auv_msgs_util.errors import UserError
from auv_msgs_util.validation import require_choice
from auv_plant_sim.plant import thruster as _thruster
from auv_plant_sim.plant.thruster import BESSA, THRUSTER_MODELS, YOERGER, thruster_stages
from auv_sonar_servo.batch_ops import (ARRAY_OPS, SCALAR_OPS, amax, isfinite, maximum,
                                       specialise, sqrt, where)

#: Paper drag coefficient, 1/18.8 ft^-1 converted to 1/m.
ALPHA_SI: float = (1.0 / 18.8) / 0.3048
#: Paper thrust coefficient, 1/910024 ft/(s^2 rpm^2) converted to m/(s^2 (rad/s)^2).
BETA_SI: float = (1.0 / 910024.0) * 0.3048 / (2.0 * math.pi / 60.0) ** 2

X, U, F_C = 0, 1, 2
STATE_SIZE = 3

#: The paper's trim propeller speed [rad/s]: ``beta n^2 = alpha u^2`` at the -4 ft/s current
#: (about 92 rad/s), the default ``thruster_reference_speed``.
TRIM_PROPELLER_SPEED: float = 4.0 * 0.3048 * math.sqrt(ALPHA_SI / BETA_SI)


@dataclass(frozen=True, eq=False)
class SurgeParams:
    """Physical parameters of the surge model, validated on construction.

    Any field may be a scalar or an array broadcastable against the batch shape (one value
    per scenario in a sweep).

    Attributes
    ----------
    alpha : float
        Quadratic drag coefficient [1/m], > 0. Default: the paper's 1/18.8 ft^-1.
    beta : float
        Bollard-pull thrust coefficient [m/(s^2 (rad/s)^2)], > 0. Default: the paper's value.
    current : float
        Ocean current along the surge axis [m/s], finite. Default: the paper's -4 ft/s.
    tau : float
        Thruster lag time constant [s], >= 0; 0 disables the lag.
    max_propeller_speed : float
        Propeller speed limit [rad/s], > 0 (``inf`` for none). Commands are clipped to it.
    mass : float
        Vehicle mass including added mass [kg], > 0; only used to report thrust in newtons.
    thruster_model : {'first_order', 'zero_order', 'yoerger', 'bessa'}
        One for the whole batch. ``first_order`` (default): the thrust lags ``beta n|n|`` by
        ``tau``. ``zero_order``: the thrust is ``beta n|n|`` at once (needs ``tau = 0``).
        ``yoerger`` and ``bessa`` (need ``tau > 0``): the third state is the propeller speed
        ``w`` [rad/s], driven by the command ``n`` as Yoerger, Cooke & Slotine (1990) and
        Bessa, Dutra & Kreuzer (2008) model the motor
        (:func:`~auv_plant_sim.plant.thruster.propeller_accel`), the thrust
        ``beta w|w|``. Their constants are derived so that the steady state under a held
        ``n`` is ``w = n`` (the thrust the bollard thrust ``beta n|n|`` of the command) and
        the time constant of the linearisation at ``w = thruster_reference_speed`` is ``tau``:
        Yoerger ``dw/dt = k_q (n|n| - w|w|)`` with ``k_q = 1 / (2 tau w_r)``; Bessa
        ``dw/dt = k_l (n - w) + k_q (n|n| - w|w|)`` with ``k_l = phi / tau`` and
        ``k_q = (1 - phi) / (2 tau w_r)``, ``phi`` = ``bessa_viscous_fraction``.
    deadband : float
        Propeller speed below which no thrust is made [rad/s], >= 0 (default 0): of the
        command ``n`` (first and zero order) or of the propeller ``w`` (Yoerger, Bessa).
    reverse_thrust_ratio : float
        Reverse over forward thrust at the same propeller speed, > 0 (default 1).
    thrust_rate_limit : float
        Largest rate of the thrust per unit mass [m/s^3], >= 0; 0 (default) is none (as the
        controller's ``setpoint_rate_limit``, and a ROS parameter cannot hold ``inf``).
    thruster_reference_speed : float
        Propeller speed ``w_r`` [rad/s], > 0, at which the Yoerger and Bessa thrusters' time
        constant is ``tau``; default the paper's trim, :data:`TRIM_PROPELLER_SPEED`.
    bessa_viscous_fraction : float
        Share ``phi`` in [0, 1] of the Bessa motor's damping at ``w_r`` that is viscous
        (linear in ``w``), default 0.5; 0 is the Yoerger model.
    """

    alpha: Any = ALPHA_SI
    beta: Any = BETA_SI
    current: Any = -4.0 * 0.3048
    tau: Any = 0.0
    max_propeller_speed: Any = 400.0
    mass: Any = 215.0
    thruster_model: str = 'first_order'
    deadband: Any = 0.0
    reverse_thrust_ratio: Any = 1.0
    thrust_rate_limit: Any = 0.0
    thruster_reference_speed: Any = TRIM_PROPELLER_SPEED
    bessa_viscous_fraction: Any = 0.5

    def __post_init__(self) -> None:
        checks: dict[str, dict[str, Any]] = {
            'alpha': dict(gt=0.0, unit='1/m'),
            'beta': dict(gt=0.0, unit='m/(s^2 (rad/s)^2)'),
            'current': dict(unit='m/s'),
            'tau': dict(ge=0.0, unit='s'),
            'max_propeller_speed': dict(gt=0.0, unit='rad/s', allow_inf=True),
            'mass': dict(gt=0.0, unit='kg'),
            'deadband': dict(ge=0.0, unit='rad/s'),
            'reverse_thrust_ratio': dict(gt=0.0, le=100.0),
            'thrust_rate_limit': dict(ge=0.0, unit='m/s^3', allow_inf=True),
            'thruster_reference_speed': dict(gt=0.0, unit='rad/s'),
            'bessa_viscous_fraction': dict(ge=0.0, le=1.0),
        }
        for name, bounds in checks.items():
            object.__setattr__(self, name,
                               require_range_array(name, getattr(self, name), **bounds))
        model = require_choice('thruster_model', self.thruster_model, THRUSTER_MODELS)
        tau = np.asarray(self.tau)
        if model == 'zero_order' and np.any(tau != 0.0):
            raise UserError(f'tau = {self.tau} is not allowed with thruster_model zero_order: '
                             'must be 0 (s)')
        if model in ('yoerger', 'bessa') and np.any(tau <= 0.0):
            raise UserError(f'tau = {self.tau} is not allowed with thruster_model {model}: '
                             'must be > 0 (s), its time constant at thruster_reference_speed')
        # computed once (the fields never change in place): a node's step asks every period
        object.__setattr__(self, '_scalar', all(
            isinstance(getattr(self, f), float) for f in
            ('alpha', 'beta', 'current', 'tau', 'max_propeller_speed', 'mass') + THRUSTER_FIELDS))
        # the vehicles with the paper's thruster (a bool, or one per vehicle of a sweep)
        paper = (model == 'first_order') & (np.asarray(self.deadband) == 0.0) & (
            np.asarray(self.reverse_thrust_ratio) == 1.0) & (
            np.asarray(self.thrust_rate_limit) == 0.0)
        object.__setattr__(self, '_paper_thruster', paper)
        object.__setattr__(self, '_thruster_default', bool(np.all(paper)))

    def replace(self, **changes: Any) -> 'SurgeParams':
        """Return a copy with some fields changed (validated again)."""
        return replace(self, **changes)

    @property
    def is_scalar(self) -> bool:
        """True when every field is a plain float (one vehicle, not a sweep)."""
        return cast(bool, self.__dict__['_scalar'])

    @property
    def thruster_default(self) -> bool:
        """True for the paper's thruster: ``first_order`` without deadband, with equal
        reverse thrust and no rate limit (the plant steps as it always has)."""
        return cast(bool, self.__dict__['_thruster_default'])

    def thruster(self) -> tuple[Any, ...]:
        """The thruster constants :func:`thruster_rk4` takes: ``(model code, beta, deadband,
        reverse_thrust_ratio, rate limit, tau, k_l [1/s], k_q [1/rad])`` (floats, or arrays
        of the batch): the rate limit ``inf`` where ``thrust_rate_limit`` is 0 (none), ``k_l``
        and ``k_q`` as the class docstring derives them (0 for first and zero order)."""
        cache = self.__dict__.setdefault('_batch_cache', {})
        if 'thruster' in cache:
            return cast(tuple, cache['thruster'])
        model = THRUSTER_MODELS.index(self.thruster_model)
        tau = np.asarray(self.tau, dtype=float)
        safe = np.where(tau > 0.0, tau, 1.0)
        phi = np.asarray(self.bessa_viscous_fraction if model == BESSA else 0.0)
        k_l = phi / safe if model >= YOERGER else 0.0 * safe
        k_q = (1.0 - phi) / (2.0 * safe * self.thruster_reference_speed) if model >= YOERGER \
            else 0.0 * safe
        rate = np.asarray(self.thrust_rate_limit, dtype=float)
        out = (float(model), self.beta, self.deadband, self.reverse_thrust_ratio,
               np.where(rate > 0.0, rate, math.inf), self.tau, k_l, k_q)
        cache['thruster'] = tuple(float(v) if np.ndim(v) == 0 else v for v in out)
        return cast(tuple, cache['thruster'])


#: The thruster fields of :class:`SurgeParams` besides ``thruster_model`` (SI, per vehicle).
THRUSTER_FIELDS = ('deadband', 'reverse_thrust_ratio', 'thrust_rate_limit',
                   'thruster_reference_speed', 'bessa_viscous_fraction')


def initial_state(batch_shape: tuple[int, ...] = (), x0: ArrayLike = 0.0,
                  u0: ArrayLike = 0.0) -> np.ndarray:
    """Return a state array ``(*batch_shape, 3)`` at position ``x0`` [m], speed ``u0`` [m/s].

    The lagged thrust starts at zero, like a propeller at rest.
    """
    state = np.zeros(tuple(batch_shape) + (STATE_SIZE,))
    state[..., X] = x0
    state[..., U] = u0
    return state


def bollard_thrust(n: ArrayLike, beta: ArrayLike) -> np.ndarray:
    """Thrust per unit mass ``beta n|n|`` [m/s^2] of propeller speed ``n`` [rad/s]."""
    n = np.asarray(n, dtype=float)
    return beta * n * np.abs(n)


def clip_propeller_speed(n: ArrayLike, params: SurgeParams) -> np.ndarray:
    """Clip propeller speed ``n`` [rad/s] to ``+-params.max_propeller_speed``."""
    limit = params.max_propeller_speed
    return np.clip(np.asarray(n, dtype=float), -limit, limit)


def surge_derivatives(state: ArrayLike, n: ArrayLike, params: SurgeParams) -> np.ndarray:
    """Right-hand side ``d[x, u, f_c]/dt`` of the surge model (for ODE solvers and checks)."""
    state = np.asarray(state, dtype=float)
    n = clip_propeller_speed(n, params)
    u = state[..., U]
    f_cmd = bollard_thrust(n, params.beta)
    out = np.empty_like(state)
    tau = np.asarray(params.tau, dtype=float)
    lagged = tau > 0.0
    f = np.where(lagged, state[..., F_C], f_cmd)
    out[..., X] = u + params.current
    out[..., U] = -params.alpha * u * np.abs(u) + f
    out[..., F_C] = np.where(lagged, (f_cmd - state[..., F_C]) / np.where(lagged, tau, 1.0), 0.0)
    return out


def surge_step(state: ArrayLike, n: ArrayLike, params: SurgeParams, dt: float,
               substeps: int = 1) -> np.ndarray:
    """Advance the surge model by ``dt`` seconds with the propeller speed held (zero-order hold).

    The lagged thrust is integrated exactly (its ODE is linear under a held ``n``); ``x`` and
    ``u`` use classical Runge-Kutta 4 on ``substeps`` equal sub-steps, with the exact thrust
    evaluated at each stage time. The error against an adaptive solver is below 1e-6 m over
    the paper's 60 s step response at ``dt = 0.01`` s.

    Parameters
    ----------
    state : array_like, shape (..., 3)
        ``[x, u, f_c]`` in m, m/s, m/s^2.
    n : array_like
        Commanded propeller speed [rad/s], broadcast against the batch; clipped to the limit.
    params : SurgeParams
        Model parameters.
    dt : float
        Step length [s], > 0.
    substeps : int
        RK4 sub-steps per step (>= 1).

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        The new state (a new array; the input is not modified).
    """
    if not dt > 0.0 or not math.isfinite(dt):
        raise ValueError(f'dt = {dt} is not allowed: must be > 0 and finite (s)')
    state = np.asarray(state, dtype=float)
    h = dt / substeps
    if not params.thruster_default:
        out = _thruster_step(state, n, params, h, substeps)
        paper = params.__dict__['_paper_thruster']
        if not np.any(paper):
            return out
        # a sweep with the paper's thruster in some vehicles: theirs as in a run of their own
        cache = params.__dict__.setdefault('_batch_cache', {})
        if 'paper' not in cache:
            cache['paper'] = params.replace(deadband=0.0, reverse_thrust_ratio=1.0,
                                            thrust_rate_limit=0.0)
        return np.where(paper[..., None], surge_step(state, n, cache['paper'], dt, substeps), out)
    lag: Any
    if (state.shape == (STATE_SIZE,) and params.is_scalar
            and (isinstance(n, float) or np.ndim(n) == 0)):
        # One vehicle (a node's step): the same arithmetic on Python floats, which avoids
        # numpy's per-call overhead on 0-d arrays (about 10x faster, bit for bit the same).
        limit = params.max_propeller_speed
        # a number here; the limit is a float (params.is_scalar)
        n = cast(float, min(max(float(cast(SupportsFloat, n)), -limit), limit))
        tau = params.tau
        lag = (True, math.exp(-0.5 * h / tau), math.exp(-h / tau)) if tau > 0.0 else None
        x0, u0, f0 = state.tolist()
        x, u, f_c = rk4(x0, u0, f0, params.beta * n * abs(n), lag, -params.alpha,
                         h * params.current, h, substeps, None)
        return np.array([x, u, f_c])
    n = clip_propeller_speed(n, params)
    neg_alpha, h_current, lag = _batch_constants(params, h)
    f_inf = bollard_thrust(n, params.beta)
    shape = np.broadcast_shapes(state.shape[:-1], np.shape(f_inf), np.shape(neg_alpha),
                                np.shape(h_current), np.shape(lag[0]) if lag else ())
    x, u, f_c = (state[..., i].copy() if state.shape[:-1] == shape else
                 np.broadcast_to(state[..., i], shape).copy() for i in (X, U, F_C))
    x, u, f_c = rk4(x, u, f_c, np.broadcast_to(f_inf, shape), lag, neg_alpha, h_current, h,
                     substeps, shape)
    out = np.empty(shape + (STATE_SIZE,))
    out[..., X] = x
    out[..., U] = u
    out[..., F_C] = f_c
    return out


def _thruster_step(state: np.ndarray, n: ArrayLike, params: SurgeParams, h: float,
                   substeps: int) -> np.ndarray:
    """:func:`surge_step` of a thruster other than the paper's (:func:`thruster_rk4`)."""
    if (state.shape == (STATE_SIZE,) and params.is_scalar
            and (isinstance(n, float) or np.ndim(n) == 0)):
        limit = params.max_propeller_speed
        n = min(max(float(cast(SupportsFloat, n)), -limit), limit)
        x0, u0, s0 = state.tolist()
        return np.array(_SCALAR.thruster_rk4(x0, u0, s0, n, params.thruster(), -params.alpha,
                                             h * params.current, h, substeps))
    n = clip_propeller_speed(n, params)
    th = params.thruster()
    neg_alpha, h_current = -params.alpha, h * params.current
    shape = np.broadcast_shapes(state.shape[:-1], np.shape(n), np.shape(neg_alpha),
                                np.shape(h_current), *(np.shape(v) for v in th))
    x, u, s = (np.broadcast_to(state[..., i], shape).copy() for i in (X, U, F_C))
    th = tuple(np.broadcast_to(v, shape) for v in th[1:])
    x, u, s = _ARRAY.thruster_rk4(x, u, s, np.broadcast_to(n, shape),
                                  (THRUSTER_MODELS.index(params.thruster_model),) + th,
                                  neg_alpha, h_current, h, substeps)
    return np.stack([x, u, s], axis=-1)


def _batch_constants(params: SurgeParams, h: float) -> tuple[Any, ...]:
    """``-alpha``, ``h current`` and the thrust lag's ``(on, decay over h/2, decay over h)``
    (None without lag) for sub-step ``h`` [s], computed once per ``(params, h)`` (params are
    replaced, never changed in place)."""
    cache = params.__dict__.setdefault('_batch_cache', {})
    if h not in cache:
        tau = np.asarray(params.tau, dtype=float)
        lag = None
        if bool(np.any(tau > 0.0)):
            safe_tau = np.where(tau > 0.0, tau, 1.0)
            lag_on = tau > 0.0
            lag = (lag_on, np.where(lag_on, np.exp(-0.5 * h / safe_tau), 0.0),
                   np.where(lag_on, np.exp(-h / safe_tau), 0.0))
        cache[h] = (-params.alpha, h * params.current, lag)
    return cast(tuple, cache[h])


def surge_accel(u: Any, neg_alpha: Any, f: Any) -> Any:
    """Surge acceleration ``-alpha u|u| + f`` [m/s^2] (``neg_alpha`` = ``-alpha``): THE drag
    rule of :func:`rk4`'s four stages (:func:`surge_derivatives` keeps its own, an oracle
    for the ODE solvers); a new array (or float), updated in place after the first product."""
    k = u * neg_alpha
    k *= abs(u)
    k += f
    return k


def rk4(x: Any, u: Any, f_c: Any, f_inf: Any, lag: Any, neg_alpha: Any, h_current: Any,
         h: float, substeps: int, shape: tuple[int, ...] | None) -> tuple[Any, Any, Any]:
    """``substeps`` RK4 sub-steps of ``h`` [s] for ``x`` and ``u`` with the exact lagged
    thrust at each stage: THE surge integrator, on Python floats (``shape`` None) or on
    batch arrays of ``shape``. Written in augmented assignments, which rebind a float and
    update a fresh array in place, so one text serves both at full speed (a float step about
    0.8 us) and one vehicle and a batch agree bit for bit. ``x`` is updated in place: the
    caller passes a copy."""
    for _ in range(substeps):
        if lag is not None:      # f(t) = f_inf + (f0 - f_inf) * exp(-t / tau)
            f0 = np.where(lag[0], f_c, f_inf) if shape is not None else f_c
            f_end = f0 - f_inf
            f_half = f_end * lag[1]
            f_half += f_inf
            f_end *= lag[2]
            f_end += f_inf
        else:
            f0 = f_half = f_end = f_inf
        x, u = rk4_stages(x, u, f0, f_half, f_half, f_end, neg_alpha, h_current, h)
        f_c = f_end
    return x, u, f_c


def rk4_stages(x: Any, u: Any, f1: Any, f2: Any, f3: Any, f4: Any, neg_alpha: Any,
               h_current: Any, h: float) -> tuple[Any, Any]:
    """One classical RK4 sub-step of ``h`` [s] for ``x`` [m] and ``u`` [m/s] with the thrust
    per unit mass ``f1 .. f4`` [m/s^2] at its four stages: THE surge integrator's step, of
    :func:`rk4` and :func:`thruster_rk4`. ``x`` is updated in place (an array)."""
    half, sixth = 0.5 * h, h / 6.0
    # k_i = -alpha u_i |u_i| + f_i;  u_{i+1} = u + dt_i k_i
    k1 = surge_accel(u, neg_alpha, f1)
    u2 = k1 * half
    u2 += u
    k2 = surge_accel(u2, neg_alpha, f2)
    u3 = k2 * half
    u3 += u
    k3 = surge_accel(u3, neg_alpha, f3)
    u4 = k3 * h
    u4 += u
    k4 = surge_accel(u4, neg_alpha, f4)
    s = u2 * 2.0             # x += h/6 (u + 2 u2 + 2 u3 + u4) + h current
    s += u
    u3 *= 2.0
    s += u3
    s += u4
    s *= sixth
    x += s
    x += h_current
    s = k2 * 2.0             # u += h/6 (k1 + 2 k2 + 2 k3 + k4)
    s += k1
    k3 *= 2.0
    s += k3
    s += k4
    s *= sixth
    return x, u + s


def thruster_rk4(x: Any, u: Any, s: Any, n: Any, th: tuple[Any, ...], neg_alpha: Any,
                 h_current: Any, h: float, substeps: int) -> tuple[Any, Any, Any]:
    """``substeps`` RK4 sub-steps of ``h`` [s] of the surge model with a thruster other than
    the paper's default (``th`` = :meth:`SurgeParams.thruster`, ``s`` the third state, ``n``
    the held, clipped command [rad/s]): the stage thrusts of
    :func:`~auv_plant_sim.plant.thruster.thruster_stages`, then :func:`rk4_stages`; on Python
    floats, batch arrays (``x`` updated in place) or compiled per vehicle."""
    for _ in range(substeps):
        f1, f2, f3, f4, s = thruster_stages(s, n, th, h)
        x, u = rk4_stages(x, u, f1, f2, f3, f4, neg_alpha, h_current, h)
    return x, u, s


def thrust_of_state(state: ArrayLike, params: SurgeParams) -> np.ndarray:
    """The thrust per unit mass [m/s^2] of a state: its third component, or for the
    Yoerger and Bessa thrusters (whose third state is the propeller speed) its
    :func:`~auv_plant_sim.plant.thruster.static_thrust`."""
    s = np.asarray(state)[..., F_C]
    model = THRUSTER_MODELS.index(params.thruster_model)
    if model < YOERGER:
        return s
    return cast(np.ndarray, np.asarray(_thruster.ARRAY.state_thrust(s, params.thruster())))


#: The compiled engine's per-vehicle thruster rows (:func:`thruster_rows`).
THRUSTER_ROWS = ('thruster_model', 'thruster_beta', 'deadband', 'reverse_thrust_ratio',
                 'thrust_rate_limit', 'thruster_tau', 'k_l', 'k_q', 'thruster_special')
#: The plant's step rules after the thruster's, each after those it calls (compiled in order).
PLANT_RULES = (surge_accel, rk4_stages, rk4, thruster_rk4)


def thruster_rows(params: SurgeParams) -> dict[str, Any]:
    """:data:`THRUSTER_ROWS`: :meth:`SurgeParams.thruster`'s eight constants (the compiled
    engine passes them as ``th``) and ``thruster_special``, 1.0 where a vehicle's thruster is
    not the paper's (per vehicle of a sweep, as :func:`surge_step` chooses)."""
    values = params.thruster() + (np.where(params.__dict__['_paper_thruster'], 0.0, 1.0),)
    return dict(zip(THRUSTER_ROWS, values))


MAX_SUBSTEPS = 1000
"""Cap of the RK4 sub-steps :func:`plant_step` uses per step."""


def substeps_for(state: ArrayLike, params: SurgeParams, dt: float) -> int:
    """RK4 sub-steps that keep one step of ``dt`` [s] stable: enough that the drag time scale
    ``1 / (alpha |u|)`` is at least two sub-steps, for the fastest of the speed, the current
    and the top speed (``u_max = n_max sqrt(beta / alpha)``) of every vehicle of the batch;
    1 at the paper's values, at most :data:`MAX_SUBSTEPS` (:func:`substeps_for_speed`)."""
    u = np.asarray(state, dtype=float)[..., U]
    alpha = params.alpha
    cache = params.__dict__.setdefault('_batch_cache', {})
    floor = cache.get('floor')
    if floor is None:            # the speeds that do not depend on the state
        floor = cache['floor'] = speed_floor(params.current, params.max_propeller_speed,
                                             params.beta, alpha)
        cache['floor_max'] = float(np.max(floor))
    if isinstance(alpha, float) and u.size:
        # one drag coefficient (a node, or a batch of one model), Python floats and one
        # reduction: max(alpha s dt / 0.5) = alpha max(s) dt / 0.5 exactly (rounding is
        # monotonic)
        u_max = abs(float(u)) if u.ndim == 0 else float(np.max(np.abs(u)))
        return _SCALAR.substeps_for_speed(alpha, max(u_max, cache['floor_max']), dt)
    return substeps_for_speed(alpha, np.maximum(np.abs(u), floor), dt)


def speed_floor(current: Any, max_propeller_speed: Any, beta: Any, alpha: Any) -> Any:
    """The speed [m/s] :func:`substeps_for` allows for whatever the state: the larger of the
    current and the top speed ``n_max sqrt(beta / alpha)`` (0 without a propeller limit);
    floats or arrays (one per vehicle)."""
    top = max_propeller_speed * sqrt(beta / alpha)
    return maximum(abs(current), where(isfinite(top), top, 0.0))


def substeps_for_speed(alpha: Any, speed: Any, dt: float) -> int:
    """RK4 sub-steps of one step of ``dt`` [s] at ``speed`` [m/s] (the larger of the vehicle's
    and :func:`speed_floor`): THE sub-step rule, for one vehicle (floats, and compiled per
    vehicle) or for the fastest of a batch (arrays: the largest need)."""
    return substeps_from_need(amax(alpha * speed * dt / 0.5))


def substeps_from_need(need: float) -> int:
    """Sub-steps for ``need`` = ``alpha speed dt / 0.5``: its ceiling, at least 1 and at most
    :data:`MAX_SUBSTEPS` (a diverged, inf or NaN, state takes the cap or 1)."""
    if not need <= MAX_SUBSTEPS:                       # a diverged (inf / NaN) state
        return MAX_SUBSTEPS if need > MAX_SUBSTEPS else 1
    return max(1, math.ceil(need))


def held_command(n_cmd: ArrayLike, received_ns: Any, now_ns: int, timeout_s: float) -> Any:
    """The propeller speed [rad/s] the plant applies at ``now_ns`` [ns]: the last command,
    received at ``received_ns`` [ns] (None, or :data:`NO_COMMAND_NS`: none yet), while it is
    at most ``timeout_s`` [s] old (:func:`command_stale`); zero before any command and after
    a timeout."""
    if received_ns is None:
        return 0.0
    stale = command_stale(received_ns, now_ns, timeout_s)
    if not isinstance(stale, (bool, np.bool_)):     # a receive time per vehicle
        return np.where(stale, 0.0, n_cmd)
    if isinstance(n_cmd, (int, float)):             # one command time for every vehicle
        return 0.0 if stale else float(n_cmd)
    return np.zeros(np.shape(n_cmd)) if stale else n_cmd


def command_stale(received_ns: Any, now_ns: Any, timeout_s: Any) -> Any:
    """No command has arrived (``received_ns`` is :data:`NO_COMMAND_NS`) or the last one, at
    ``received_ns`` [ns], is more than ``timeout_s`` [s] old at ``now_ns`` [ns]: THE command
    timeout rule, on Python ints, on arrays (elementwise) and compiled per vehicle."""
    return (received_ns == NO_COMMAND_NS) | ((now_ns - received_ns) * 1e-9 > timeout_s)


NO_COMMAND_NS = np.iinfo(np.int64).min // 2
"""Receive time meaning "no propeller command yet" (batch form of None)."""


def plant_step(state: ArrayLike, n: ArrayLike, params: SurgeParams, dt: float) -> np.ndarray:
    """One plant period ``dt`` [s] with the command ``n`` [rad/s] held (the value of
    :func:`held_command`), on :func:`substeps_for` RK4 sub-steps: the step of the plant node
    and of the closed-loop simulation alike."""
    return surge_step(state, n, params, dt, substeps=substeps_for(state, params, dt))


def ground_speed(state: ArrayLike, params: SurgeParams) -> np.ndarray:
    """Ground speed ``dx/dt = u + current`` [m/s]."""
    return np.asarray(state)[..., U] + params.current


def thrust_newtons(state: ArrayLike, params: SurgeParams) -> np.ndarray:
    """Actual thrust [N]: the thrust per unit mass (:func:`thrust_of_state`) times the
    vehicle mass."""
    return thrust_of_state(state, params) * params.mass


def propeller_speed_for_force(force: ArrayLike, params: SurgeParams) -> np.ndarray:
    """The propeller speed [rad/s] whose bollard thrust is the surge force ``force`` [N]: the
    inverse of :func:`bollard_thrust` times ``params.mass``, ``sign(F) sqrt(|F| / (m beta))``
    (a ``thruster/wrench`` command as the propeller speed the plant holds)."""
    f = np.asarray(force, dtype=float) / (params.mass * params.beta)
    return np.sign(f) * np.sqrt(np.abs(f))


__all__ = [
    'ALPHA_SI', 'BETA_SI', 'SurgeParams', 'initial_state', 'bollard_thrust',
    'clip_propeller_speed', 'surge_derivatives', 'surge_step', 'ground_speed', 'thrust_newtons',
    'substeps_for', 'held_command', 'plant_step', 'NO_COMMAND_NS', 'MAX_SUBSTEPS',
    'speed_floor', 'substeps_for_speed', 'command_stale', 'propeller_speed_for_force',
    'THRUSTER_FIELDS', 'TRIM_PROPELLER_SPEED', 'thruster_rk4', 'rk4_stages', 'thrust_of_state',
    'thruster_rows', 'THRUSTER_ROWS', 'PLANT_RULES',
]

# the sub-step and thruster rules specialised once to Python floats (a node's plant step) and
# to arrays (a batch)
_SCALAR = specialise(dict(SCALAR_OPS, thruster_stages=_thruster.SCALAR.thruster_stages),
                     substeps_from_need, substeps_for_speed, surge_accel, rk4_stages,
                     thruster_rk4)
_ARRAY = specialise(dict(ARRAY_OPS, thruster_stages=_thruster.ARRAY.thruster_stages),
                    surge_accel, rk4_stages, thruster_rk4)
