"""Online thruster-lag estimate: a bank of identification filters, one per candidate lag
(pure numpy core).

The lag compensation (:mod:`auv_sonar_servo.lag_compensation`) and the observer's smooth state
(:mod:`auv_sonar_servo.disturbance_observer`) both run a model of the lagged thrust. With the
model's lag wrong by 2x the loop oscillates. Here the lag is estimated online by multiple-model
adaptive estimation (Magill, "Optimal adaptive estimation of sampled stochastic processes",
IEEE TAC 1965; Maybeck, *Stochastic Models, Estimation and Control* vol. 2, 1982, ch. 10.8;
Bar-Shalom, Li & Kirubarajan, 2001, ch. 11.6): ``M`` members, member ``m`` with its own model
thrust of the commands sent lagging by ``tau_m = tau_hat * TAU_RATIOS[m]`` (the configured
``thruster_tau_hat`` is the centre of a geometric grid from 1/8 to 5.7 times it), each weighed by
the innovation likelihood of its identification filter with exponential forgetting over
``FORGETTING_S``:

    L_m <- exp(-dt / T_f) L_m + log N(innov_m; 0, S_m),    w = softmax(L)

at every sample, without an excitation gate (with these likelihoods a position-error gate of
0.03 m only slowed learning: it left the estimate at the old lag 120 s after a change), but not
after a command at the propeller limit (every member's thrust tends to the same limit thrust,
so saturated data carry no lag information; through a saturated transient the estimate
otherwise drifted to the grid's ends).

The identification filter (:func:`identification_step`) is an extended Kalman filter on
``[x, xdot, f, current]`` with the vehicle model the law assumes (``alpha_hat``, ``beta_hat``,
the member's lag, the commands sent) and the current a slow random walk, so the speed damping
is the vehicle's and not the law's ``current_hat``'s; its process noise (:data:`IDENT_Q`) is
small, as the vehicle has none. Closed-loop identification by the prediction-error method is
consistent when each model's predictor and noise model are right (Ljung, *System
Identification*, 1999, ch. 13): the former members (the disturbance observers, an
acceleration random walk of 0.001 m^2/s^5 and 1e-4 m^2/s^3 of unmodelled acceleration, the
damping of ``current_hat``) were not, and their likelihoods drove a 1 s lag to 0.4-0.7 s when
learning from every sample; an excitation gate of 0.03 m hid that bias but left the estimate
near the old lag after a change. With these filters the gate is not needed.

Measured (the paper's 100 Hz setting, ``tests/test_lag_reidentification.py``,
docs/beyond_the_paper.md "Lag changes"; 32 seeds, the estimate 120 s after a change of the
plant's lag at 100 s without a new step, each of 1 -> 2, 2 -> 1, 2 -> 3, 3 -> 2, 2 -> 4 and
4 -> 2 s): within 20 % of the new lag in 94, 94, 97, 100, 91 and 94 % of the seeds (medians
0.96-1.06x the new lag, every seed within 0.75-1.22x), late p2p (last 20 s) 1.00-1.01x that
of the loop given the true lag; started at the setpoint with the prior = the first lag and
the plant the second, every seed within 20 % after 120 s (0.82-1.18x). The forgetting time
trades the two: 15 s left 84-91 % within 20 % after a change (an unbiased but wandering
estimate), 30 s kept the estimate near the old lag (0-81 %) while identifying every seed
from trim. Not met: a change soon after a large transient. 20 s after the step (4 seeds, 80 s
later) 1 -> 2 s ends at 1.2-1.4 s and 2 -> 1 s stays at 2 s: the filters of the members that
were wrong during the step recover slowly with the small process noise.

The members' disturbance observers still give the law its state: the model thrust and the
observer state are the weighted means of the members' (:func:`mixed`); the lag estimate is
the weighted geometric mean ``exp(sum w_m log tau_m)``. Forgetting keeps every member alive.
The position input is the range filter's estimate, whose errors are correlated in time, so
the likelihoods are over-confident (the spread :func:`tau_log_spread` understates the error);
the forgetting time bounds that.

All arrays have a leading batch shape and a trailing member axis of length ``M``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from auv_sonar_servo import disturbance_observer as dob
from auv_sonar_servo.lag_compensation import thrust_model_step

#: Candidate lags as multiples of the configured tau_hat: 2^(k/4), k = -12..10 (1/8 .. 5.7x;
#: a grid of 2^(1/2) lost half the seeds at plant tau = 2.5 s, between two members).
TAU_RATIOS = 2.0 ** (np.arange(-12, 11) / 4.0)
#: Forgetting time constant of the accumulated log-likelihoods [s] (the lag changes, 32 seeds:
#: 15 s left the estimate wandering, 30 s did not follow a change within 120 s).
FORGETTING_S = 20.0
#: Spectral densities of the identification filters' process noise: unmodelled acceleration
#: [m^2/s^3], thrust [m^2/s^5] and current random walk [m^2/s^3]. Small: the model is the
#: vehicle's (white sonar noise, no process noise). Measured on the lag changes: 1e-4
#: (acceleration and current) biased the estimate to medians of 0.7-0.8x the new lag (16
#: seeds); 1e-8 recovered too slowly after a change (8 seeds: 75 % within 20 % on 2 -> 3 s).
IDENT_Q = (1e-6, 1e-8, 1e-6)
#: Initial variances of the identification filters' [x, xdot, f, current] (m^2 is the
#: measurement's r; m^2/s^2, m^2/s^4, m^2/s^2).
IDENT_INITIAL_VARIANCE = (0.1, 1e-4, 0.25)
#: Averaging time [s] of the estimate's wander (:func:`tau_log_uncertainty`).
WANDER_S = 60.0
#: Names of the estimate [s] and its spread (:func:`tau_log_spread`) where they are published
#: (``/controller/lag_estimate``, a sensor_msgs/JointState with the values in ``position``).
ESTIMATE_NAMES = ('tau_estimate', 'tau_log_spread')


class LagBank(NamedTuple):
    """The bank: member observers, their model thrusts [m/s^2] (now and at the start of the
    last command interval), accumulated log-likelihoods, the exponentially weighted mean
    and variance over ``WANDER_S`` of the estimate's ``ln(tau / tau_hat)`` (batch shape), and
    the identification filters: state ``[x, xdot, f, current]`` (m, m/s, m/s^2, m/s; shape
    ``batch + (M, 4)``) and covariance, the command held since the last thrust step [rad/s],
    the thrust coefficient and the members' lags [s] it was sent with (NaN before)."""

    observers: dob.ObserverState
    f_hat: np.ndarray
    f_start: np.ndarray
    log_l: np.ndarray
    log_mean: np.ndarray
    log_var: np.ndarray
    ident_x: np.ndarray
    ident_P: np.ndarray
    n_held: np.ndarray
    beta_hat: np.ndarray
    tau_m: np.ndarray


