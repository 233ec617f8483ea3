"""Online thruster-lag estimate: a bank of input-aware observers, one per candidate lag
(pure numpy core).

The lag compensation (:mod:`auv_sonar_servo.lag_compensation`) and the observer's smooth state
(:mod:`auv_sonar_servo.disturbance_observer`) both run a model of the lagged thrust. With the
model's lag wrong by 2x the loop oscillates. Here the lag is estimated online by multiple-model
adaptive estimation (Magill, "Optimal adaptive estimation of sampled stochastic processes",
IEEE TAC 1965; Maybeck, *Stochastic Models, Estimation and Control* vol. 2, 1982, ch. 10.8;
Bar-Shalom, Li & Kirubarajan, 2001, ch. 11.6): ``M`` observers, member ``m`` with its own model
thrust of the commands sent lagging by ``tau_m = tau_hat * TAU_RATIOS[m]`` (the configured
``thruster_tau_hat`` is the centre of a geometric grid from 1/8 to 5.7 times it), each weighed by
its measurement likelihood with exponential forgetting over ``FORGETTING_S``:

    L_m <- exp(-dt / T_f) L_m + log p(z | model m),    w = softmax(L)

while the position error exceeds ``EXCITATION_M`` (0.03 m, chosen from 0, 0.03, 0.05, 0.07,
0.1 and 0.15 m by the lag-change runs below), and not after a command at the propeller limit
(every member's thrust tends to the same limit thrust, so saturated data carry no lag
information; through a saturated transient the estimate otherwise drifted to the grid's
ends, 1/8 or 5.7x, and the loop locked into a relay cycle at the limit).

What the estimate does, measured (the paper's 100 Hz setting, docs/beyond_the_paper.md,
"Lag changes"): a step (or any error well above the gate) identifies the lag within 10 % in
about 10 s. In station keeping the commands follow the sensor noise, which the position
input also carries, and that closed-loop correlation biases the identification (Ljung,
*System Identification*, 1999, ch. 13.4) in a direction set by the gate: learning from every
sample drives a 1 s lag to 0.4-0.7 s; learning only above 0.15 m (the former gate) learns
nothing once the loop has settled, so after a lag change without a new step the estimate
stayed at the old lag and the loop was left lightly damped (32 seeds, 1 -> 2 s: late p2p
0.92 ft against 0.15 ft with the true lag). With the 0.03 m gate it keeps learning (32 seeds,
120 s after a change at 100 s, or 120 s from trim): the loop's late p2p stays within
1.04-1.10x of the loop given the true lag, but the estimate is within 20 % of the new lag in
only 6-53 % of the seeds after a change (medians 0.9-1.5x the new lag, every seed within
0.35-2.2x) and in 62-91 % from trim (medians 1.08-1.14x). It follows a changed lag, mostly
into the compensation's tolerance (tau_hat from 0.6 to 2 tau); it does not identify it to
20 %. Neither the raw sonar returns as the bank's input nor a small known dither on the
command removed the bias (measured).

The lag estimate is the weighted geometric mean ``exp(sum w_m log tau_m)``, the model thrust
and the observer state the weighted means of the members'. Forgetting keeps every member
alive. The position input is the range filter's estimate, whose errors are correlated in
time, so the likelihoods are over-confident (the spread :func:`tau_log_spread` understates
the error); the forgetting time bounds that.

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
#: Forgetting time constant of the accumulated log-likelihoods [s] (10 s left the estimate
#: after a lag change wandering 2x; 30 s did not follow a change within 120 s).
FORGETTING_S = 15.0
#: Position error [m] above which the data weigh the models (excitation gate; 0.15 m learned
#: nothing in station keeping, 0 biased the estimate to about half the lag).
EXCITATION_M = 0.03
#: Averaging time [s] of the estimate's wander (:func:`tau_log_uncertainty`).
WANDER_S = 60.0
#: Names of the estimate [s] and its spread (:func:`tau_log_spread`) where they are published
#: (``/controller/lag_estimate``, a sensor_msgs/JointState with the values in ``position``).
ESTIMATE_NAMES = ('tau_estimate', 'tau_log_spread')


class LagBank(NamedTuple):
    """The bank: member observers, their model thrusts [m/s^2] (now and at the start of the
    last command interval), accumulated log-likelihoods, and the exponentially weighted mean
    and variance over ``WANDER_S`` of the estimate's ``ln(tau / tau_hat)`` (batch shape)."""

    observers: dob.ObserverState
    f_hat: np.ndarray
    f_start: np.ndarray
    log_l: np.ndarray
    log_mean: np.ndarray
    log_var: np.ndarray


def candidates(tau_hat: ArrayLike) -> np.ndarray:
    """Candidate lags [s] of the bank, shape ``tau_hat.shape + (M,)``."""
    return np.asarray(tau_hat, dtype=float)[..., None] * TAU_RATIOS


def initial(batch_shape: tuple[int, ...] = ()) -> LagBank:
    """A bank with uninitialised observers, zero model thrust and equal weights."""
    shape = tuple(batch_shape) + (len(TAU_RATIOS),)
    return LagBank(dob.initial(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape),
                   np.zeros(tuple(batch_shape)), np.zeros(tuple(batch_shape)))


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
    from that member (plant 2.5 s: estimate 2.38 s, spread 0 within 10 s)."""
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
    f1 = thrust_model_step(f0, np.asarray(n, dtype=float)[..., None],
                           np.asarray(beta_hat, dtype=float)[..., None], candidates(tau_hat), dt)
    return bank._replace(f_hat=f1, f_start=f0)


def observe(bank: LagBank, z_x: ArrayLike, z_xdot: ArrayLike, alpha_hat: ArrayLike,
            current_hat: ArrayLike, dt: float, q_d: ArrayLike, r: ArrayLike,
            excited: ArrayLike = True) -> LagBank:
    """Step every member observer over the last interval ``dt`` [s] (its mean model thrust
    as input) and update on the position ``z_x`` [m] (NaN = not measured); accumulate the
    log-likelihoods with forgetting where ``excited`` (else they are held)."""
    def ax(v: ArrayLike) -> np.ndarray:
        return np.asarray(v, dtype=float)[..., None]
    f_interval = 0.5 * (bank.f_start + bank.f_hat)
    obs, ll = dob.step_with_likelihood(bank.observers, ax(z_x), ax(z_xdot), f_interval,
                                       ax(alpha_hat), ax(current_hat), dt, ax(q_d), ax(r))
    log_l = np.where(np.asarray(excited)[..., None],
                     bank.log_l * np.exp(-dt / FORGETTING_S) + ll, bank.log_l)
    bank = bank._replace(observers=obs, log_l=log_l - np.max(log_l, axis=-1, keepdims=True))
    # the estimate's wander: exponentially weighted mean and variance of its log
    log_r = np.sum(weights(bank) * np.log(TAU_RATIOS), axis=-1)
    a = np.where(np.isfinite(np.asarray(z_x, dtype=float)), 1.0 - np.exp(-dt / WANDER_S), 0.0)
    delta = log_r - bank.log_mean
    return bank._replace(log_mean=bank.log_mean + a * delta,
                         log_var=(1.0 - a) * (bank.log_var + a * delta * delta))
