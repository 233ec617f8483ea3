"""``range_estimator`` node: the gated Kalman range filter as a thin adapter over its core.

Subscribes ``/sonar/range`` (sensor_msgs/Range). For every return it predicts to the return's
stamp and updates (invalid returns, REP-117 +-inf and NaN or values outside the message's own
``[min_range, max_range]``, never reach the filter; outliers are gated), then publishes
``/range_estimate`` (nav_msgs/Odometry in the target-fixed frame ``sonar_target``: position
x = -range, velocity x = -range rate, with variances) and, at ``diagnostics_rate_hz``,
``/diagnostics`` (NIS, accepted / rejected / invalid / re-acquired counts, STALE when no return
arrived for ``stale_timeout_s``). Each return it takes in gets its status on
``range_estimator/return_status`` (the counts of every tool come from these:
:mod:`auv_sonar_servo.return_counts`).

Before the filter, each message is screened: a wrong ``frame_id`` or ``radiation_type`` (a
foreign publisher), a duplicate or backwards stamp, or a return arriving faster than
``max_rate_hz`` (a flood) is dropped and counted; ``frozen_count`` bit-identical returns in a
row flag a frozen sonar. Each of these shows on ``/diagnostics``. A cause that persists (every
return from a wrong frame or of a wrong type, or a sonar faster than ``max_rate_hz``) is
explained once at WARN and on ``/diagnostics`` (keys ``screening_<cause>``): the value seen, the
parameter that drops it and how to change it (:mod:`auv_sonar_servo.screening`).

After the filter (re-)initialises (its first return, a re-acquire, or the first return after
more than ``coast_timeout_s`` without an accepted one: a sonar gap, or the node inactive for a
while) the estimate is withheld until ``confirm_count`` returns were taken, so the controller
stays in its failsafe until the new estimate has converged.

Signal quality and multipath (off by default; :mod:`auv_sonar_servo.return_quality`,
:mod:`auv_sonar_servo.multipath`): returns whose Range ``variance`` exceeds
``max_return_variance`` are dropped (``low_quality`` on ``/diagnostics``); with
``use_return_variance`` the update takes that variance as R; with ``multipath_check`` a
re-acquire must agree with the motion the accepted returns explained, else it is refused
(``multipath_suspected``, ``multipath_candidate_m``, WARN "multipath suspected") and the estimate
stays withheld.

Lifecycle (managed node): with ``autostart`` (default) the node is active at once. Inactive it
ignores returns and publishes nothing; its filter is dropped on the first return after
re-activation when the gap exceeds ``coast_timeout_s``. Cleanup resets the filter and every
count. Logged once per change: filter initialised or re-initialised (and why), re-acquired,
estimate confirmed, STALE entered / left, estimate withheld / resumed, frozen sonar, flood,
each transition.

Latency: a return stamped at acquisition but delivered late is fused at its stamp and its
estimate published with that stamp (the controller's latency predictor carries it to now); with
``predict_to_arrival`` the estimate is instead predicted to the arrival (on the node's clock)
and stamped then (:mod:`auv_sonar_servo.delayed_update`). ``/diagnostics`` reports the
delivery delay (``delivery_delay_mean_s``, ``delivery_delay_max_s``: arrival minus stamp) and
the ``delayed_updates``.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, Range

from auv_msgs_util.node_clock import add_clock_diagnostics
from auv_msgs_util.node_lifecycle import AUTOSTART, destroy_state_machine, start, time_source
from auv_msgs_util.namespaces import diagnostic_name, prefixed_frame, resolve_frame_prefix
from auv_msgs_util.node_main import run_node
from auv_msgs_util.ros_params import (FRAME_PREFIX, ParamSpec, declare_parameters,
                                      clock_ns_function, install_parameter_handlers,
                                      stamp_to_ns)
from auv_msgs_util.state_changes import ENTERED, StateChanges
from auv_sonar_servo.estimator_pipeline import (FILTER_FIELDS, SCREENED_NAMES,
                                                SCREENING_FIELDS, EstimatorPipeline,
                                                ScreeningParams, SonarReturn,
                                                diagnostic_report,
                                                estimator_params, screening_params)
from auv_sonar_servo.range_estimator import (FAULT_COUNT_NAMES, INITIALIZED, REACQUIRED,
                                             RangeEstimator, RangeEstimatorParams)
from auv_sonar_servo.return_counts import RETURN_STATUS_TOPIC, STATUS_FIELDS, ReturnTally
from auv_sonar_servo.screening import PARAMETER, ScreeningExplainer

_E = RangeEstimatorParams()
_S = ScreeningParams()
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('process_noise', _E.process_noise, 'White-jerk spectral density q [m^2/s^5], > 0;'
              ' larger = faster filter', 1e-9, 1e9),
    ParamSpec('measurement_noise', _E.measurement_noise, 'Range measurement variance R [m^2],'
              ' > 0; larger = slower filter', 1e-12, 1e6),
    ParamSpec('gate_threshold', _E.gate_threshold, 'Innovation gate on NIS (chi-square, 1 dof)'
              '; 10.83 = 99.9 %; inf opens the gate', 1e-3, math.inf),
    ParamSpec('reacquire_count', _E.reacquire_count, 'Consecutive rejections after which the '
              'filter re-acquires on the newest return', 1, 1000000),
    ParamSpec('min_range', _E.min_range, 'Returns below this are invalid [m]', 0.0, 1e6),
    ParamSpec('max_range', 1000.0, 'Returns above this are invalid [m]', 0.0, 1e6),
    ParamSpec('predict_to_arrival', _E.predict_to_arrival, 'After a late return (fused at '
              'its stamp) publish the estimate predicted to its arrival, stamped then '
              '(command-blind); false publishes the posterior at the return\'s stamp'),
    ParamSpec('max_range_variance', _E.max_variance[0], 'Cap of the range variance [m^2], '
              '>= the initial range variance', 1.0, 1e12),
    ParamSpec('max_return_variance', _E.max_return_variance, 'Returns whose Range variance '
              'is above this are dropped as low quality (counted low_quality) [m^2]; inf = '
              'none', 1e-12, math.inf),
    ParamSpec('use_return_variance', _E.use_return_variance, 'The Kalman update takes each '
              "return's Range variance as R (when known, > 0) instead of measurement_noise"),
    ParamSpec('multipath_check', _E.multipath_check, 'A re-acquire must agree with the '
              'predicted motion (range rate, not near twice the predicted range), else it is '
              'refused as multipath and the estimate stays withheld'),
    ParamSpec('multipath_rate_tolerance', _E.multipath_rate_tolerance, 'Largest difference '
              "of a re-acquire candidate's range rate from the predicted one [m/s]", 1e-6,
              1e3),
    ParamSpec('multipath_hold_s', _E.multipath_hold_s, 'A refused re-acquire candidate that '
              'persists this long is taken as a real change [s]; inf = never', 1e-3,
              math.inf),
    ParamSpec('stale_timeout_s', 0.5, 'No return for this long reports STALE [s]', 0.0, 3600.0),
    ParamSpec('coast_timeout_s', _S.coast_timeout_s, 'Without an accepted return for this '
              'long the estimate is no longer published (predictions only bridge shorter '
              'gaps) [s]', 0.0, 3600.0),
    ParamSpec('confirm_count', _S.confirm_count, 'After the filter (re-)initialises (first '
              'return, re-acquire, or a gap longer than coast_timeout_s) the estimate is '
              'withheld until this many returns were taken (1 = at once)', 1, 1000000),
    ParamSpec('diagnostics_rate_hz', 2.0, 'Rate of /diagnostics [Hz]', 0.01, 100.0,
              read_only=True),
    ParamSpec('expected_frame_id', 'sonar', 'Only returns with this frame_id are used '
              '(empty = any)'),
    ParamSpec('expected_radiation_type', 0, 'Only returns of this radiation_type are used '
              '(0 ULTRASOUND, 1 INFRARED, -1 = any)', -1, 1),
    ParamSpec('max_rate_hz', 200.0, 'Returns closer than 1/max_rate_hz (by stamp) to the '
              'last used one are dropped as a flood [Hz]', 0.1, 1e6),
    ParamSpec('frozen_count', 10, 'This many bit-identical returns in a row flag a frozen '
              'sonar', 2, 1000000),
    ParamSpec('frozen_is_invalid', False, 'Treat returns of a frozen sonar as invalid (the '
              'filter coasts, then withholds the estimate); off by default because a quantised '
              'sonar at rest repeats values legitimately'),
    ParamSpec('frame_id', 'sonar_target', 'frame_id of /range_estimate (target-fixed)',
              read_only=True),
    AUTOSTART,
    FRAME_PREFIX,
)
__all__ = ['PARAMS', 'FILTER_FIELDS', 'RangeEstimatorNode', 'main']   # FILTER_FIELDS: for run_graph

_RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
_LEVELS = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
           DiagnosticStatus.STALE)


class RangeEstimatorNode(LifecycleNode):
    """Gated Kalman range estimator node (see module docstring)."""

    def __init__(self, node_name: str = 'range_estimator', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = declare_parameters(self, PARAMS)
        self.frame_prefix = resolve_frame_prefix(v['frame_prefix'], self.get_namespace())
        self.frame_id = prefixed_frame(self.frame_prefix, v['frame_id'])
        self.pipeline = EstimatorPipeline(estimator_params(v),
                                          screening_params(v, self.frame_prefix))
        self.stale_timeout_s = v['stale_timeout_s']
        self.last_receive_ns: int | None = None
        self.ignored = 0                # returns received while not active
        self.tally = ReturnTally()      # the statuses published on range_estimator/return_status
        self._screened_reported: dict[str, int] = {}
        self.explainer = ScreeningExplainer()
        self._explained: set[str] = set()
        self.active = False             # lifecycle state active: returns are filtered
        self.changes = StateChanges()   # what has been logged: stale, withheld, frozen, flood
        self._quiet_transitions = bool(v['autostart'])
        install_parameter_handlers(self, PARAMS, self._apply_parameters)
        self._now_ns = clock_ns_function(self.get_clock())   # once per return
        self._odom_msg = Odometry()     # refilled for every estimate
        self._odom_msg.header.frame_id = self.frame_id
        self._odom_msg.child_frame_id = prefixed_frame(self.frame_prefix, 'base_link')
        self._odom_msg.pose.pose.orientation.w = 1.0
        self.estimate_pub = self.create_lifecycle_publisher(Odometry, 'range_estimate',
                                                            _RELIABLE)
        self.diag_pub = self.create_lifecycle_publisher(DiagnosticArray, '/diagnostics',
                                                        _RELIABLE)
        self.status_pub = self.create_lifecycle_publisher(JointState, RETURN_STATUS_TOPIC,
                                                          _RELIABLE)
        self._status_msg = JointState(name=list(STATUS_FIELDS))
        sub = self.create_subscription(Range, 'sonar/range', self._on_range, _RELIABLE)
        self.create_timer(1.0 / v['diagnostics_rate_hz'], self.publish_diagnostics)
        p, screening = self.estimator.params, self.pipeline.screening
        expected = (prefixed_frame(self.frame_prefix, screening.expected_frame_id)
                    if screening.expected_frame_id else 'any')
        self.get_logger().info(
            f'process_noise {p.process_noise:g} m^2/s^5, measurement_noise '
            f'{p.measurement_noise:g} m^2, gate {p.gate_threshold:g}, valid '
            f'[{p.min_range:g}, {p.max_range:g}] m, coast {screening.coast_timeout_s:g} s; '
            f'{sub.topic_name} (frame {expected!r}) -> '
            f'{self.estimate_pub.topic_name} (frame {self.frame_id!r}); {time_source(self)}; '
            + ('autostart: active' if v['autostart'] else 'unconfigured, waiting for '
               f'{self.get_fully_qualified_name()}/change_state'))
        start(self, v['autostart'])
        self._quiet_transitions = False

    @property
    def estimator(self) -> RangeEstimator:
        """The pipeline's Kalman filter (assignable: replaces the pipeline's filter)."""
        return self.pipeline.estimator

    @estimator.setter
    def estimator(self, value: RangeEstimator) -> None:
        self.pipeline.estimator = value

    # -- read-only counters (what an in-process runner and the tests read) -----------------
    @property
    def received(self) -> int:
        """Returns received since start (``sonar/range``), those ignored while not active
        included."""
        return int(self.pipeline.counts['received']) + self.ignored

    @property
    def processed(self) -> int:
        """Returns past the screening (in order, not flooding) that the filter stepped on."""
        return int(self.pipeline.counts['processed'])

    @property
    def published(self) -> int:
        """Estimates published on ``range_estimate``."""
        return int(self.pipeline.counts['published'])

    @property
    def identical_run(self) -> int:
        """Bit-identical finite ranges in a row among the returns past the screening (the
        frozen-sonar check)."""
        return int(self.pipeline.identical_run)

    @property
    def screened(self) -> dict[str, int]:
        """Returns dropped before the filter, by reason
        (``estimator_pipeline.SCREENED_NAMES``: foreign, out_of_order, flood)."""
        return {k: int(self.pipeline.counts[k]) for k in SCREENED_NAMES}

    @property
    def faults(self) -> dict[str, int]:
        """Returns the signal-quality and multipath rules acted on
        (``range_estimator.FAULT_COUNT_NAMES``: ``low_quality``, returns dropped above
        ``max_return_variance``; ``multipath_suspected``, re-acquires refused); 0 while those
        rules are off."""
        counts = self.pipeline.estimator.fault_counts
        return {k: int(counts[k]) for k in FAULT_COUNT_NAMES}

    @property
    def return_counts(self) -> dict[str, int]:
        """The counts of the returns taken in, from the statuses published on
        ``range_estimator/return_status`` (``return_counts.COUNT_NAMES``)."""
        return self.tally.counts()

    # -- lifecycle -----------------------------------------------------------------------
    def _transition_log(self, text: str) -> None:
        if not self._quiet_transitions:
            self.get_logger().info(text)

    def reset_filter(self) -> None:
        """Forget the filter state, the screening history and every count (cleanup)."""
        self.pipeline = EstimatorPipeline(self.estimator.params, self.pipeline.screening)
        self.last_receive_ns = None
        self.ignored = 0
        self.tally = ReturnTally()
        self._screened_reported = {}
        self.changes.reset()

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """unconfigured -> inactive."""
        self._transition_log('configured (inactive)')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """inactive -> active: returns are filtered and estimates published again."""
        ret = super().on_activate(state)
        self.active = True
        self._transition_log('activated')
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """active -> inactive: returns ignored, nothing published, the filter held."""
        self.active = False
        self._transition_log('deactivated: returns ignored, filter held')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """inactive -> unconfigured: the filter is reset."""
        self.reset_filter()
        self._transition_log('cleaned up: filter reset (unconfigured)')
        return super().on_cleanup(state)

    def destroy_node(self) -> None:
        """Destroy the node and its lifecycle state machine (rclpy leaves the latter)."""
        super().destroy_node()
        destroy_state_machine(self)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Any state -> finalized."""
        self.active = False
        self._transition_log('finalized')
        return super().on_shutdown(state)

    # -- parameters and messages ---------------------------------------------------------
    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        new = estimator_params(changes, self.estimator.params)
        screen = {k: changes[k] for k in SCREENING_FIELDS if k in changes}
        screening = (self.pipeline.screening.replace(**screen) if screen
                     else self.pipeline.screening)
        if 'stale_timeout_s' in changes:
            self.stale_timeout_s = float(changes['stale_timeout_s'])
        for cause, name in PARAMETER.items():
            if name in changes:      # a new value is judged afresh, and explained if wrong
                self.explainer.forget(cause)
                self._explained.discard(cause)
        self.estimator.params = new
        self.pipeline.screening = screening

    def _on_range(self, msg: Range) -> None:
        if not self.active:
            self.ignored += 1
            return
        self.last_receive_ns = self._now_ns()
        screening = self.pipeline.screening
        self._explain(self.explainer.observe_identity(
            msg.header.frame_id, msg.radiation_type, screening.expected_frame_id,
            screening.expected_radiation_type, self.frame_prefix))
        pipe = self.pipeline
        last_accepted_ns, confirming = pipe.last_accepted_ns, bool(pipe.confirming)
        rejects = int(pipe.estimator.consecutive_rejects)
        suspected = float(pipe.estimator.mp_suspect_t) >= 0.0
        step = pipe.step(SonarReturn(
            stamp_to_ns(msg.header.stamp), msg.range, msg.min_range, msg.max_range,
            msg.header.frame_id, msg.radiation_type, msg.variance), now_ns=self.last_receive_ns)
        if not math.isnan(step.interval_s):
            self._explain(self.explainer.observe_interval(float(step.interval_s),
                                                          screening.max_rate_hz))
        if step.status in (INITIALIZED, REACQUIRED):
            self._log_fresh(int(step.status), pipe.last_accepted_ns - last_accepted_ns
                            if pipe.estimator.counts['initialized'] > 1 else None,
                            rejects + 1, suspected)
            if bool(pipe.confirming):    # that line says the estimate is withheld
                self.changes.update('withheld', True)
        if step.publish and confirming:       # this return confirmed the fresh filter
            self.changes.update('withheld', False)
            self.get_logger().info(f'estimate confirmed by {screening.confirm_count} returns: '
                                   'published' + (' again' if self.tally.published else ''))
        if step.publish:
            self.estimate_pub.publish(self._odometry(msg.header.stamp))
        self.tally.add(step.status, step.publish)
        status_msg = self._status_msg
        status_msg.header.stamp = msg.header.stamp
        status_msg.position = [float(step.status), float(bool(step.publish)), float(step.nis)]
        self.status_pub.publish(status_msg)

    def _explain(self, begun: list[str]) -> None:
        """WARN each screening cause that just began; INFO each explained one that ended."""
        if not begun and not self._explained and not self.explainer.active:
            return      # nothing began, was explained or is active (every return, normally)
        for sentence in begun:
            self.get_logger().warning(sentence)
        for cause in self._explained - set(self.explainer.active):
            self.get_logger().info(f'sonar returns no longer dropped by {PARAMETER[cause]}')
        self._explained = set(self.explainer.active)

    def _odometry(self, stamp: Any) -> Odometry:
        # the filter's state at the return's stamp, predicted to the arrival when late
        x, P, stamp_ns = self.pipeline.estimate(self.last_receive_ns)
        odom = self._odom_msg
        if stamp_ns == self.pipeline.last_stamp_ns:
            odom.header.stamp = stamp
        else:                       # a Time of its own (``stamp`` may be the sender's object)
            sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
            odom.header.stamp = type(stamp)(sec=sec, nanosec=nanosec)
        odom.pose.pose.position.x = -float(x[0])
        odom.twist.twist.linear.x = -float(x[1])
        odom.pose.covariance[0] = float(P[0, 0])
        odom.twist.covariance[0] = float(P[1, 1])
        return odom

    def diagnostic_status(self) -> DiagnosticStatus:
        """The estimator's current health as a DiagnosticStatus."""
        now = self.get_clock().now().nanoseconds
        age = None if self.last_receive_ns is None else (now - self.last_receive_ns) * 1e-9
        screened = self.screened
        level, message, values = diagnostic_report(
            self.pipeline, age_s=age, stale_timeout_s=self.stale_timeout_s,
            explanations=dict(self.explainer.active),
            dropped_since={k: n - self._screened_reported.get(k, 0)
                           for k, n in screened.items()})
        status = DiagnosticStatus(name=diagnostic_name(self.get_namespace(), 'range_estimator'),
                                  hardware_id='sonar', level=_LEVELS[level], message=message)
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return status

    def publish_diagnostics(self) -> None:
        """Publish /diagnostics now."""
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.diagnostic_status()]
        if self.active:
            self._log_changes(msg.status[0])
        self._screened_reported = self.screened
        add_clock_diagnostics(self, msg.status[0])
        self.diag_pub.publish(msg)

    def _log_fresh(self, status: int, gap_ns: int | None, run: int = 0,
                   suspected: bool = False) -> None:
        r = float(self.estimator.range)
        withheld = (f'; estimate withheld until {self.pipeline.screening.confirm_count} '
                    'returns confirm it' if self.pipeline.screening.confirm_count > 1 else '')
        if status == INITIALIZED and gap_ns is None:
            self.get_logger().info(f'filter initialised on range {r:.3f} m{withheld}')
        elif status == INITIALIZED:
            self.get_logger().warn(
                f'filter re-initialised on range {r:.3f} m: no accepted return for '
                f'{gap_ns * 1e-9:.2f} s (coast_timeout_s '
                f'{self.pipeline.screening.coast_timeout_s:g}), its rate was stale{withheld}')
        else:
            held = (f' (multipath suspected for multipath_hold_s '
                    f'{self.estimator.params.multipath_hold_s:g} s: taken as a real change)'
                    if suspected else '')
            self.get_logger().warn(
                f're-acquired on range {r:.3f} m after {run} consecutive returns outside the '
                f'gate{held}{withheld}')

    def _log_changes(self, status: DiagnosticStatus) -> None:
        # Conditions evaluated at the diagnostics rate, each logged when it changes.
        log = self.get_logger()
        flood = self.screened['flood'] - self._screened_reported.get('flood', 0)
        conditions = (
            ('stale', status.level == DiagnosticStatus.STALE,
             f'STALE: {status.message}', 'sonar returns again'),
            # withheld: no estimate (ERROR), or a fresh filter not yet confirmed
            ('withheld', status.level == DiagnosticStatus.ERROR or bool(self.pipeline.confirming),
             status.message, 'estimate published again'),
            ('frozen', self.pipeline.frozen,
             f'sonar frozen: {self.identical_run} identical returns in a row',
             'sonar no longer frozen'),
            ('flood', flood > 0,
             f'flood: {flood} returns closer than 1/max_rate_hz = '
             f'{1.0 / self.pipeline.screening.max_rate_hz:.4g} s '
             'dropped', 'flood over'),
        )
        for name, active, entered, left in conditions:
            if name == 'withheld' and self.changes.active('stale'):
                continue    # STALE outranks it on /diagnostics; decided again after STALE
            change = self.changes.update(name, active)
            if change == ENTERED:
                log.warn(entered)
            elif change is not None:
                log.info(left)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run auv_sonar_servo range_estimator``."""
    return run_node(RangeEstimatorNode, 'range_estimator', args, description=__doc__,
                    params=PARAMS, bound_exit=True)


if __name__ == '__main__':
    sys.exit(main())
