"""Sonar-latency predictor of the controller: the estimate, valid at its stamp, carried to now
through the commands sent since (pure numpy, batch-shaped).

A sonar return taken at ``t_s`` arrives ``d`` later; the range filter fuses it at ``t_s``
(:mod:`auv_sonar_servo.delayed_update`) and its estimate ``(x, xdot)`` is valid at ``t_s``.
The controller knows what happened since: the commands ``n_i`` it sent at ``t_i`` (each held
until the next, as the plant holds them). With ``latency_horizon_s > 0`` it integrates its
own model of the surge dynamics (the law's ``alpha_hat``, ``beta_hat``, ``current_hat``) from
the estimate at ``t_s`` to ``now`` under those commands::

    dx/dt = xdot,   dxdot/dt = beta_hat n|n| - alpha_hat u|u|,   u = xdot - current_hat

(Heun's rule over each held-command interval, the intervals being the control periods) and
feeds the law the prediction: a Smith predictor (Smith, "A controller to overcome dead time",
ISA J. 1959) with the state rebuilt from the estimate rather than an output correction. With
an exact model the law sees the state at ``now`` and the delay leaves the loop; a model error
``delta f`` [m/s^2] costs about ``delta f d^2 / 2`` [m] of position. The thruster lag is not
in the model (``tau = 0``: the thrust follows ``beta n|n|`` at once).

The failsafe then accepts an estimate up to ``estimate_timeout_s + latency_horizon_s`` old
(by stamp): the horizon is the largest delay the predictor bridges. ``latency_horizon_s = 0``
(default) is the controller without it, bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class CommandHistory:
    """The commands sent [rad/s] and when [ns], the last ``keep_s`` seconds of them (one
    time for the batch, one command per element)."""

    def __init__(self) -> None:
        self.t_ns: list[int] = []
        self.n: list[Any] = []

    def add(self, t_ns: int, n: Any, keep_s: float) -> None:
        """Record the command ``n`` sent at ``t_ns``; forget those replaced more than
        ``keep_s`` [s] ago."""
        self.t_ns.append(int(t_ns))
        self.n.append(np.array(n, dtype=float))
        cutoff = t_ns - int(keep_s * 1e9)
        while len(self.t_ns) > 1 and self.t_ns[1] <= cutoff:
            self.t_ns.pop(0)
            self.n.pop(0)


def _heun(x: Any, v: Any, n: Any, d: Any, alpha_hat: Any, beta_hat: Any,
          current_hat: Any) -> tuple[Any, Any]:
    # one step of d [s] (>= 0, per element) under the held command n [rad/s]
    def accel(v_: Any) -> Any:
        u = v_ - current_hat
        return beta_hat * n * np.abs(n) - alpha_hat * u * np.abs(u)

    a0 = accel(v)
    a1 = accel(v + a0 * d)
    v_new = v + 0.5 * (a0 + a1) * d
    return x + 0.5 * (v + v_new) * d, v_new


def predict_through_commands(x: Any, xdot: Any, stamp_ns: Any, now_ns: int,
                             history: CommandHistory, alpha_hat: Any, beta_hat: Any,
                             current_hat: Any) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and speed [m/s] at ``now_ns`` of the estimate ``(x, xdot)`` valid at
    ``stamp_ns`` [ns] (per element), integrated through the commands of ``history`` (zero
    before the first recorded one); an estimate stamped at or after ``now_ns`` is returned as
    it is."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(xdot, dtype=float)
    start = np.minimum(np.asarray(stamp_ns, dtype=np.int64), now_ns)
    edges = [-(2 ** 62)] + history.t_ns + [now_ns]
    commands = [np.zeros(np.shape(x))] + history.n
    for i, n in enumerate(commands):
        lo, hi = edges[i], min(edges[i + 1], now_ns)
        if hi <= lo:
            continue
        d = np.maximum(hi - np.maximum(start, lo), 0) * 1e-9
        if not np.any(d > 0.0):
            continue
        x, v = _heun(x, v, n, d, alpha_hat, beta_hat, current_hat)
    return x, v
