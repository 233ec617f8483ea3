"""Thruster-lag compensation by model following on the thrust state (pure numpy core).

The paper's thruster (eq. 12-13) lags the commanded thrust per unit mass ``beta n|n|`` by a
first-order time constant ``tau``; the paper leaves its compensation open ("the thruster lag
... must be estimateable to some degree and compensated if it is large"). With an estimate
``tau_hat`` [s] the controller propagates a model of the lagged thrust ``f_hat`` from the
commands it actually sent, and commands

    a_cmd = f_hat + (tau_hat / tau_r) (a_des - f_hat)

so that, when ``tau_hat`` is right, ``df/dt = (a_des - f) / tau_r``: the thrust follows the law's
demand ``a_des`` with the shorter roll-off ``tau_r`` instead of ``tau``. This is backstepping on
the thrust state with a model-based thrust estimate (Slotine & Li, *Applied Nonlinear Control*,
1991, ch. 7.3; the same algebra is the lead inversion ``(tau_hat s + 1)/(tau_r s + 1)`` of
eq. 12, here with the model state integrated from the limited command, so it does not wind
up when the propeller saturates). ``tau_hat = 0`` is the paper's law exactly (no state).

The compensated thrust still lags the demand by ``tau_r``; on every path that compensates
(``tau_hat`` fixed or estimated online) the law is fed its state predicted ``tau_r`` ahead
(:func:`predict_state`, a predictor for the residual lag: Smith, "A controller to overcome
dead time", ISA J. 1959; Artstein, "Linear systems with delayed controls: a reduction", IEEE
TAC 1982). The roll-off is scheduled as ``tau_r = tau_hat / 2`` (:data:`MAX_GAIN`, chosen by
measurement): a lead of gain 2 with the predictor over the rest keeps the loop stable from
``tau_hat = 0.6 tau`` to ``2 tau``, where the former gain of 5 lost it at ``2 tau``.

All functions broadcast over a leading batch axis.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def thrust_model_step(f_hat: ArrayLike, n: ArrayLike, beta_hat: ArrayLike, tau_hat: ArrayLike,
                      dt: float) -> np.ndarray:
    """Advance the model thrust ``f_hat`` [m/s^2] by ``dt`` [s] under a held command ``n``.

    Exact discretisation of ``df/dt = (beta_hat n|n| - f) / tau_hat``; where ``tau_hat <= 0``
    the thrust follows the command at once.
    """
    n = np.asarray(n, dtype=float)
    f_cmd = beta_hat * n * np.abs(n)
    tau = np.asarray(tau_hat, dtype=float)
    lagged = tau > 0.0
    decay = np.exp(-dt / np.where(lagged, tau, 1.0))
    return np.where(lagged, f_cmd + (np.asarray(f_hat, dtype=float) - f_cmd) * decay, f_cmd)


def compensate(a_des: ArrayLike, f_hat: ArrayLike, tau_hat: ArrayLike,
               tau_r: ArrayLike) -> np.ndarray:
    """Thrust command [m/s^2] that makes a thrust lagging by ``tau_hat`` follow ``a_des``.

    ``a_cmd = f_hat + (tau_hat / tau_r)(a_des - f_hat)``; where ``tau_hat <= tau_r`` the
    demand is passed through unchanged (no compensation is needed or meaningful).
    """
    a_des = np.asarray(a_des, dtype=float)
    gain = np.asarray(tau_hat, dtype=float) / np.asarray(tau_r, dtype=float)
    return np.where(gain > 1.0, f_hat + gain * (a_des - f_hat), a_des)


#: Largest compensation gain tau_hat / tau_r: the roll-off is scheduled as tau_hat / MAX_GAIN.
#: Chosen by measurement with the residual-lag predictor on (fixed tau_hat, 8 seeds x 200 s per
#: point, tau_hat / tau from 0.5 to 2 at tau = 1-4 s; adaptive step responses at tau = 0.5-2 s):
#: a larger gain speeds the step response but narrows the tau_hat / tau range the loop is
#: stable in (gain 5, the former schedule capped at 0.4 s, kept 62 % of the seeds at
#: tau_hat = 2 tau, tau = 2 s, and none at tau = 4 s; 3 kept every seed); a smaller one
#: widens it and lowers the propeller std but slows the step (gain 1.5: 14.3 s settling at
#: tau = 2 s with the prior 1 s, 2: 13.0 s).
MAX_GAIN = 2.0


def scheduled_rolloff(tau_hat: ArrayLike, tau_r: ArrayLike) -> np.ndarray:
    """Roll-off [s] used with a lag estimate ``tau_hat`` [s]: ``max(tau_r, tau_hat / MAX_GAIN)``,
    the horizon of the residual-lag predictor (:func:`predict_state`)."""
    sched = np.asarray(tau_hat, dtype=float) / MAX_GAIN
    return np.maximum(np.asarray(tau_r, dtype=float), sched)


def propeller_speed(a: ArrayLike, beta_hat: ArrayLike) -> np.ndarray:
    """Propeller speed [rad/s] whose bollard thrust ``beta_hat n|n|`` is ``a`` [m/s^2]."""
    a = np.asarray(a, dtype=float)
    return np.sign(a) * np.sqrt(np.abs(a) / beta_hat)


def predict_state(x: ArrayLike, xdot: ArrayLike, accel: ArrayLike,
                  horizon: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and speed [m/s] ``horizon`` [s] ahead under the constant acceleration
    ``accel`` [m/s^2]: ``x + xdot T + accel T^2 / 2``, ``xdot + accel T``."""
    x, xdot, a, T = (np.asarray(v, dtype=float) for v in (x, xdot, accel, horizon))
    return x + xdot * T + 0.5 * a * T * T, xdot + a * T
