"""The range estimator's whole per-return pipeline, once (pure numpy, no rclpy).

One sonar return (a :class:`SonarReturn`: stamp, range, the sensor's own valid interval,
frame and radiation type) goes through, in order:

1. **screening** (:mod:`auv_sonar_servo.screening`): a foreign ``frame_id`` or
   ``radiation_type`` is dropped (``foreign``); a stamp at or before the last used one
   (``out_of_order``: the filter cannot predict backwards); a stamp closer than
   ``1 / max_rate_hz`` to the last used one (``flood``);
2. **frozen detection**: ``frozen_count`` bit-identical ranges in a row flag a frozen sonar
   (invalid with ``frozen_is_invalid``);
3. **validity** (REP-117): NaN, +-inf and values outside the message's own
   ``[min_range, max_range]`` never reach the filter;
4. **stale filter**: after more than ``coast_timeout_s`` without a valid return (a sonar
   dropout, the node inactive for a while), the filter's rate and acceleration no longer
   describe the vehicle, and a prediction across the gap (its covariance capped at
   ``max_variance``) would correct them by a large, wrong amount on the first return; the
   first valid return after such a gap initialises the filter afresh instead (a run of
   returns rejected by the gate is the re-acquire rule's, step 5);
5. the gated **Kalman filter** with re-acquisition
   (:class:`~auv_sonar_servo.range_estimator.RangeEstimator`), predicted by the stamp
   difference;
6. **confirm and coast**: after the filter (re-)initialises, the estimate is withheld until
   ``confirm_count`` returns (the initialising one included) were taken by the filter, so the
   controller stays in its failsafe until the rate estimate has converged; it is then
   published while the last accepted return is at most ``coast_timeout_s`` old (by stamp);
7. **delayed update** (:mod:`auv_sonar_servo.delayed_update`): the filter stands at the last
   return's stamp, a late return fused at its stamp; given the arrival time the delivery
   delay and the delayed updates are counted, and with ``predict_to_arrival`` the estimate
   handed on (:meth:`EstimatorPipeline.estimate`) is predicted to the arrival.

Every array has a leading batch shape: the ``range_estimator`` node steps batch shape ``()``
on each message, ``auv-servo reestimate`` on each recorded message, and the closed-loop
simulation a batch of vehicles at once, so the three agree return for return.
:func:`diagnostic_report` builds the ``/diagnostics`` level, message and key/values of one
pipeline, for the node and ``reestimate`` alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from auv_msgs_util.validation import require_int, require_range
from auv_sonar_servo.batch_ops import all_, any_, logical_not, where
from auv_sonar_servo.delayed_update import DelayStats, delayed_estimate
from auv_sonar_servo.screening import frame_mismatch, too_fast, type_mismatch
from auv_sonar_servo.range_estimator import (ACCEPTED, INITIALIZED, INVALID, REACQUIRED,
                                             REJECTED, UNINITIALIZED, RangeEstimator,
                                             measurement_valid,
                                             RangeEstimatorParams)

__all__ = ['ACCEPTED', 'REJECTED', 'INVALID', 'REACQUIRED', 'INITIALIZED', 'UNINITIALIZED',
           'FOREIGN', 'OUT_OF_ORDER', 'FLOOD', 'SCREENED_NAMES', 'OK', 'WARN', 'ERROR', 'STALE',
           'FILTER_FIELDS', 'SCREENING_FIELDS', 'SonarReturn', 'ScreeningParams', 'coast',
           'stale_filter',
           'PipelineStep', 'EstimatorPipeline', 'diagnostic_report', 'estimator_params',
           'screening_params']

FOREIGN, OUT_OF_ORDER, FLOOD = 6, 7, 8
"""Statuses of a return dropped by screening (after the filter's statuses 0-5)."""
SCREENED_NAMES = ('foreign', 'out_of_order', 'flood')
OK, WARN, ERROR, STALE = 0, 1, 2, 3
"""Diagnostic levels (the values of diagnostic_msgs/DiagnosticStatus)."""
NEVER_NS = np.iinfo(np.int64).min // 2


class SonarReturn(NamedTuple):
    """One sonar return per batch element, as sensor_msgs/Range carries it.

    Attributes
    ----------
    stamp_ns : int or ndarray of int64
        Header stamp [ns].
    range : float or ndarray
        Measured range [m]; NaN, +-inf are REP-117 no-return codes.
    min_range, max_range : float or ndarray
        The sensor's own valid interval [m].
    frame_id : str
        Header frame_id (one for the batch).
    radiation_type : int or ndarray of int
        0 ULTRASOUND, 1 INFRARED.
    variance : float or ndarray
        The return's reported variance [m^2] (0: unknown), read by the filter's
        signal-quality rules (:mod:`auv_sonar_servo.return_quality`) when they are on.
    """

    stamp_ns: Any
    range: Any
    min_range: Any = 0.0
    max_range: Any = math.inf
    frame_id: str = 'sonar'
    radiation_type: Any = 0
    variance: Any = 0.0


@dataclass(frozen=True)
class ScreeningParams:
    """Screening, frozen and coast rules of the pipeline (SI units), validated on construction.

    Attributes
    ----------
    expected_frame_id : str
        Only returns with this frame_id are used ('' = any).
    expected_radiation_type : int
        Only returns of this type are used (-1 = any).
    max_rate_hz : float
        Returns closer than ``1 / max_rate_hz`` [s] (by stamp) to the last used one are a
        flood [Hz], > 0.
    frozen_count : int
        Bit-identical returns in a row that flag a frozen sonar, >= 2.
    frozen_is_invalid : bool
        Returns of a frozen sonar are invalid.
    coast_timeout_s : float
        The estimate is withheld once no return was accepted for this long [s], >= 0; the
        next valid return after such a gap initialises the filter afresh.
    confirm_count : int
        After the filter (re-)initialises, the estimate is published only once this many
        returns were taken by it (initialising and accepted ones), >= 1 (1: at once).
    frame_prefix : str
        The vehicle's frame prefix (``auv1/``, :mod:`auv_msgs_util.namespaces`): returns must
        come from ``frame_prefix + expected_frame_id``.
    """

    expected_frame_id: str = 'sonar'
    expected_radiation_type: int = 0
    max_rate_hz: float = 200.0
    frozen_count: int = 10
    frozen_is_invalid: bool = False
    coast_timeout_s: float = 0.2
    confirm_count: int = 10
    frame_prefix: str = ''

    def __post_init__(self) -> None:
        require_int('expected_radiation_type', self.expected_radiation_type, ge=-1, le=1)
        require_range('max_rate_hz', self.max_rate_hz, gt=0.0, unit='Hz', allow_inf=True)
        require_int('frozen_count', self.frozen_count, ge=2)
        require_range('coast_timeout_s', self.coast_timeout_s, ge=0.0, unit='s',
                      allow_inf=True)
        require_int('confirm_count', self.confirm_count, ge=1)

    def replace(self, **changes: Any) -> 'ScreeningParams':
        """Return a copy with some fields changed (validated again)."""
        return replace(self, **changes)


class PipelineStep(NamedTuple):
    """Outcome of one :meth:`EstimatorPipeline.step`, batch-shaped.

    Attributes
    ----------
    status : ndarray of int
        A filter status (ACCEPTED ... UNINITIALIZED) or FOREIGN, OUT_OF_ORDER, FLOOD.
    nis : ndarray
        Normalised innovation squared of a return that reached the filter (else NaN).
    publish : ndarray of bool
        The estimate is to be published for this return (not coasting too long).
    interval_s : ndarray
        Stamp interval to the previous in-order return [s] (NaN if none): what the rate
        explanation of :mod:`auv_sonar_servo.screening` judges.
    """

    status: np.ndarray
    nis: np.ndarray
    publish: np.ndarray
    interval_s: np.ndarray


def _batch(value: Any, dtype: Any, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(value, dtype=dtype)
    return a if a.shape == shape else np.broadcast_to(a, shape)


def ns_to_s(a: Any) -> Any:
    """Nanoseconds to seconds (elementwise)."""
    return a * 1e-9


def frozen_run(identical_run: Any, frozen_count: int) -> Any:
    """A frozen sonar: ``frozen_count`` or more bit-identical returns in a row (elementwise)."""
    return identical_run >= frozen_count


def screen(stamp: Any, value: Any, min_range: Any, max_range: Any, foreign: Any,
           last_stamp_ns: Any, prev_in_order_ns: Any, identical_run: Any, last_value: Any,
           max_rate_hz: float, frozen_count: int, frozen_is_invalid: bool) -> tuple:
    """Steps 1-3 of the pipeline for one return per element (Python scalars or arrays alike):
    order and rate screening (``foreign`` decided by the caller), frozen detection and
    validity against the message's own ``[min_range, max_range]``.

    Returns ``(out_of_order, flood, used, interval_s, dt_s, z, last_stamp_ns,
    prev_in_order_ns, identical_run, last_value)``: the masks, the stamp interval to the
    previous in-order return (NaN if none), the filter's prediction interval, the range the
    filter gets (NaN when invalid) and the new screening state. :meth:`EstimatorPipeline.step`
    and each vehicle of the compiled closed loop (:mod:`auv_plant_sim.sim.compiled`) run it.
    """
    has_last = last_stamp_ns != NEVER_NS
    out_of_order = logical_not(foreign) & has_last & (stamp <= last_stamp_ns)
    in_order = logical_not(foreign | out_of_order)
    has_prev = in_order & (prev_in_order_ns != NEVER_NS) & (stamp > prev_in_order_ns)
    interval = where(has_prev, ns_to_s(stamp - prev_in_order_ns), math.nan)
    prev_in_order_ns = where(in_order, stamp, prev_in_order_ns)
    dt = where(has_last, ns_to_s(stamp - last_stamp_ns), 0.0)
    flood = in_order & has_last & too_fast(dt, max_rate_hz)
    used = in_order & logical_not(flood)
    last_stamp_ns = where(used, stamp, last_stamp_ns)
    # bit-identical finite ranges in a row; a run of +-inf (no return) is a dropout
    same = (value == last_value) & (abs(value) < math.inf)
    identical_run = where(used, where(same, identical_run + 1, 1), identical_run)
    last_value = where(used, value, last_value)
    valid = (min_range <= value) & (value <= max_range)   # REP-117
    if frozen_is_invalid:
        valid = valid & logical_not(frozen_run(identical_run, frozen_count))
    z = where(valid, value, math.nan)
    return (out_of_order, flood, used, interval, dt, z, last_stamp_ns, prev_in_order_ns,
            identical_run, last_value)


def stale_filter(used: Any, z: Any, min_range: float, max_range: float, stamp: Any,
                 last_valid_ns: Any, coast_timeout_s: float) -> Any:
    """Step 4 (elementwise): a used return ``z`` [m] that the filter will find valid (finite,
    in ``[min_range, max_range]``) comes more than ``coast_timeout_s`` [s] (by stamp) after
    the last valid one, ``last_valid_ns``: the filter is stale and is dropped before the
    return reaches it, so that the return initialises it afresh."""
    return used & measurement_valid(z, min_range, max_range) \
        & (last_valid_ns != NEVER_NS) & (ns_to_s(stamp - last_valid_ns) > coast_timeout_s)


def coast(used: Any, status: Any, stamp: Any, last_accepted_ns: Any, last_valid_ns: Any,
          confirmed: Any, coast_timeout_s: float, confirm_count: int) -> tuple[Any, Any, Any,
                                                                            Any]:
    """Step 6 (elementwise): a used return accepted, initialised or re-acquired by the
    filter renews the estimate. ``confirmed`` counts the returns taken since the filter last
    (re-)initialised (1 on that return, saturating at ``confirm_count``); the estimate is
    published once it reaches ``confirm_count`` and while the last renewing return is at most
    ``coast_timeout_s`` [s] old (by stamp). ``last_valid_ns`` is the stamp of the last return
    the filter found valid (for :func:`stale_filter`). Returns ``(publish, last_accepted_ns,
    last_valid_ns, confirmed)``."""
    fresh = used & ((status == INITIALIZED) | (status == REACQUIRED))
    accepted = used & (status == ACCEPTED)
    confirmed = where(fresh, 1, where(accepted & (confirmed < confirm_count), confirmed + 1,
                                      confirmed))
    last_accepted_ns = where(fresh | accepted, stamp, last_accepted_ns)
    last_valid_ns = where(fresh | accepted | (used & (status == REJECTED)), stamp,
                          last_valid_ns)
    publish = used & (last_accepted_ns != NEVER_NS) & (confirmed >= confirm_count) \
        & (ns_to_s(stamp - last_accepted_ns) <= coast_timeout_s)
    return publish, last_accepted_ns, last_valid_ns, confirmed


class EstimatorPipeline:
    """Screening, frozen detection, validity, gated Kalman filter and coast, batch-shaped.

    Parameters
    ----------
    params : RangeEstimatorParams
        Filter tuning (``pipeline.estimator.params`` may be replaced between steps).
    screening : ScreeningParams
        Screening, frozen and coast rules (``pipeline.screening`` may be replaced).
    batch_shape : tuple of int
        Number of independent pipelines.
    """

    def __init__(self, params: RangeEstimatorParams,
                 screening: ScreeningParams | None = None,
                 batch_shape: tuple[int, ...] = ()) -> None:
        shape = tuple(batch_shape)
        self.batch_shape = shape
        self.estimator = RangeEstimator(params, shape)
        self.screening = screening if screening is not None else ScreeningParams()
        # batch shape (): Python scalars (the node's per-message path), else arrays
        ints = (lambda v: v) if not shape else (lambda v: np.full(shape, v, dtype=np.int64))
        self.last_stamp_ns: Any = ints(NEVER_NS)            # last used return
        self.prev_in_order_ns: Any = ints(NEVER_NS)
        self.last_accepted_ns: Any = ints(NEVER_NS)
        self.last_valid_ns: Any = ints(NEVER_NS)          # last return the filter found valid
        self.identical_run: Any = ints(0)
        self.confirmed: Any = ints(0)       # returns taken since the filter (re-)initialised
        self.last_value: Any = math.nan if not shape else np.full(shape, np.nan)
        self.counts: dict[str, Any] = {
            k: ints(0) for k in ('received', 'processed', 'published') + SCREENED_NAMES}
        self.delay = DelayStats(shape)      # delivery delay and delayed updates (step 7)

    # -- state queries -------------------------------------------------------------------
    @property
    def has_stamp(self) -> Any:
        """A return has been used (passed screening)."""
        return self.last_stamp_ns != NEVER_NS

    @property
    def has_accepted(self) -> Any:
        """A return has been accepted (or initialised / re-acquired) by the filter."""
        return self.last_accepted_ns != NEVER_NS

    @property
    def frozen(self) -> Any:
        """The sonar repeats bit-identical returns (``identical_run >= frozen_count``)."""
        return frozen_run(self.identical_run, self.screening.frozen_count)

    @property
    def confirming(self) -> Any:
        """The filter (re-)initialised and has taken fewer than ``confirm_count`` returns
        since: the estimate is withheld."""
        return self.has_accepted & (self.confirmed < self.screening.confirm_count)

    def coasting_s(self) -> Any:
        """Stamp time from the last accepted to the last used return [s] (0 before any)."""
        return where(self.has_accepted & self.has_stamp,
                     ns_to_s(self.last_stamp_ns - self.last_accepted_ns), 0.0)

    def filter_counts(self) -> dict[str, Any]:
        """accepted (incl. initialised) / rejected / invalid / reacquired, as on /diagnostics."""
        c = self.estimator.counts
        return {'accepted': c['accepted'] + c['initialized'], 'rejected': c['rejected'],
                'invalid': c['invalid'], 'reacquired': c['reacquired']}

    # -- the rules -----------------------------------------------------------------------
    def estimate(self, now_ns: Any) -> tuple[np.ndarray, np.ndarray, Any]:
        """The estimate handed on at ``now_ns`` [ns]: ``(x, P, stamp_ns)``, the filter (at
        the last used return's stamp) predicted to ``now_ns`` with ``predict_to_arrival``
        (:func:`~auv_sonar_servo.delayed_update.delayed_estimate`)."""
        return delayed_estimate(self.estimator, self.last_stamp_ns, now_ns)

    def step(self, ret: SonarReturn, now_ns: Any = None, present: Any = None) -> PipelineStep:
        """Screen one return per element, then filter it and decide whether to publish.

        ``now_ns`` [ns]: the return's arrival (None: at its stamp), for the delay statistics;
        ``present`` (a batch's bool mask, None = all): the elements that receive a return
        now, the others left as they are."""
        s, shape = self.screening, self.batch_shape
        # batch-shaped arrays, or Python scalars for one element
        stamp: Any
        value: Any
        kind: Any
        if shape:
            stamp = _batch(ret.stamp_ns, np.int64, shape)
            value = _batch(ret.range, float, shape)
            kind = _batch(ret.radiation_type, np.int64, shape)
        else:
            stamp, value, kind = int(ret.stamp_ns), float(ret.range), int(ret.radiation_type)
        self.counts['received'] += 1 if present is None else present
        foreign = frame_mismatch(ret.frame_id, s.expected_frame_id, s.frame_prefix) \
            | type_mismatch(kind, s.expected_radiation_type)
        if shape:
            foreign = _batch(foreign, bool, shape)
        counted_foreign = foreign
        if present is not None:      # an absent element is screened out without a trace
            counted_foreign = foreign & present
            foreign = foreign | ~present
        (out_of_order, flood, used, interval, dt, z, self.last_stamp_ns, self.prev_in_order_ns,
         self.identical_run, self.last_value) = screen(
            stamp, value, ret.min_range, ret.max_range, foreign, self.last_stamp_ns,
            self.prev_in_order_ns, self.identical_run, self.last_value, s.max_rate_hz,
            s.frozen_count, s.frozen_is_invalid)
        for name, mask in zip(SCREENED_NAMES, (counted_foreign, out_of_order, flood)):
            self.counts[name] += mask
        status: Any = where(foreign, FOREIGN, where(out_of_order, OUT_OF_ORDER, FLOOD))
        nis: Any = math.nan if not shape else np.full(shape, np.nan)
        est = self.estimator
        stale = stale_filter(used, z, est.params.min_range, est.params.max_range, stamp,
                             self.last_valid_ns, s.coast_timeout_s)
        if any_(stale):                      # dropped: this return initialises it afresh
            est.initialized = (est.initialized & logical_not(stale) if shape
                               else np.asarray(False))
        variance = ret.variance if est.params.uses_variance else None
        if all_(used):
            res = self.estimator.step(z, dt, variance)
            status, nis = ((res.status, res.nis) if shape
                           else (int(res.status), float(res.nis)))
        elif any_(used):                     # a batch where only some elements are used
            res = self._masked_step(z, dt, used, variance)
            status, nis = np.where(used, res.status, status), np.where(used, res.nis, np.nan)
        self.counts['processed'] += used
        publish, self.last_accepted_ns, self.last_valid_ns, self.confirmed = coast(
            used, status, stamp, self.last_accepted_ns, self.last_valid_ns, self.confirmed,
            s.coast_timeout_s, s.confirm_count)
        self.counts['published'] += publish
        if now_ns is not None:
            self.delay.add(True if present is None else present, used, stamp, now_ns)
        return PipelineStep(status, nis, publish, interval)

    def _masked_step(self, z: np.ndarray, dt: np.ndarray, used: np.ndarray,
                     variance: Any = None) -> Any:
        # Step every element, then restore the filter state of those not used.
        est = self.estimator
        keep = (est.x, est.P, est.initialized, est.consecutive_rejects, est.last_nis,
                {k: v.copy() for k, v in est.counts.items()})
        faults = ({k: v.copy() for k, v in est.fault_counts.items()}, est.mp_sums,
                  est.mp_motion, est.mp_run_t, est.mp_suspect_t, est.mp_candidate)
        res = est.step(z, np.where(used, dt, 0.0), variance)
        m = used
        if est.fault_counting:
            for k, v in faults[0].items():
                est.fault_counts[k] = np.where(m, est.fault_counts[k], v)
            est.mp_sums = tuple(np.where(m, a, b) for a, b in zip(est.mp_sums, faults[1]))
            est.mp_motion = tuple(np.where(m, a, b) for a, b in zip(est.mp_motion, faults[2]))
            est.mp_run_t, est.mp_suspect_t, est.mp_candidate = (
                np.where(m, a, b) for a, b in zip(
                    (est.mp_run_t, est.mp_suspect_t, est.mp_candidate), faults[3:]))
        est.x = np.where(m[..., None], est.x, keep[0])
        est.P = np.where(m[..., None, None], est.P, keep[1])
        est.initialized = np.where(m, est.initialized, keep[2])
        est.consecutive_rejects = np.where(m, est.consecutive_rejects, keep[3])
        est.last_nis = np.where(m, est.last_nis, keep[4])
        for k, v in keep[5].items():
            est.counts[k] = np.where(m, est.counts[k], v)
        return res


def diagnostic_report(pipe: EstimatorPipeline, *, age_s: float | None,
                      stale_timeout_s: float, explanations: dict[str, str] | None = None,
                      dropped_since: dict[str, int] | None = None
                      ) -> tuple[int, str, dict[str, str]]:
    """Level, message and key/values of the estimator's ``/diagnostics`` (one pipeline).

    Parameters
    ----------
    pipe : EstimatorPipeline
        Batch shape ``()``.
    age_s : float or None
        Time since the last return was received [s] (None: never).
    stale_timeout_s : float
        Older than this is STALE [s].
    explanations : dict, optional
        Active screening explanations by cause (``screening_<cause>`` keys).
    dropped_since : dict, optional
        Screened returns by cause since the last report.
    """
    est = pipe.estimator
    explanations = explanations or {}
    dropped = ', '.join(f'{k} {n}' for k, n in (dropped_since or {}).items() if n > 0)
    coast = float(pipe.coasting_s())
    run = int(pipe.identical_run)
    rejects = int(est.consecutive_rejects)
    if age_s is None or age_s > stale_timeout_s:
        level = STALE
        message = 'no sonar returns' if age_s is None else f'no sonar return for {age_s:.2f} s'
    elif coast > pipe.screening.coast_timeout_s:
        level, message = ERROR, f'no accepted return for {coast:.2f} s; estimate withheld'
        last = float(pipe.last_value)
        if not measurement_valid(last, est.params.min_range, est.params.max_range):
            message += '; the last return is ' + (
                'no return (+inf: nothing within the sonar\'s range, the target may be out of '
                'range)' if last == math.inf else 'too close (-inf)' if last == -math.inf
                else 'erroneous (NaN)' if math.isnan(last)
                else f'{last:g} m, outside the valid interval')
    elif bool(pipe.confirming):
        level, message = WARN, (f'filter (re-)initialised: {int(pipe.confirmed)} of '
                                f'{pipe.screening.confirm_count} returns taken; estimate '
                                'withheld until confirmed')
    elif bool(pipe.frozen):
        level, message = WARN, f'sonar frozen: {run} identical returns in a row'
    elif rejects > 0:
        level, message = WARN, f'{rejects} consecutive returns rejected by the gate'
    elif explanations or dropped:
        level = WARN
        message = '; '.join(list(explanations.values()) + (
            ['dropped returns since last report: ' + dropped] if dropped else []))
    else:
        level, message = OK, 'tracking'
    if est.fault_counting and level != STALE and float(est.mp_suspect_t) >= 0.0:
        level = max(level, WARN)
        message += (f'; multipath suspected: re-acquire on a consistent return at '
                    f'{float(est.mp_candidate):.2f} m refused for {float(est.mp_suspect_t):.2f}'
                    ' s (it does not agree with the predicted motion)')
    counts = {k: int(v) for k, v in pipe.filter_counts().items()}
    values: dict[str, Any] = {
        'nis': f'{float(est.last_nis):.4g}',
        'gate_threshold': f'{est.params.gate_threshold:.4g}',
        **counts,
        'out_of_order': int(pipe.counts['out_of_order']),
        'foreign': int(pipe.counts['foreign']),
        'flood': int(pipe.counts['flood']),
        'identical_run': run,
        'frozen': bool(pipe.frozen),
        'consecutive_rejects': rejects,
        'confirmed': f'{int(pipe.confirmed)}/{pipe.screening.confirm_count}',
        'range_m': f'{float(est.range):.4f}',
        'range_std_m': f'{float(est.range_std):.4g}',
        'sonar_age_s': 'never' if age_s is None else f'{age_s:.3f}',
        'delivery_delay_mean_s': f'{float(pipe.delay.mean_s):.4g}',
        'delivery_delay_max_s': f'{float(pipe.delay.max_s):.4g}',
        'delayed_updates': int(pipe.delay.delayed_updates),
    }
    if est.fault_counting:
        values.update({k: int(v) for k, v in est.fault_counts.items()})
        values['multipath_candidate_m'] = f'{float(est.mp_candidate):.4f}'
    values.update({f'screening_{c}': text for c, text in explanations.items()})
    return level, message, {k: str(v) for k, v in values.items()}


def screening_params(values: dict[str, Any], frame_prefix: str = '') -> ScreeningParams:
    """:class:`ScreeningParams` from node parameter values (by parameter name) and the
    vehicle's resolved frame prefix."""
    return ScreeningParams(**{k: values[k] for k in SCREENING_FIELDS},
                           frame_prefix=frame_prefix)


def estimator_params(values: dict[str, Any],
                     base: RangeEstimatorParams | None = None) -> RangeEstimatorParams:
    """:class:`RangeEstimatorParams` from node parameter values (by parameter name)."""
    base = base or RangeEstimatorParams()
    fields: dict[str, Any] = {k: values[k] for k in FILTER_FIELDS if k in values}
    if 'max_range_variance' in values:
        fields['max_variance'] = (values['max_range_variance'],) + base.max_variance[1:]
    return base.replace(**fields) if fields else base


FILTER_FIELDS = ('process_noise', 'measurement_noise', 'gate_threshold', 'reacquire_count',
                 'min_range', 'max_range', 'max_return_variance', 'use_return_variance',
                 'multipath_check', 'multipath_rate_tolerance', 'multipath_hold_s',
                 'predict_to_arrival')
"""Node parameters that are :class:`RangeEstimatorParams` fields."""
SCREENING_FIELDS = ('expected_frame_id', 'expected_radiation_type', 'max_rate_hz',
                    'frozen_count', 'frozen_is_invalid', 'coast_timeout_s', 'confirm_count')
"""Node parameters that are :class:`ScreeningParams` fields."""

