"""Gated constant-acceleration Kalman filter on sonar range (pure numpy core).

Paper eq. (14)-(15): the state is range, range rate and range acceleration, driven by white
jerk noise; the measurement is the range plus white noise::

    x = [r, r_dot, r_ddot],   x[k+1] = F(dt) x[k] + w,   w ~ N(0, Q(dt)),   z = r + v,  v ~ N(0, R)

``Q(dt)`` is the discretised continuous white-jerk model with spectral density
``process_noise`` [m^2/s^5] (the same matrix as ``filterpy.common.Q_continuous_white_noise``);
``R = measurement_noise`` [m^2]. A large process noise relative to measurement noise gives a
fast filter, the converse a slow one (the paper's Fig. 9 and 10).

Fault handling, per measurement:

* invalid (NaN, +-inf, outside ``[min_range, max_range]``): never reaches the filter;
* innovation gate: the normalised innovation squared ``NIS = y^2 / S`` is compared with
  ``gate_threshold`` (chi-square, 1 degree of freedom); above it the return is rejected;
* re-acquisition: after ``reacquire_count`` consecutive rejections the filter re-initialises
  on the newest return (a genuine jump is followed, not ignored forever), exactly as on its
  first return: range from the return, rate and acceleration zero, the initial covariance.
  Every state the rejections made stale is reset, so a re-acquire cannot carry a wrong rate
  into the next gate (which would reject every later return, re-acquire after
  ``reacquire_count`` more, and so on without end); every accepted update resets the
  consecutive-rejection counter;
* the covariance diagonal is capped at ``max_variance`` (scaled congruently, so it stays
  positive definite) to bound its growth during long dropouts;
* signal quality (:mod:`auv_sonar_servo.return_quality`, off by default): a return whose
  reported variance exceeds ``max_return_variance`` is dropped (invalid, counted
  ``low_quality``); with ``use_return_variance`` the update takes the return's variance as R;
* multipath (:mod:`auv_sonar_servo.multipath`, off by default): with ``multipath_check`` a
  re-acquire must agree with the predicted motion, else it is refused and counted
  ``multipath_suspected``.

Every array has a leading batch shape so that one code path serves a node and a sweep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from auv_msgs_util.errors import UserError
from auv_msgs_util.validation import require_int, require_range, require_range_array
from auv_sonar_servo.batch_ops import (ARRAY_OPS, SCALAR_OPS, all_, isfinite, maximum, minimum,
                                       select, specialise, sqrt, where)
from auv_sonar_servo.multipath import multipath_after, multipath_gate
from auv_sonar_servo.return_quality import low_quality, measurement_R

ACCEPTED, REJECTED, INVALID, REACQUIRED, INITIALIZED, UNINITIALIZED = 0, 1, 2, 3, 4, 5
FAULT_COUNT_NAMES = ('low_quality', 'multipath_suspected')
"""Counts of the signal-quality and multipath rules (kept while those features are on)."""
STATUS_NAMES = ('accepted', 'rejected', 'invalid', 'reacquired', 'initialized', 'uninitialized')
_STATUS_0D = tuple(np.asarray(code, dtype=np.int64) for code in range(len(STATUS_NAMES)))
for _a in _STATUS_0D:
    _a.setflags(write=False)


# The filter's rules, written out component by component for the constant-acceleration F and
# H = [1 0 0] (measurement_valid, predict_parts, update_parts, bound_covariance,
# filter_update): the same texts run on Python floats (one filter: no numpy per-call
# overhead), on batch arrays (elementwise, no (B, 3, 3) matrix products) and compiled per
# vehicle (auv_plant_sim.sim.compiled), so a node and a sweep agree bit for bit.
def measurement_valid(z: Any, min_range: Any, max_range: Any) -> Any:
    """Elementwise: the filter takes the range ``z`` [m] (finite, REP-117's no-return codes
    NaN / +-inf excluded, and within ``[min_range, max_range]``) -- the one validity rule of
    the filter, its gap rule (:func:`~auv_sonar_servo.estimator_pipeline.stale_filter`) and
    the estimator's diagnostics."""
    return isfinite(z) & (min_range <= z) & (z <= max_range)