def candidates(tau_hat: ArrayLike) -> np.ndarray:
    """Candidate lags [s] of the bank, shape ``tau_hat.shape + (M,)``."""
    return np.asarray(tau_hat, dtype=float)[..., None] * TAU_RATIOS


def initial(batch_shape: tuple[int, ...] = ()) -> LagBank:
    """A bank with uninitialised observers, zero model thrust and equal weights."""
    batch = tuple(batch_shape)
    shape = batch + (len(TAU_RATIOS),)
    return LagBank(dob.initial(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape),
                   np.zeros(batch), np.zeros(batch), np.full(shape + (4,), np.nan),
                   np.zeros(shape + (4, 4)), np.zeros(batch), np.zeros(batch),
                   np.full(shape, np.nan))


def weights(bank: LagBank) -> np.ndarray:
    """Member weights (softmax of the log-likelihoods), shape ``batch + (M,)``."""
    e = np.exp(bank.log_l - np.max(bank.log_l, axis=-1, keepdims=True))
    return e / np.sum(e, axis=-1, keepdims=True)


def tau_estimate(bank: LagBank, tau_hat: ArrayLike) -> np.ndarray:
    """Weighted geometric mean of the candidate lags [s]."""
    return np.exp(np.sum(weights(bank) * np.log(candidates(tau_hat)), axis=-1))


