"""Sonar latency x gain stability map: the linearised loop's critical latency and the simulated
loop's late oscillation (pure core, no rclpy).

Three ways to handle a return that arrives ``d`` [s] after its stamp (``MODES``):

* ``none``: the controller acts on the posterior at the stamp as if it were current (its
  estimate timeout raised above the delay, or it would stay in failsafe);
* ``arrival``: the estimator predicts the posterior to the arrival with its own
  constant-acceleration model (``estimator.predict_to_arrival``, command-blind);
* ``predictor``: the controller carries the estimate to now through the commands it sent
  (``controller.latency_horizon_s``, :mod:`auv_sonar_servo.latency_predictor`).

:func:`critical_latency` scans the delay of :func:`auv_plant_sim.analysis.linear.monodromy`
(``D`` plant ticks) for the first unstable one; :func:`simulated_p2p` runs the nonlinear loop
over seeds and gains at one latency and returns the late peak-to-peak of the position.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from auv_msgs_util.errors import UserError
from auv_plant_sim.analysis.linear import spectral_radius, with_overrides
from auv_plant_sim.scenario.model import Scenario

MODES = ('none', 'arrival', 'predictor')


def with_latency(scenario: Scenario | str | Path, latency: float, mode: str, *,
                 jitter: float = 0.0, k: float | None = None) -> Scenario:
    """``scenario`` with sonar ``latency`` [s] and ``jitter`` [s], handled by ``mode``
    (:data:`MODES`), and ``k = eta/phi`` [1/s] if given. ``none`` raises the estimate timeout
    to ``latency + jitter + 0.5`` s so that the law acts on the late estimate."""
    if mode not in MODES:
        raise UserError(f'mode = {mode!r} is not allowed: one of ' + ', '.join(MODES))
    if not (math.isfinite(latency) and latency >= 0.0):
        raise UserError(f'latency = {latency} is not allowed: must be >= 0 and finite (s)')
    sc = with_overrides(scenario, k=k)
    if sc.estimator is None:
        raise UserError('the latency analysis needs an estimator (not estimator: perfect)')
    horizon = latency + jitter + 0.5 if mode == 'predictor' else 0.0
    sc = sc.replace(sonar=sc.sonar.replace(latency=latency, latency_jitter=jitter),
                    estimator=sc.estimator.replace(predict_to_arrival=(mode == 'arrival')),
                    controller=sc.controller.replace(latency_horizon_s=horizon))
    if mode == 'none':
        sc = sc.replace(estimate_timeout_s=max(sc.estimate_timeout_s, latency + jitter + 0.5))
    return sc


def critical_latency(scenario: Scenario | str | Path, *, mode: str = 'predictor',
                     k: float | None = None, latency_max: float = 2.0) -> float:
    """Smallest sonar latency [s] at which the linearised loop is unstable (spectral radius
    of the monodromy >= 1), on the plant-tick grid: a scan every ``ceil(0.05 s / dt)`` ticks,
    the first crossing refined by bisection to one tick. 0.0 if unstable without latency,
    ``inf`` if stable up to ``latency_max``."""
    sc = with_overrides(scenario, k=k)
    dt = 1.0 / sc.plant_rate_hz

    def unstable(ticks: int) -> bool:
        return spectral_radius(with_latency(sc, ticks * dt, mode)) >= 1.0

    if unstable(0):
        return 0.0
    stride = max(1, math.ceil(0.05 / dt))
    last = int(math.floor(latency_max / dt + 1e-9))
    lo = 0
    for hi in range(stride, last + stride, stride):
        hi = min(hi, last)
        if unstable(hi):
            while hi - lo > 1:
                mid = (lo + hi) // 2
                lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
            return hi * dt
        lo = hi
    return math.inf


def late_p2p(t: np.ndarray, x: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    """Peak-to-peak [m] of the position ``x`` (time on axis 0) over ``window`` [s] of ``t``."""
    sel = (t >= window[0]) & (t <= window[1])
    if not np.any(sel):
        raise UserError(f'window = {window} is not allowed: it holds no sample')
    return np.ptp(x[sel], axis=0)


def simulated_p2p(scenario: Scenario | str | Path, latency: float, mode: str,
                  ks: Sequence[float], seeds: Sequence[int], *, jitter: float = 0.0,
                  window: tuple[float, float] | None = None) -> np.ndarray:
    """Late peak-to-peak [m] of the simulated loop, shape ``(len(seeds), len(ks))``: one run
    per seed (its own sonar streams) and gain ``k`` [1/s] (common random numbers across k).
    ``window`` defaults to the last third of the run."""
    from auv_plant_sim.sim.engine import simulate
    sc = with_latency(scenario, latency, mode, jitter=jitter)
    phi = float(sc.controller.phi)
    eta = np.broadcast_to(np.asarray(ks, dtype=float) * phi, (len(seeds), len(ks))).copy()
    sc = sc.replace(controller=sc.controller.replace(eta=eta))
    run = simulate(sc, (len(seeds), len(ks)), seed=list(seeds), record=['x'], engine='numpy')
    t = np.arange(run.x.shape[0]) * (1.0 / sc.plant_rate_hz)
    w = window if window is not None else (2.0 * sc.duration_s / 3.0, sc.duration_s)
    return late_p2p(t, run.x, w)