def predict_parts(x: Any, P: Any, dt: Any, q: Any) -> tuple[tuple, tuple]:
    """``F x`` and ``F P F^T + Q(dt)`` on components (floats or arrays)."""
    (x0, x1, x2), ((p00, p01, p02), (p10, p11, p12), (p20, p21, p22)) = x, P
    h = 0.5 * dt * dt
    dt2 = dt * dt
    dt3 = dt2 * dt
    a00, a01, a02 = p00 + dt * p10 + h * p20, p01 + dt * p11 + h * p21, p02 + dt * p12 + h * p22
    a10, a11, a12 = p10 + dt * p20, p11 + dt * p21, p12 + dt * p22
    P_new = ((a00 + dt * a01 + h * a02 + q * (dt3 * dt2 / 20.0),
              a01 + dt * a02 + q * (dt2 * dt2 / 8.0), a02 + q * (dt3 / 6.0)),
             (a10 + dt * a11 + h * a12 + q * (dt2 * dt2 / 8.0),
              a11 + dt * a12 + q * (dt3 / 3.0), a12 + q * (dt2 / 2.0)),
             (p20 + dt * p21 + h * p22 + q * (dt3 / 6.0),
              p21 + dt * p22 + q * (dt2 / 2.0), p22 + q * dt))
    return (x0 + dt * x1 + h * x2, x1 + dt * x2, x2), P_new


def update_parts(x: Any, P: Any, y: Any, S: Any, R: Any) -> tuple[tuple, tuple]:
    """Kalman update with innovation ``y``, ``S = P00 + R``; Joseph form
    ``(I-KH) P (I-KH)^T + R K K^T`` (as filterpy), on components."""
    (x0, x1, x2), ((p00, p01, p02), (p10, p11, p12), (p20, p21, p22)) = x, P
    k0, k1, k2 = p00 / S, p10 / S, p20 / S
    m00, m01, m02 = p00 - k0 * p00, p01 - k0 * p01, p02 - k0 * p02
    m10, m11, m12 = p10 - k1 * p00, p11 - k1 * p01, p12 - k1 * p02
    m20, m21, m22 = p20 - k2 * p00, p21 - k2 * p01, p22 - k2 * p02
    rk0, rk1, rk2 = R * k0, R * k1, R * k2
    P_new = ((m00 - m00 * k0 + rk0 * k0, m01 - m00 * k1 + rk0 * k1, m02 - m00 * k2 + rk0 * k2),
             (m10 - m10 * k0 + rk1 * k0, m11 - m10 * k1 + rk1 * k1, m12 - m10 * k2 + rk1 * k2),
             (m20 - m20 * k0 + rk2 * k0, m21 - m20 * k1 + rk2 * k1, m22 - m20 * k2 + rk2 * k2))
    return (x0 + k0 * y, x1 + k1 * y, x2 + k2 * y), P_new


