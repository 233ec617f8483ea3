"""The controller's whole cycle, once (pure numpy, no rclpy): control period, failsafe on a
stale or missing estimate, the sliding-mode law with its limits, and the integrator hold.

Each cycle at ``now_ns``:

1. the step length is the time since the previous cycle, clamped to ``[0, 5 periods]``
   (the first cycle uses one period);
2. **failsafe**: without an estimate, with one older than ``estimate_timeout_s`` (by its
   stamp) or with a non-finite one, the command is zero propeller speed and the error
   integral and the rate-limited command are held (not stepped), so the loop resumes from
   them without a jump;
3. otherwise the law (:class:`~auv_sonar_servo.sliding_mode.SlidingModeController`: surface,
   boundary layer, command limit, anti-windup) runs on the estimate.

With the law's ``latency_horizon_s > 0`` the estimate is first carried from its stamp to now
through the commands sent since (:mod:`auv_sonar_servo.latency_predictor`), and the failsafe
allows that much more age.

Batch-shaped: the ``sliding_mode_controller`` node steps shape ``()``, the closed-loop
simulation a batch of vehicles, with the same code.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from auv_msgs_util.validation import require_range
from auv_sonar_servo.batch_ops import all_, any_, isfinite
from auv_sonar_servo.latency_predictor import CommandHistory, predict_through_commands
from auv_sonar_servo.sliding_mode import ControlOutput, SlidingModeController, SlidingModeParams

NO_ESTIMATE_NS = np.iinfo(np.int64).min // 2
"""Estimate stamp meaning "no estimate received yet"."""
ESTIMATE_TIMEOUT_S = 0.25
"""Default estimate age that triggers the failsafe [s]: five 20 Hz control periods. With the
estimator's 0.2 s coast this bounds the time the law acts on predictions alone to 0.45 s; at
0.5 s + 0.5 s a sonar dropout let the law push the vehicle on an extrapolated estimate for a
full second (below ``min_standoff`` in 5 of 32 seeds of ``paper_step``)."""


class ControlStep(NamedTuple):
    """Outcome of one :meth:`ControllerPipeline.step`.

    Attributes
    ----------
    n : ndarray (numpy.float64 from one controller's scalar path)
        Propeller command [rad/s] (0 in failsafe).
    ok : ndarray of bool
        The estimate was usable (not in failsafe).
    output : ControlOutput or None
        The law's terms; None when every element is in failsafe (the law was not run).
    dt : float
        Step length used [s].
    """

    n: np.ndarray | np.float64
    ok: np.ndarray
    output: ControlOutput | None
    dt: float


def estimate_ok(now_ns: int, estimate_ns: np.ndarray | int, x: ArrayLike, xdot: ArrayLike,
                timeout_s: float) -> np.ndarray:
    """The estimate (stamp ``estimate_ns`` [ns], ``x`` [m], ``xdot`` [m/s]) is usable at
    ``now_ns``: it exists, is at most ``timeout_s`` [s] old and finite (elementwise)."""
    age = (now_ns - estimate_ns) * 1e-9
    return (estimate_ns != NO_ESTIMATE_NS) & (age <= timeout_s) & isfinite(x) & isfinite(xdot)


def failsafe_reason(now_ns: int, estimate_ns: int | None, x: float, xdot: float,
                    timeout_s: float) -> str | None:
    """Why one controller is in failsafe (None when it is not), in words for logs and
    ``/diagnostics``; decided by :func:`estimate_ok`."""
    stamp = NO_ESTIMATE_NS if estimate_ns is None else estimate_ns
    if bool(estimate_ok(now_ns, stamp, x, xdot, timeout_s)):
        return None
    if estimate_ns is None:
        return 'no estimate yet'
    age = (now_ns - estimate_ns) * 1e-9
    if not age <= timeout_s:
        return f'estimate is {age:.3f} s old (timeout {timeout_s} s)'
    return 'estimate is not finite'


def control_interval(now_ns: int, last_ns: int, period_s: float) -> float:
    """Step length [s] of a control cycle at ``now_ns`` after one at ``last_ns`` [ns]: the
    time between them, clamped to ``[0, 5 period_s]`` (a late or stalled timer)."""
    return min(max((now_ns - last_ns) * 1e-9, 0.0), 5.0 * period_s)


class ControllerPipeline:
    """Control period, failsafe and the sliding-mode law of a batch of controllers.

    Parameters
    ----------
    params : SlidingModeParams
        Gains and limits (``pipeline.controller.params`` may be replaced between steps).
    period_s : float
        Nominal control period [s], > 0.
    estimate_timeout_s : float
        Estimate age that triggers the failsafe [s], > 0.
    batch_shape : tuple of int
        Number of independent controllers.
    """

    def __init__(self, params: SlidingModeParams, period_s: float,
                 estimate_timeout_s: float = ESTIMATE_TIMEOUT_S,
                 batch_shape: tuple[int, ...] = ()) -> None:
        self.controller = SlidingModeController(params, batch_shape)
        self.period_s = require_range('period_s', period_s, gt=0.0, unit='s')
        self.estimate_timeout_s = require_range('estimate_timeout_s', estimate_timeout_s,
                                                gt=0.0, unit='s')
        self.batch_shape = tuple(batch_shape)
        self.last_control_ns: int | None = None
        self.history = CommandHistory()     # the commands sent (latency predictor)

    @property
    def estimate_age_limit_s(self) -> float:
        """Estimate age [s] beyond which the failsafe holds: ``estimate_timeout_s``, plus the
        law's ``latency_horizon_s`` that the latency predictor bridges."""
        return self.estimate_timeout_s + self.controller.params.latency_horizon_s

    def control_dt(self, now_ns: int) -> float:
        """Step length of a cycle at ``now_ns`` [s], and remember the cycle."""
        dt = (self.period_s if self.last_control_ns is None else
              control_interval(now_ns, self.last_control_ns, self.period_s))
        self.last_control_ns = now_ns
        return dt

    def step(self, now_ns: int, estimate_ns: np.ndarray | int, x: ArrayLike, xdot: ArrayLike,
             setpoint: ArrayLike) -> ControlStep:
        """One control cycle at ``now_ns`` [ns] from the newest estimate.

        Parameters
        ----------
        estimate_ns : int or array of int64
            Stamp of the newest estimate [ns] (:data:`NO_ESTIMATE_NS` = none yet).
        x, xdot : float or array
            The estimate: position [m] and velocity [m/s] in the target frame.
        setpoint : float or array
            Commanded position [m].
        """
        if self.controller.params.latency_horizon_s > 0.0:
            keep = self.estimate_age_limit_s
            ok = estimate_ok(now_ns, estimate_ns, x, xdot, keep)
            p = self.controller.params
            since = np.maximum(estimate_ns, now_ns - int(keep * 1e9))
            x, xdot = predict_through_commands(x, xdot, since, now_ns, self.history,
                                               p.alpha_hat, p.beta_hat, p.current_hat)
            if not self.batch_shape:
                x, xdot = float(x), float(xdot)
            step = self._step(now_ns, ok, x, xdot, setpoint)
            self.history.add(now_ns, step.n, keep)
            return step
        return self._step(now_ns, estimate_ok(now_ns, estimate_ns, x, xdot,
                                              self.estimate_timeout_s), x, xdot, setpoint)

    def _step(self, now_ns: int, ok: np.ndarray, x: ArrayLike, xdot: ArrayLike,
              setpoint: ArrayLike) -> ControlStep:
        dt = self.control_dt(now_ns)
        shape = self.batch_shape
        ctl = self.controller
        if not any_(ok):
            n0 = np.zeros(shape)
            # the beyond-the-paper model thrust and observer learn that zero was sent
            ctl.command_sent(0.0 if not shape else n0, dt)
            return ControlStep(n0, ok, None, dt)
        if all_(ok):
            out = ctl.step(x, xdot, dt, x_com=setpoint)
            return ControlStep(out.n, ok, out, dt)
        held = ctl.z, ctl.x_ref                        # some elements in failsafe: their
        beyond = ctl.params.beyond_paper               # law runs on placeholders (NaN for
        hold = np.nan if beyond else setpoint          # an observer, which must not see a
        out = ctl.step(np.where(ok, x, hold), np.where(ok, xdot, 0.0), dt,   # fake x), its
                       x_com=setpoint)                 # state is held
        ctl.z = np.where(ok, ctl.z, held[0])
        ctl.x_ref = np.where(ok, ctl.x_ref, held[1])
        n = np.where(ok, out.n, 0.0)
        if beyond:
            ctl.command_sent(n, dt, replaces_step=True)
        return ControlStep(n, ok, out, dt)