def tau_log_spread(bank: LagBank) -> np.ndarray:
    """Spread of :func:`tau_estimate`: the weighted standard deviation of ``ln tau_m`` about
    the estimate's log (dimensionless; about the relative standard deviation, 0.1 ~ 10 %).

    It says how far the members still disagree, not how far the estimate is from the plant:
    the over-confident likelihoods (module docstring) drive the weights onto one member, so
    it falls toward 0 while the plant's lag may lie up to half a grid step (2^(1/8), 9 %)
    from that member."""
    w = weights(bank)
    log_r = np.log(TAU_RATIOS)         # ln tau_m - ln tau_hat: the spread is tau_hat-free
    mean = np.sum(w * log_r, axis=-1, keepdims=True)
    return np.sqrt(np.sum(w * (log_r - mean) ** 2, axis=-1))


def tau_log_uncertainty(bank: LagBank) -> np.ndarray:
    """Uncertainty of :func:`tau_estimate` (dimensionless, in ``ln tau`` like the spread):
    ``sqrt(spread^2 + wander^2)``, the wander being the standard deviation of the estimate's
    log over the last ``WANDER_S`` (exponentially weighted). The spread alone falls toward 0
    while the estimate still moves (:func:`tau_log_spread`); the wander is how far it moved.
    Neither bounds the estimate's bias (module docstring)."""
    return np.sqrt(tau_log_spread(bank) ** 2 + bank.log_var)


def mixed(bank: LagBank) -> tuple[np.ndarray, dob.ObserverState]:
    """Weighted model thrust [m/s^2] and observer state (the covariance is the members'
    weighted mean, without the spread-of-means term)."""
    w = weights(bank)
    obs = bank.observers
    x = np.sum(w[..., None] * np.nan_to_num(obs.x), axis=-2)
    x = np.where(np.isnan(obs.x[..., 0, :]), np.nan, x)
    P = np.sum(w[..., None, None] * obs.P, axis=-3)
    return np.sum(w * bank.f_hat, axis=-1), dob.ObserverState(x, P)


def advance_thrust(bank: LagBank, n: ArrayLike, beta_hat: ArrayLike, tau_hat: ArrayLike,
                   dt: float, from_start: bool = False) -> LagBank:
    """Every member's model thrust under the command ``n`` [rad/s] held for ``dt`` [s]; with
    ``from_start`` the last interval's command is replaced (failsafe after a step)."""
    f0 = bank.f_start if from_start else bank.f_hat
    tau_m = candidates(tau_hat)
    n = np.asarray(n, dtype=float)
    beta = np.asarray(beta_hat, dtype=float)
    f1 = thrust_model_step(f0, n[..., None], beta[..., None], tau_m, dt)
    batch = bank.n_held.shape
    return bank._replace(f_hat=f1, f_start=f0, n_held=np.broadcast_to(n, batch).copy(),
                         beta_hat=np.broadcast_to(beta, batch).copy(),
                         tau_m=np.broadcast_to(tau_m, bank.tau_m.shape).copy())