@dataclass(frozen=True)
class RangeEstimatorParams:
    """Filter tuning (SI units), validated on construction.

    Attributes
    ----------
    process_noise : float or array
        White-jerk spectral density q [m^2/s^5], > 0.
    measurement_noise : float or array
        Range measurement variance R [m^2], > 0.
    gate_threshold : float or array
        NIS above which a return is rejected, > 0; ``inf`` opens the gate.
        9.0 is a 3-sigma gate, 10.83 the chi-square 99.9 % point.
        These three may be arrays broadcasting to a filter batch's shape (one value per
        filter, e.g. per sweep column); each element is validated.
    reacquire_count : int
        Consecutive rejections after which the filter re-acquires on the newest return, >= 1.
    initial_variance : tuple of 3 float
        Diagonal of the covariance at initialisation [m^2, m^2/s^2, m^2/s^4], each > 0.
    max_variance : tuple of 3 float
        Cap of the covariance diagonal, each >= the initial variance.
    min_range, max_range : float
        Valid return interval [m], 0 <= min_range < max_range.
    max_return_variance : float
        Returns reporting a larger variance [m^2] are dropped as low quality, > 0 (``inf``:
        none are).
    use_return_variance : bool
        The update takes a return's reported variance as R (when known), not
        ``measurement_noise``.
    multipath_check : bool
        A re-acquire must agree with the predicted motion (:mod:`auv_sonar_servo.multipath`).
    multipath_rate_tolerance : float
        Largest difference between the candidate's and the predicted range rate [m/s], > 0.
    multipath_hold_s : float
        A refused candidate persisting this long [s] is re-acquired, > 0 (``inf``: never).
    predict_to_arrival : bool
        The estimate handed on after a late return (fused at its stamp) is predicted to its
        arrival by the filter's own model (:mod:`auv_sonar_servo.delayed_update`); off
        (default), the posterior at the stamp is handed on, stamped then.
    """

    process_noise: Any = 1.0
    measurement_noise: Any = 0.01
    gate_threshold: Any = 10.83
    reacquire_count: int = 10
    initial_variance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    max_variance: tuple[float, float, float] = (100.0, 100.0, 100.0)
    min_range: float = 0.0
    max_range: float = math.inf
    max_return_variance: float = math.inf
    use_return_variance: bool = False
    multipath_check: bool = False
    multipath_rate_tolerance: float = 0.3
    multipath_hold_s: float = 5.0
    predict_to_arrival: bool = False

    def __post_init__(self) -> None:
        # q, R and the gate may be batch-shaped (one value per sweep column), validated
        # element-wise; a scalar is left as given (the one-filter code path is unchanged)
        for name, bounds in (('process_noise', dict(gt=0.0, unit='m^2/s^5')),
                             ('measurement_noise', dict(gt=0.0, unit='m^2')),
                             ('gate_threshold', dict(gt=0.0, allow_inf=True))):
            value = require_range_array(name, getattr(self, name), **bounds)
            if np.ndim(value):
                object.__setattr__(self, name, value)
        require_int('reacquire_count', self.reacquire_count, ge=1)
        for name in ('initial_variance', 'max_variance'):
            value = tuple(getattr(self, name))
            if len(value) != 3:
                raise UserError(f'{name} = {value!r} is not allowed: must be 3 variances '
                                 '(range m^2, rate m^2/s^2, acceleration m^2/s^4)')
            for i, v in enumerate(value):
                require_range(f'{name}[{i}]', v, gt=0.0, allow_inf=(name == 'max_variance'))
            object.__setattr__(self, name, tuple(float(v) for v in value))
        for i, (v0, vmax) in enumerate(zip(self.initial_variance, self.max_variance)):
            if vmax < v0:
                raise UserError(f'max_variance[{i}] = {vmax} is not allowed: must be >= '
                                 f'initial_variance[{i}] = {v0}')
        require_range('min_range', self.min_range, ge=0.0, unit='m')
        require_range('max_range', self.max_range, gt=float(self.min_range), unit='m',
                      allow_inf=True)
        require_range('max_return_variance', self.max_return_variance, gt=0.0, unit='m^2',
                      allow_inf=True)
        require_range('multipath_rate_tolerance', self.multipath_rate_tolerance, gt=0.0,
                      unit='m/s')
        require_range('multipath_hold_s', self.multipath_hold_s, gt=0.0, unit='s',
                      allow_inf=True)
        for name in ('use_return_variance', 'multipath_check'):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise UserError(f'{name} = {getattr(self, name)!r} is not allowed: must be '
                                'true or false')
            object.__setattr__(self, name, bool(getattr(self, name)))
        if not isinstance(self.predict_to_arrival, (bool, np.bool_)):
            raise UserError(f'predict_to_arrival = {self.predict_to_arrival!r} is not '
                             'allowed: must be true or false')

    @property
    def uses_variance(self) -> bool:
        """The filter reads the returns' reported variance (a quality threshold or R)."""
        return self.use_return_variance or self.max_return_variance < math.inf

    def replace(self, **changes: Any) -> 'RangeEstimatorParams':
        """Return a copy with some fields changed (validated again)."""
        return replace(self, **changes)


