"""Input-aware Kalman filter for the lumped surge disturbance (pure numpy core).

The paper fixes its current estimate and lets integral action carry the mismatch, which fails
when ``eta < |delta f|``. Here the mismatch is estimated as one lumped acceleration ``d``
[m/s^2] (current and drag errors are not separable at one speed)::

    xddot = f_hat - alpha_hat u_hat|u_hat| + d,    u_hat = xdot - current_hat

with ``f_hat`` the model thrust of the commands actually sent
(:func:`auv_sonar_servo.lag_compensation.thrust_model_step`). The state ``[x, xdot, d]`` is a
Kalman filter with the known input ``a = f_hat - alpha_hat u_hat|u_hat|`` (drag evaluated at
the predicted speed, a pseudo-linear / extended form) and ``d`` a random walk of spectral
density ``q_d`` [m^2/s^5]; the measurement is the controller's position input (the range
estimate, or the true position on perfect state) with variance ``r`` [m^2]. This is the
extended-state / unknown-input observer idea (Han, "From PID to active disturbance rejection
control", IEEE TIE 2009; Johnson, "Accommodation of external disturbances", IEEE TAC 1971) as
a Kalman filter (Bar-Shalom, Li & Kirubarajan, 2001, ch. 6). Because it knows the thrust, its
speed estimate ``xdot_hat`` can be smooth without the phase lag of a slower range filter
(the paper's Fig. 10 problem); the controller may use it in its law (low-chatter control).

All arrays have a leading batch shape; ``x`` holds ``[..., 3]``, ``P`` ``[..., 3, 3]``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike


class ObserverState(NamedTuple):
    """Observer state: ``x = [x, xdot, d]`` (m, m/s, m/s^2) and its covariance ``P``."""

    x: np.ndarray
    P: np.ndarray


#: Initial variances of [x, xdot, d] (m^2, m^2/s^2, m^2/s^4); x starts at the measurement's r.
INITIAL_VARIANCE = (1e4, 0.1, 1.0)


def initial(batch_shape: tuple[int, ...] = ()) -> ObserverState:
    """An uninitialised observer (NaN state: the first :func:`step` initialises it)."""
    x = np.full(tuple(batch_shape) + (3,), np.nan)
    P = np.broadcast_to(np.diag(INITIAL_VARIANCE), tuple(batch_shape) + (3, 3)).copy()
    return ObserverState(x, P)


def model_acceleration(x: np.ndarray, f_hat: np.ndarray | float,
                       alpha_hat: np.ndarray | float,
                       current_hat: np.ndarray | float) -> np.ndarray:
    """The observer's acceleration [m/s^2] at its state ``x = [..., (x, xdot, d)]``:
    ``f_hat - alpha_hat u_hat|u_hat| + d`` with ``u_hat = xdot - current_hat``."""
    u_hat = x[..., 1] - current_hat
    return f_hat - alpha_hat * u_hat * np.abs(u_hat) + x[..., 2]


def step(state: ObserverState, z_x: ArrayLike, z_xdot: ArrayLike, f_hat: np.ndarray | float,
         alpha_hat: np.ndarray | float, current_hat: np.ndarray | float, dt: float,
         q_d: ArrayLike, r: np.ndarray | float, q_v: ArrayLike = 1e-4) -> ObserverState:
    """Predict by ``dt`` [s] under the model thrust ``f_hat`` [m/s^2], then update on ``z_x``.

    Parameters
    ----------
    state : ObserverState
        Previous state; a NaN state is initialised at ``[z_x, z_xdot, 0]`` by a finite ``z_x``.
    z_x, z_xdot : array_like
        Measured position [m] and speed [m/s] (the speed only initialises the filter).
    f_hat : array_like
        Model thrust per unit mass applied over the interval [m/s^2].
    alpha_hat, current_hat : array_like
        Drag [1/m] and current [m/s] estimates of the law.
    dt : float
        Interval since the previous step [s].
    q_d : array_like
        Spectral density of the disturbance random walk [m^2/s^5], > 0.
    r : array_like
        Position measurement variance [m^2], > 0.
    q_v : array_like
        Spectral density of unmodelled acceleration [m^2/s^3].
    """
    return step_with_likelihood(state, z_x, z_xdot, f_hat, alpha_hat, current_hat, dt, q_d, r,
                                q_v)[0]


def step_with_likelihood(state: ObserverState, z_x: ArrayLike, z_xdot: ArrayLike,
                         f_hat: np.ndarray | float, alpha_hat: np.ndarray | float,
                         current_hat: np.ndarray | float, dt: float, q_d: ArrayLike,
                         r: np.ndarray | float, q_v: ArrayLike = 1e-4
                         ) -> tuple[ObserverState, np.ndarray]:
    """:func:`step`, also returning the Gaussian log-likelihood of the measurement
    ``-(innov^2 / S + log S) / 2`` (0 where nothing was measured or the filter was just
    initialised), which a bank of observers weighs its models by
    (:mod:`auv_sonar_servo.lag_estimator`)."""
    z_x = np.asarray(z_x, dtype=float)
    x, P = state.x.copy(), state.P.copy()
    fresh = np.isnan(x[..., 0]) & np.isfinite(z_x)
    if np.any(fresh):
        init = np.stack(np.broadcast_arrays(z_x, np.asarray(z_xdot, dtype=float),
                                            np.zeros_like(z_x)), axis=-1)
        x = np.where(fresh[..., None], init, x)
        P0 = np.zeros(P.shape)
        P0[..., 0, 0] = r
        P0[..., 1, 1] = INITIAL_VARIANCE[1]
        P0[..., 2, 2] = INITIAL_VARIANCE[2]
        P = np.where(fresh[..., None, None], P0, P)
    if dt > 0.0:
        u_hat = x[..., 1] - current_hat
        a = model_acceleration(x, f_hat, alpha_hat, current_hat)
        # Jacobian of the speed update in xdot: -2 alpha_hat |u_hat| dt.
        dv = -2.0 * alpha_hat * np.abs(u_hat) * dt
        F = np.zeros(x.shape[:-1] + (3, 3))
        F[..., 0, 0] = 1.0
        F[..., 0, 1] = dt
        F[..., 0, 2] = 0.5 * dt * dt
        F[..., 1, 1] = 1.0 + dv
        F[..., 1, 2] = dt
        F[..., 2, 2] = 1.0
        x = x + np.stack([x[..., 1] * dt + 0.5 * a * dt * dt, a * dt, 0 * a], axis=-1)
        qv, qd = np.asarray(q_v, dtype=float), np.asarray(q_d, dtype=float)
        Q = np.zeros(x.shape[:-1] + (3, 3))
        Q[..., 0, 0] = qv * dt ** 3 / 3 + qd * dt ** 5 / 20
        Q[..., 0, 1] = Q[..., 1, 0] = qv * dt ** 2 / 2 + qd * dt ** 4 / 8
        Q[..., 0, 2] = Q[..., 2, 0] = qd * dt ** 3 / 6
        Q[..., 1, 1] = qv * dt + qd * dt ** 3 / 3
        Q[..., 1, 2] = Q[..., 2, 1] = qd * dt ** 2 / 2
        Q[..., 2, 2] = qd * dt
        P = F @ P @ np.swapaxes(F, -1, -2) + Q
    x, P, loglik = position_update(x, P, z_x, r, np.isfinite(z_x) & ~fresh)
    return ObserverState(x, P), loglik


def position_update(x: np.ndarray, P: np.ndarray, z_x: np.ndarray, r: ArrayLike,
                    ok: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Kalman update of a state ``x`` (position [m] first) and covariance ``P`` on a
    measured position ``z_x`` [m] of variance ``r`` [m^2] where ``ok``; returns the state, the
    (symmetrised) covariance and the Gaussian log-likelihood ``-(innov^2 / S + log S) / 2``,
    ``S = P_xx + r`` (0 where not ``ok``). The one update of this observer and of the lag
    bank's identification filters (:mod:`auv_sonar_servo.lag_estimator`)."""
    innov = np.where(ok, z_x - x[..., 0], 0.0)
    S = P[..., 0, 0] + r
    K = P[..., :, 0] / S[..., None]
    x = x + np.where(ok[..., None], K * innov[..., None], 0.0)
    P_new = P - K[..., :, None] * P[..., 0, :][..., None, :]
    P = np.where(ok[..., None, None], 0.5 * (P_new + np.swapaxes(P_new, -1, -2)), P)
    return x, P, np.where(ok, -0.5 * (innov * innov / S + np.log(S)), 0.0)