def identification_step(bank: LagBank, z_x: np.ndarray, z_xdot: np.ndarray,
                        alpha_hat: np.ndarray, current_hat: np.ndarray, dt: float,
                        r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every member's identification filter over the last interval ``dt`` [s], updated on
    the position ``z_x`` [m] (NaN = not measured): an extended Kalman filter on
    ``[x, xdot, f, c]`` with the vehicle model the law assumes,

        xddot = f - alpha_hat u|u|,   u = xdot - c,   df/dt = (beta_hat n|n| - f) / tau_m,

    the held command ``n`` known, the current ``c`` a random walk starting at
    ``current_hat`` (it absorbs the current's error, so the speed damping is the vehicle's;
    :data:`IDENT_Q`). The member axis is the last of ``z_x`` etc. (``[..., None]``). Returns
    the state, covariance and the Gaussian innovation log-density
    ``-(innov^2 / S + log S) / 2``, ``S = P_xx + r`` (0 where nothing was measured or the
    filter was just initialised)."""
    x, P = bank.ident_x, bank.ident_P
    fresh = np.isnan(x[..., 0]) & np.isfinite(z_x)
    if np.any(fresh):
        init = np.stack(np.broadcast_arrays(z_x, z_xdot, bank.f_hat, current_hat), axis=-1)
        x = np.where(fresh[..., None], init, x)
        P0 = np.zeros(P.shape)
        P0[..., 0, 0] = r
        for i, var0 in enumerate(IDENT_INITIAL_VARIANCE):
            P0[..., i + 1, i + 1] = var0
        P = np.where(fresh[..., None, None], P0, P)
    moving = np.isfinite(bank.tau_m) & np.isfinite(x[..., 0])
    if dt > 0.0 and np.any(moving):
        tau = np.where(moving, bank.tau_m, 1.0)
        f_cmd = (bank.beta_hat * bank.n_held * np.abs(bank.n_held))[..., None]
        e = np.exp(-dt / tau)
        g = tau / dt * (1.0 - e)                   # mean of the thrust's decay over dt
        v, f, c = x[..., 1], x[..., 2], x[..., 3]
        u = v - c
        a = f_cmd + (f - f_cmd) * g - alpha_hat * u * np.abs(u)
        da = -2.0 * alpha_hat * np.abs(u)          # d(acceleration)/d(xdot) = -d/dc
        F = np.zeros(P.shape)
        F[..., 0, 0] = 1.0
        F[..., 0, 1] = dt + 0.5 * dt * dt * da
        F[..., 0, 2] = 0.5 * dt * dt * g
        F[..., 0, 3] = -0.5 * dt * dt * da
        F[..., 1, 1] = 1.0 + dt * da
        F[..., 1, 2] = dt * g
        F[..., 1, 3] = -dt * da
        F[..., 2, 2] = e
        F[..., 3, 3] = 1.0
        q_v, q_f, q_c = IDENT_Q
        Q = np.zeros(P.shape)
        Q[..., 0, 0] = q_v * dt ** 3 / 3
        Q[..., 0, 1] = Q[..., 1, 0] = q_v * dt ** 2 / 2
        Q[..., 1, 1] = q_v * dt
        Q[..., 2, 2] = q_f * dt
        Q[..., 3, 3] = q_c * dt
        x_pred = np.stack([x[..., 0] + v * dt + 0.5 * a * dt * dt, v + a * dt,
                           f_cmd + (f - f_cmd) * e, c], axis=-1)
        x = np.where(moving[..., None], x_pred, x)
        P = np.where(moving[..., None, None], F @ P @ np.swapaxes(F, -1, -2) + Q, P)
    return dob.position_update(x, P, z_x, r, np.isfinite(z_x) & ~fresh)


def observe(bank: LagBank, z_x: ArrayLike, z_xdot: ArrayLike, alpha_hat: ArrayLike,
            current_hat: ArrayLike, dt: float, q_d: ArrayLike, r: ArrayLike,
            excited: ArrayLike = True) -> LagBank:
    """Step every member observer (the law's state, its mean model thrust as input) and
    identification filter (:func:`identification_step`) over the last interval ``dt`` [s]
    and update them on the position ``z_x`` [m] (NaN = not measured); accumulate the
    identification filters' log-likelihoods with forgetting where ``excited`` (else they
    are held)."""
    def ax(v: ArrayLike) -> np.ndarray:
        return np.asarray(v, dtype=float)[..., None]
    f_interval = 0.5 * (bank.f_start + bank.f_hat)
    obs = dob.step(bank.observers, ax(z_x), ax(z_xdot), f_interval, ax(alpha_hat),
                   ax(current_hat), dt, ax(q_d), ax(r))
    ident_x, ident_P, ll = identification_step(bank, ax(z_x), ax(z_xdot), ax(alpha_hat),
                                               ax(current_hat), dt, ax(r))
    log_l = np.where(np.asarray(excited)[..., None],
                     bank.log_l * np.exp(-dt / FORGETTING_S) + ll, bank.log_l)
    bank = bank._replace(observers=obs, log_l=log_l - np.max(log_l, axis=-1, keepdims=True),
                         ident_x=ident_x, ident_P=ident_P)
    # the estimate's wander: exponentially weighted mean and variance of its log
    log_r = np.sum(weights(bank) * np.log(TAU_RATIOS), axis=-1)
    a = np.where(np.isfinite(np.asarray(z_x, dtype=float)), 1.0 - np.exp(-dt / WANDER_S), 0.0)
    delta = log_r - bank.log_mean
    return bank._replace(log_mean=bank.log_mean + a * delta,
                         log_var=(1.0 - a) * (bank.log_var + a * delta * delta))