class UpdateResult(NamedTuple):
    """Outcome of one :meth:`RangeEstimator.update`, batch-shaped.

    Attributes
    ----------
    status : ndarray of int
        One of ACCEPTED, REJECTED, INVALID, REACQUIRED, INITIALIZED, UNINITIALIZED.
    nis : ndarray (numpy.float64 for one filter)
        Normalised innovation squared (NaN where the return was invalid).
    """

    status: np.ndarray
    nis: np.ndarray | np.float64


def transition_matrix(dt: float) -> np.ndarray:
    """Constant-acceleration state transition ``F(dt)`` (3 x 3)."""
    return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])


def process_covariance(dt: float, q: Any) -> np.ndarray:
    """Discretised continuous white-jerk process covariance ``Q(dt)`` (3 x 3; ``q.shape +
    (3, 3)`` for an array ``q``, each entry scaled component-wise)."""
    if np.ndim(q):
        return np.asarray(q, dtype=float)[..., None, None] * process_covariance(dt, 1.0)
    return q * np.array([
        [dt ** 5 / 20.0, dt ** 4 / 8.0, dt ** 3 / 6.0],
        [dt ** 4 / 8.0, dt ** 3 / 3.0, dt ** 2 / 2.0],
        [dt ** 3 / 6.0, dt ** 2 / 2.0, dt],
    ])


