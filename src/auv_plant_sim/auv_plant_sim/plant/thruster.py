"""The thruster models' rules (pure, no rclpy): the thrust of a propeller speed and the
thruster state's dynamics, for :func:`auv_plant_sim.plant.dynamics.thruster_rk4` (SI units).

Every rule is one text on Python floats, on numpy arrays (batch) and compiled per vehicle
(``auv_plant_sim.sim.compiled``), written with :mod:`auv_sonar_servo.batch_ops`' names. The
constants tuple ``th`` is :meth:`~auv_plant_sim.plant.dynamics.SurgeParams.thruster`'s:
``(model, beta, deadband, ratio, rate, tau, k_l, k_q)``. Equations: ``docs/thruster_models.md``.
"""

from __future__ import annotations

import math
from typing import Any

from auv_sonar_servo.batch_ops import ARRAY_OPS, SCALAR_OPS, maximum, minimum, specialise, where

#: The thruster models, in the order of their codes (:data:`FIRST_ORDER` ...).
THRUSTER_MODELS = ('first_order', 'zero_order', 'yoerger', 'bessa')
FIRST_ORDER, ZERO_ORDER, YOERGER, BESSA = range(4)


def static_thrust(w: Any, beta: Any, deadband: Any, ratio: Any) -> Any:
    """Thrust per unit mass [m/s^2] of the propeller speed ``w`` [rad/s]: ``beta w|w|``,
    times ``ratio`` (reverse over forward) where ``w < 0``, zero where ``|w| < deadband``."""
    f = beta * w * abs(w)
    return where(abs(w) < deadband, 0.0, where(w < 0.0, f * ratio, f))


def propeller_accel(w: Any, n: Any, n_sq: Any, th: tuple[Any, ...]) -> Any:
    """``dw/dt`` [rad/s^2] of the Yoerger / Bessa propeller speed ``w`` [rad/s] under the held
    command ``n`` (``n_sq = n|n|``): ``k_l (n - w) + k_q (n|n| - w|w|)``, its magnitude
    limited so that the thrust's rate ``|d(beta w|w|)/dt|`` stays within the rate limit."""
    beta, ratio, rate, k_l, k_q = th[1], th[3], th[4], th[6], th[7]
    d = k_l * (n - w) + k_q * (n_sq - w * abs(w))
    slope = 2.0 * beta * abs(w) * where(w < 0.0, ratio, 1.0)   # d thrust / dw
    limit = rate / maximum(slope, 1e-12)
    return minimum(maximum(d, -limit), limit)


def thrust_accel(f: Any, f_cmd: Any, th: tuple[Any, ...]) -> Any:
    """``df/dt`` [m/s^3] of the first-order thrust ``f`` [m/s^2] (``tau > 0``): the lag
    ``(f_cmd - f) / tau``, clipped to the rate limit."""
    rate, tau = th[4], th[5]
    d = (f_cmd - f) / where(tau > 0.0, tau, 1.0)
    return minimum(maximum(d, -rate), rate)


def slew(f: Any, f_cmd: Any, rate: Any, t: float) -> Any:
    """The thrust [m/s^2] ``t`` [s] after ``f`` moving to ``f_cmd`` at ``rate`` [m/s^3]
    (``t > 0``; at once without a rate limit): the zero-order thruster, exactly."""
    step = rate * t
    return where(abs(f_cmd - f) <= step, f_cmd, where(f_cmd > f, f + step, f - step))


def thruster_stages(s: Any, n: Any, th: tuple[Any, ...], h: float) -> tuple[Any, ...]:
    """The thrust per unit mass [m/s^2] at the four RK4 stages of a sub-step of ``h`` [s] and
    the thruster state at its end, from the state ``s`` and the held command ``n`` [rad/s]:
    THE thruster rule of every model but the paper's default (:func:`thruster_rk4`).

    Yoerger and Bessa: ``s`` is the propeller speed, integrated by RK4 alongside ``u``, the
    thrust :func:`static_thrust` of it. First order: ``s`` is the thrust, RK4 of
    :func:`thrust_accel` where ``tau > 0``, else (and zero order) the exact :func:`slew`.
    """
    model, beta, deadband, ratio, rate, tau = th[0], th[1], th[2], th[3], th[4], th[5]
    half = 0.5 * h
    if model >= YOERGER:
        n_sq = n * abs(n)
        d1 = propeller_accel(s, n, n_sq, th)
        w2 = s + half * d1
        d2 = propeller_accel(w2, n, n_sq, th)
        w3 = s + half * d2
        d3 = propeller_accel(w3, n, n_sq, th)
        w4 = s + h * d3
        d4 = propeller_accel(w4, n, n_sq, th)
        end = s + (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        return (static_thrust(s, beta, deadband, ratio), static_thrust(w2, beta, deadband, ratio),
                static_thrust(w3, beta, deadband, ratio), static_thrust(w4, beta, deadband, ratio),
                end)
    f_cmd = static_thrust(n, beta, deadband, ratio)
    d1 = thrust_accel(s, f_cmd, th)
    f2 = s + half * d1
    d2 = thrust_accel(f2, f_cmd, th)
    f3 = s + half * d2
    d3 = thrust_accel(f3, f_cmd, th)
    f4 = s + h * d3
    d4 = thrust_accel(f4, f_cmd, th)
    end = s + (h / 6.0) * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
    lagged = tau > 0.0
    slew_half = slew(s, f_cmd, rate, half)
    slew_end = slew(s, f_cmd, rate, h)
    return (where(lagged, s, where(rate < math.inf, s, f_cmd)), where(lagged, f2, slew_half),
            where(lagged, f3, slew_half), where(lagged, f4, slew_end),
            where(lagged, end, slew_end))


def state_thrust(s: Any, th: tuple[Any, ...]) -> Any:
    """The thrust per unit mass [m/s^2] of the thruster state ``s``: ``s`` itself (first and
    zero order), the :func:`static_thrust` of the propeller speed ``s`` (Yoerger, Bessa)."""
    return where(th[0] >= YOERGER, static_thrust(s, th[1], th[2], th[3]), s)


def in_deadband(n: Any, s: Any, th: tuple[Any, ...]) -> Any:
    """A demand the deadband swallows: ``0 < |w| < deadband`` with ``w`` the command ``n``
    [rad/s] (first and zero order) or the propeller speed ``s`` (Yoerger, Bessa)."""
    w = abs(where(th[0] >= YOERGER, s, n))
    return (w > 0.0) & (w < th[2])


def rate_limited(f_before: Any, f_after: Any, h: float, rate: Any) -> Any:
    """The thrust per unit mass [m/s^2] moved at the rate limit over ``h`` [s]:
    ``|f_after - f_before| >= rate h`` (to a relative 1e-9, the rounding of the step)."""
    return abs(f_after - f_before) >= rate * h * (1.0 - 1e-9)


__all__ = ['THRUSTER_MODELS', 'FIRST_ORDER', 'ZERO_ORDER', 'YOERGER', 'BESSA', 'static_thrust',
           'propeller_accel', 'thrust_accel', 'slew', 'thruster_stages', 'state_thrust',
           'in_deadband', 'rate_limited', 'RULES', 'SCALAR', 'ARRAY']

#: The rules, each after those it calls (the compiled engine compiles them in this order).
RULES = (static_thrust, propeller_accel, thrust_accel, slew, state_thrust, thruster_stages,
         in_deadband, rate_limited)
#: The rules specialised to Python floats (a node) and to numpy arrays (a batch).
SCALAR = specialise(SCALAR_OPS, *RULES)
ARRAY = specialise(ARRAY_OPS, *RULES)
