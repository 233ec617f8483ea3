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

The compensated thrust still lags the demand by ``tau_r``; on the adaptive path the law is
fed its state predicted ``tau_r`` ahead (:func:`predict_state`, a predictor for the residual
lag: Smith, "A controller to overcome dead time", ISA J. 1959; Artstein, "Linear systems with
delayed controls: a reduction", IEEE TAC 1982), which restores the phase the roll-off takes
without raising the lead's noise gain.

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


#: Largest compensation gain tau_hat / tau_r up to MAX_ROLLOFF_S: above it the roll-off is
#: scheduled on tau_hat (chosen by measurement, README "Beyond the paper": a gain of 7
#: throughout raises the propeller std at tau = 2 s to 1.36x, 3-5 throughout leave too much
#: lag at tau = 3 s, 10 loses tau = 4 s).
MAX_GAIN = 5.0
#: Longest scheduled roll-off [s]: beyond tau_hat = MAX_GAIN * MAX_ROLLOFF_S the gain grows.
MAX_ROLLOFF_S = 0.4


def scheduled_rolloff(tau_hat: ArrayLike, tau_r: ArrayLike) -> np.ndarray:
    """Roll-off [s] used with a lag estimate ``tau_hat`` [s]:
    ``max(tau_r, min(tau_hat / MAX_GAIN, MAX_ROLLOFF_S))``, so the lead's high-frequency gain
    (and the propeller's chatter) stays bounded while the residual lag stays short."""
    sched = np.minimum(np.asarray(tau_hat, dtype=float) / MAX_GAIN, MAX_ROLLOFF_S)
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