class RangeEstimator:
    """A batch of gated constant-acceleration Kalman filters on range.

    Parameters
    ----------
    params : RangeEstimatorParams
        Tuning; may be replaced between steps (``estimator.params = ...``).
    batch_shape : tuple of int
        Number of independent filters.
    x0 : array_like, shape (..., 3), optional
        Initial state. Without it each filter initialises on its first valid return.
    P0 : array_like, shape (..., 3, 3), optional
        Initial covariance (default ``diag(initial_variance)``).
    """

    def __init__(self, params: RangeEstimatorParams, batch_shape: tuple[int, ...] = (),
                 x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        self.params = params
        self.batch_shape = tuple(batch_shape)
        for name in ('process_noise', 'measurement_noise', 'gate_threshold'):
            shape = np.shape(getattr(params, name))
            try:
                fits = np.broadcast_shapes(shape, self.batch_shape) == self.batch_shape
            except ValueError:
                fits = False
            if shape and (not self.batch_shape or not fits):
                raise ValueError(f'{name} has shape {shape}, which does not broadcast to the '
                                 f'batch shape {self.batch_shape}')
        self.x = np.zeros(self.batch_shape + (3,))
        self.P = np.broadcast_to(np.diag(params.initial_variance),
                                 self.batch_shape + (3, 3)).copy()
        self.initialized = np.zeros(self.batch_shape, dtype=bool)
        if x0 is not None:
            self.x[...] = x0
            self.initialized[...] = True
        if P0 is not None:
            self.P[...] = P0
        self.consecutive_rejects = np.zeros(self.batch_shape, dtype=np.int64)
        self.counts = {name: np.zeros(self.batch_shape, dtype=np.int64)
                       for name in STATUS_NAMES}
        self.last_nis: np.ndarray | np.float64 = np.full(self.batch_shape, np.nan)
        # signal quality and multipath (used only with those features on)
        self.fault_counts = {name: np.zeros(self.batch_shape, dtype=np.int64)
                             for name in FAULT_COUNT_NAMES}
        zero: Any = 0.0 if not self.batch_shape else np.zeros(self.batch_shape)
        self.mp_sums: tuple = (zero,) * 5       # the candidate track's least-squares sums
        self.mp_run_t: Any = zero               # its time at the last return [s]
        self.mp_motion: tuple = (zero,) * 5     # the motion reference's weighted sums
        self.mp_suspect_t: Any = zero * math.nan   # since the first refusal [s] (NaN: none)
        self.mp_candidate: Any = zero * math.nan   # the last refused return's range [m]
        self._dt: Any = zero

    @property
    def fault_counting(self) -> bool:
        """Signal quality or multipath features are on (their counts are kept)."""
        p = self.params
        return p.uses_variance or p.multipath_check

    def _parts(self) -> tuple[tuple, tuple]:
        if not self.batch_shape:
            x, P = self.x.tolist(), self.P.tolist()
            return tuple(x), tuple(map(tuple, P))
        return (tuple(self.x[..., i] for i in range(3)),
                tuple(tuple(self.P[..., i, j] for j in range(3)) for i in range(3)))

    def _store(self, x: Any, P: Any, mask: Any = None) -> None:
        if not self.batch_shape:
            self.x = np.array(x)
            self.P = np.array(P)
            return
        every = mask is None or bool(mask.all())
        # New arrays (callers may hold the old ones), components outermost in memory: x and
        # P keep their (..., 3) and (..., 3, 3) shapes as views, and each component the
        # arithmetic reads (x[..., i], P[..., i, j]) is one contiguous block.
        x_out = np.empty((3,) + self.batch_shape)
        P_out = np.empty((3, 3) + self.batch_shape)
        for i in range(3):
            x_out[i] = x[i] if every else np.where(mask, x[i], self.x[..., i])
            for j in range(3):
                P_out[i, j] = P[i][j] if every else np.where(mask, P[i][j], self.P[..., i, j])
        self.x = np.moveaxis(x_out, 0, -1)
        self.P = np.moveaxis(P_out, (0, 1), (-2, -1))

    def predict(self, dt: Any) -> None:
        """Propagate state and covariance by ``dt`` [s] (>= 0); uninitialised filters stay.

        ``dt`` may be batch-shaped (one interval per filter; 0 leaves a filter as it is)."""
        self._dt = dt
        if np.ndim(dt):
            dt = np.broadcast_to(np.asarray(dt, dtype=float), self.batch_shape)
            if not np.all((dt >= 0.0) & np.isfinite(dt)):
                raise ValueError(f'dt = {dt} is not allowed: must be >= 0 and finite (s)')
            if not np.any(dt > 0.0):
                return
        elif not dt >= 0.0 or not math.isfinite(dt):
            raise ValueError(f'dt = {dt} is not allowed: must be >= 0 and finite (s)')
        elif dt == 0.0:
            return
        if not self.initialized.any():
            return
        rules = _ARRAY if self.batch_shape else _SCALAR
        x, P = rules.predict_parts(*self._parts(), dt, self.params.process_noise)
        self._store(x, rules.bound_covariance(P, self.params.max_variance),
                    None if not self.batch_shape else self.initialized)

    def predicted(self, dt: Any) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance predicted by ``dt`` [s] (>= 0, may be batch-shaped), by
        :meth:`predict`'s rule, the filter itself unchanged."""
        x, P = self.x, self.P
        self.predict(dt)
        out = self.x, self.P
        self.x, self.P = x, P
        return out

    def update(self, z: ArrayLike, variance: ArrayLike | None = None) -> UpdateResult:
        """Incorporate one range return per filter, with validity check and innovation gate.

        Parameters
        ----------
        z : array_like, batch-shaped
            Measured range [m]; NaN or +-inf (REP-117 no-return codes) are invalid.
        variance : array_like, batch-shaped, optional
            The return's reported variance [m^2] (0: unknown), read by the signal-quality
            rules only.

        Returns
        -------
        UpdateResult
            Per-filter status and NIS.
        """
        return self._update(z, variance=variance)

    def _faults_before(self, z: Any, variance: Any, x: tuple, rejects: Any) -> tuple:
        # the signal-quality and multipath rules ahead of filter_update: the range it takes
        # (NaN for a low-quality return), R, the gate and re-acquire count in force
        p = self.params
        R, gate, count, mp = p.measurement_noise, p.gate_threshold, p.reacquire_count, None
        if variance is not None and p.uses_variance:
            low = low_quality(variance, p.max_return_variance)
            self.fault_counts['low_quality'] += low
            z = where(low, math.nan, z)
            R = measurement_R(variance, R, p.use_return_variance)
        if p.multipath_check:
            gate, count, t, with_z, self.mp_motion, second = multipath_gate(
                z, x[0], x[1], rejects, self.mp_run_t, self._dt, self.mp_sums, self.mp_motion,
                self.mp_suspect_t, gate, count, p.multipath_rate_tolerance, p.multipath_hold_s)
            mp = (t, with_z, second)
        return z, R, gate, count, mp

    def _faults_after(self, status: Any, rejects_before: Any, z: Any, mp: tuple) -> None:
        t, with_z, second = mp
        rejected, invalid = status == REJECTED, status == INVALID
        refused = rejected & (rejects_before + 1 >= self.params.reacquire_count)
        self.fault_counts['multipath_suspected'] += refused
        fresh = (status == INITIALIZED) | (status == REACQUIRED)
        (self.mp_sums, self.mp_motion, self.mp_run_t, self.mp_suspect_t,
         self.mp_candidate) = multipath_after(
            rejected, invalid, refused, fresh, second, z, t, self._dt, with_z, self.mp_sums,
            self.mp_motion, self.mp_run_t, self.mp_suspect_t, self.mp_candidate)

    def _update(self, z: Any, parts: tuple | None = None, variance: Any = None
                ) -> UpdateResult:
        # filter_update, on Python floats for one filter (``parts``: the predicted components,
        # handed over by step() without a round trip through numpy) or on batch arrays
        p = self.params
        x, P = parts if parts is not None else self._parts()
        faults = self.fault_counting
        if not self.batch_shape:
            R, gate, n_re, mp = p.measurement_noise, p.gate_threshold, p.reacquire_count, None
            rejects_before: Any = int(self.consecutive_rejects)
            z = float(z)
            if faults:
                z, R, gate, n_re, mp = self._faults_before(
                    z, None if variance is None else float(variance), x, rejects_before)
            status, nis, x, P, initialized, rejects = _SCALAR.filter_update(
                x, P, bool(self.initialized), rejects_before, z,
                p.min_range, p.max_range, R, gate, n_re, p.initial_variance)
            if mp is not None:
                self._faults_after(status, rejects_before, z, mp)
            if status == INITIALIZED or status == REACQUIRED:
                self.x = np.array(x)
                self.P = np.array(P)
                self.initialized = np.asarray(True)
            elif parts is not None or status == ACCEPTED:
                self._store(x, P)
            if rejects != self.consecutive_rejects:
                self.consecutive_rejects = np.asarray(rejects, dtype=np.int64)
            count = self.counts[STATUS_NAMES[status]]
            count[()] = count.item() + 1        # in place, cheaper than += on a 0-d array
            self.last_nis = np.float64(nis)
            return UpdateResult(_STATUS_0D[status], self.last_nis)
        z = np.broadcast_to(np.asarray(z, dtype=float), self.batch_shape)
        R, gate, n_re, mp = p.measurement_noise, p.gate_threshold, p.reacquire_count, None
        rejects_before = self.consecutive_rejects
        if faults:
            z, R, gate, n_re, mp = self._faults_before(
                z, None if variance is None else np.broadcast_to(
                    np.asarray(variance, dtype=float), self.batch_shape), x, rejects_before)
        status, nis, x, P, self.initialized, self.consecutive_rejects = _ARRAY.filter_update(
            x, P, self.initialized, rejects_before, z, p.min_range, p.max_range,
            R, gate, n_re, p.initial_variance)
        if mp is not None:
            self._faults_after(status, rejects_before, z, mp)
        self._store(x, P)
        for code, name in enumerate(STATUS_NAMES):
            self.counts[name] += status == code
        self.last_nis = nis
        return UpdateResult(status, nis)

    def step(self, z: ArrayLike, dt: Any, variance: ArrayLike | None = None) -> UpdateResult:
        """``predict(dt)`` then ``update(z, variance)`` (fused for one filter, same result)."""
        if self.batch_shape or not self.initialized or dt == 0.0:
            self.predict(dt)
            return self.update(z, variance)
        if not dt >= 0.0 or not math.isfinite(dt):
            raise ValueError(f'dt = {dt} is not allowed: must be >= 0 and finite (s)')
        self._dt = dt
        x, P = _SCALAR.predict_parts(*self._parts(), dt, self.params.process_noise)
        return self._update(z, (x, _SCALAR.bound_covariance(P, self.params.max_variance)),
                            variance)

    # -- outputs -------------------------------------------------------------------------
    @property
    def range(self) -> np.ndarray:
        """Estimated range [m]."""
        return self.x[..., 0]

    @property
    def range_rate(self) -> np.ndarray:
        """Estimated range rate [m/s]."""
        return self.x[..., 1]

    @property
    def range_std(self) -> np.ndarray:
        """Standard deviation of the range estimate [m]."""
        return np.sqrt(self.P[..., 0, 0])


def bound_covariance(P: tuple, vmax: tuple) -> tuple:
    """Cap the diagonal of the covariance ``P`` (3 x 3 nested tuples of components) at
    ``vmax`` (3 floats), scaling rows and columns so that ``P`` stays a covariance: the rule
    of :meth:`RangeEstimator.predict`, on floats, on arrays and compiled per vehicle
    (:mod:`auv_plant_sim.sim.compiled`)."""
    d0, d1, d2 = P[0][0], P[1][1], P[2][2]
    if all_((d0 <= vmax[0]) & (d1 <= vmax[1]) & (d2 <= vmax[2])):
        return P
    s0 = sqrt(minimum(1.0, vmax[0] / maximum(d0, 1e-300)))
    s1 = sqrt(minimum(1.0, vmax[1] / maximum(d1, 1e-300)))
    s2 = sqrt(minimum(1.0, vmax[2] / maximum(d2, 1e-300)))
    return ((P[0][0] * s0 * s0, P[0][1] * s0 * s1, P[0][2] * s0 * s2),
            (P[1][0] * s1 * s0, P[1][1] * s1 * s1, P[1][2] * s1 * s2),
            (P[2][0] * s2 * s0, P[2][1] * s2 * s1, P[2][2] * s2 * s2))


def filter_update(x: tuple, P: tuple, initialized: Any, rejects: Any, z: Any, min_range: Any,
                  max_range: Any, R: Any, gate_threshold: Any, reacquire_count: int,
                  initial_variance: tuple) -> tuple:
    """One return per filter: validity, innovation gate, re-acquisition and the Kalman update
    (:meth:`RangeEstimator.update`'s rules), on floats (one filter), on batch arrays and
    compiled per vehicle (:mod:`auv_plant_sim.sim.compiled`).

    ``x`` (3 components) and ``P`` (3 x 3 nested tuples) are the predicted state; ``rejects``
    the consecutive rejections so far. Returns ``(status, nis, x, P, initialized, rejects)``
    after the return (NIS NaN for an invalid one).
    """
    valid = measurement_valid(z, min_range, max_range)
    S = P[0][0] + R
    y = where(valid, z, 0.0) - x[0]
    nis = where(valid, y * y / S, math.nan)     # reported also on initialisation
    status = where(valid, where(initialized, where(
        nis <= gate_threshold, ACCEPTED, where(rejects + 1 >= reacquire_count, REACQUIRED,
                                               REJECTED)), INITIALIZED), INVALID)
    x_new, P_new = update_parts(x, P, y, S, R)
    x, P = select(status == ACCEPTED, (x_new, P_new), (x, P))
    v0, v1, v2 = initial_variance
    x, P = select((status == INITIALIZED) | (status == REACQUIRED),
                  ((z, 0.0, 0.0), ((v0, 0.0, 0.0), (0.0, v1, 0.0), (0.0, 0.0, v2))), (x, P))
    rejects = where(status == REJECTED, rejects + 1, where(status == INVALID, rejects, 0))
    return status, nis, x, P, initialized | valid, rejects


# the rules specialised once: to Python floats (one filter) and to numpy arrays (a batch)
_RULES = (measurement_valid, predict_parts, update_parts, bound_covariance, filter_update)
_SCALAR = specialise(SCALAR_OPS, *_RULES)
_ARRAY = specialise(ARRAY_OPS, *_RULES)
