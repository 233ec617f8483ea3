"""``sliding_mode_controller`` node: the sliding-mode law as a thin adapter over its core.

Subscribes ``/range_estimate`` (nav_msgs/Odometry, target frame) and ``/setpoint``
(geometry_msgs/PointStamped, x = commanded position in the target frame, m). At
``control_rate_hz`` publishes the command, stamped with the estimate it used: with
``command_interface`` ``propeller_speed`` (default) ``/thruster/command`` (sensor_msgs/JointState,
joint ``propeller``, velocity in rad/s), with ``wrench`` ``/thruster/wrench``
(geometry_msgs/WrenchStamped, ``force.x`` = the surge force ``mass_hat beta_hat n|n|`` in N, frame
``base_link``) for a thruster-allocation stack; and ``/controller/state``
(sensor_msgs/JointState whose names are the surface terms and whose positions are their
values: sigma, lambda1_x_err, lambda2_z, z, switching, x_err, xdot_err, n_unlimited, and
setpoint, the setpoint in use [m], so a bag records every change of it), while
the disturbance observer runs ``/disturbance_estimate`` (geometry_msgs/AccelWithCovarianceStamped,
linear.x = lumped disturbance acceleration [m/s^2], covariance[0] its variance), while
the thruster lag is estimated online ``/controller/lag_estimate`` (sensor_msgs/JointState,
positions named ``tau_estimate`` [s] and ``tau_log_spread``, the weighted standard deviation
of ln tau over the observer bank), and at ``diagnostics_rate_hz`` ``/diagnostics`` (with
``thruster_tau_estimate_s``, ``thruster_tau_log_spread`` and ``thruster_tau_log_uncertainty``
(:func:`~auv_sonar_servo.lag_estimator.tau_log_uncertainty`) while the lag is estimated).

Stand-off: a setpoint outside ``[-max_standoff, -min_standoff]`` (m, target frame) or a
``/setpoint`` whose ``header.frame_id`` is neither empty nor ``target_frame`` is refused and
the previous setpoint kept: ``ros2 param set`` gets the reason; on ``/setpoint`` the first
refusal of a burst is one WARN, and ``/diagnostics`` counts them (``setpoints_refused``). An
accepted ``/setpoint`` sets the ``setpoint`` parameter (one parameter event when the value
changes), so ``ros2 param get`` shows the setpoint in use and a later ``ros2 param set``
still applies; ``/diagnostics`` shows it (``setpoint_m``) and where it came from
(``setpoint_source``: ``parameter`` or ``topic``).

Failsafe: when the newest estimate is older than ``estimate_timeout_s`` or not finite the
node commands zero propeller speed, freezes the integrator and reports ERROR; it resumes from
the held integrator, without a jump, when fresh estimates return. With ``latency_horizon_s``
> 0 (a sonar with latency) the estimate is carried from its stamp to now through the commands
sent since (:mod:`auv_sonar_servo.latency_predictor`) and may be that much older.

Lifecycle (managed node): with ``autostart`` (default) the node is active at once. Inactive
(``ros2 lifecycle set /sliding_mode_controller deactivate``) it sends one zero command, then
nothing, and holds its integrator; on activation it resumes from the held integrator as after
a failsafe. Cleanup zeroes the integrator and forgets the estimate. Logged once per change:
failsafe entered / left, saturation entered / left, setpoint changed, each transition.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelWithCovarianceStamped, PointStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from auv_msgs_util.node_clock import add_clock_diagnostics
from auv_msgs_util.node_lifecycle import AUTOSTART, destroy_state_machine, start, time_source
from auv_msgs_util.node_main import run_node
from auv_msgs_util.namespaces import diagnostic_name, prefixed_frame, resolve_frame_prefix
from auv_msgs_util.ros_params import (FRAME_PREFIX, ParamSpec, declare_parameters,
                                      clock_ns_function, install_parameter_handlers,
                                      stamp_to_ns)
from auv_msgs_util.state_changes import StateChanges
from auv_sonar_servo.command_interface import (COMMAND_INTERFACES, COMMAND_TOPICS,
                                               PROPELLER_SPEED, WRENCH, surge_force)
from auv_sonar_servo.controller_pipeline import (ESTIMATE_TIMEOUT_S, NO_ESTIMATE_NS,
                                                 ControllerPipeline,
                                                 failsafe_reason)
from auv_sonar_servo.lag_estimator import ESTIMATE_NAMES
from auv_sonar_servo.return_counts import RETURN_STATUS_TOPIC, WithheldRun, withheld_why
from auv_sonar_servo.sliding_mode import (BOUNDARY_LAYERS, SlidingModeController,
                                          SlidingModeParams)
from auv_sonar_servo.standoff import TARGET_FRAME, check_setpoint, check_setpoint_frame

_C = SlidingModeParams()
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('lambda1', float(_C.lambda1), 'Surface gain on position error lambda1 [1/s], > 0',
              1e-6, 1e3),
    ParamSpec('lambda2', float(_C.lambda2), 'Surface gain on the error integral lambda2 '
              '[1/s^2], >= 0; 0 disables integral action', 0.0, 1e3),
    ParamSpec('eta', float(_C.eta), 'Reaching-law switching strength eta [m/s^2], >= 0',
              0.0, 1e3),
    ParamSpec('phi', float(_C.phi), 'Boundary-layer width phi [m/s], > 0', 1e-6, 1e3),
    ParamSpec('boundary_layer', _C.boundary_layer, 'Switching smoothing: sat or tanh',
              choices=BOUNDARY_LAYERS),
    ParamSpec('z_limit', float(_C.z_limit), 'Anti-windup clamp of the error integral [m s], > 0',
              1e-6, 1e6),
    ParamSpec('alpha_hat', float(_C.alpha_hat), 'Estimated drag coefficient [1/m], > 0',
              1e-4, 10.0),
    ParamSpec('beta_hat', float(_C.beta_hat), 'Estimated thrust coefficient '
              '[m/(s^2 (rad/s)^2)], > 0', 1e-9, 1e-2),
    ParamSpec('current_hat', float(_C.current_hat), 'Estimated ocean current [m/s]',
              -10.0, 10.0),
    ParamSpec('max_propeller_speed', float(_C.max_propeller_speed), 'Command limit [rad/s]; '
              'the integrator freezes while saturated', 1e-3, 2000.0),
    ParamSpec('setpoint', float(-2.0), 'Commanded position in the target frame [m] (negative '
              '= stand-off in front of the target), within [-max_standoff, -min_standoff]; '
              '/setpoint overrides it', -1e4, 1e4),
    ParamSpec('min_standoff', float(_C.min_standoff), 'Closest allowed stand-off [m], > 0 '
              '(default: sonar minimum range 0.1 m + 0.9 m margin)', 1e-3, 1e4),
    ParamSpec('max_standoff', float(_C.max_standoff), 'Farthest allowed stand-off [m], > '
              'min_standoff (default: sonar maximum range 50 m - 5 m margin)', 1e-3, 1e4),
    ParamSpec('setpoint_rate_limit', float(_C.setpoint_rate_limit), 'Largest commanded speed '
              'toward a new setpoint [m/s]; 0 = step (the paper)', 0.0, 100.0),
    ParamSpec('thruster_tau_hat', float(_C.thruster_tau_hat), 'Estimated thruster lag [s]; '
              'above thrust_rolloff it is compensated; 0 = off (the paper)', 0.0, 60.0),
    ParamSpec('thrust_rolloff', float(_C.thrust_rolloff), 'Time constant with which the '
              'compensated thrust follows the law [s], > 0', 1e-3, 60.0),
    ParamSpec('thruster_tau_adaptive', _C.thruster_tau_adaptive, 'Estimate the thruster lag '
              'online (a bank of observers with lags 1/8 .. 5.7x thruster_tau_hat); the '
              'compensation follows the estimate (published on /controller/lag_estimate and '
              '/diagnostics); false = tau_hat fixed'),
    ParamSpec('disturbance_observer', _C.disturbance_observer, 'Cancel the observed lumped '
              'disturbance acceleration in the law (published on /disturbance_estimate); '
              'false = the paper'),
    ParamSpec('observer_state', _C.observer_state, 'Low-chatter control: the law uses the '
              "observer's position and speed; false = the paper"),
    ParamSpec('observer_process_noise', float(_C.observer_process_noise), 'Disturbance random '
              'walk spectral density of the observer [m^2/s^5], > 0', 1e-12, 1e6),
    ParamSpec('observer_measurement_noise', float(_C.observer_measurement_noise), 'Variance '
              'of the position estimate seen by the observer [m^2], > 0', 1e-12, 1e6),
    ParamSpec('target_frame', TARGET_FRAME, 'frame_id a /setpoint may carry besides empty '
              '(the estimator\'s frame_id)', read_only=True),
    ParamSpec('command_interface', PROPELLER_SPEED, 'What the command is: propeller_speed '
              '(sensor_msgs/JointState on thruster/command, rad/s) or wrench (the surge force '
              'mass_hat beta_hat n|n| as geometry_msgs/WrenchStamped on thruster/wrench, N, for '
              'a thruster-allocation stack)', choices=COMMAND_INTERFACES, read_only=True),
    ParamSpec('mass_hat', 215.0, 'Estimated vehicle mass incl. added mass [kg], > 0: turns '
              'the law\'s thrust per unit mass into the surge force of command_interface '
              'wrench (the plant\'s mass; unused with propeller_speed)', 1.0, 1e6),
    ParamSpec('control_rate_hz', 20.0, 'Control loop rate [Hz]', 0.1, 2000.0, read_only=True),
    ParamSpec('trigger', 'timer', 'timer: command at control_rate_hz from the newest estimate; '
              'estimate: command as soon as each estimate arrives (lowest latency), the timer '
              'then only watches for stale estimates', choices=('timer', 'estimate'),
              read_only=True),
    ParamSpec('estimate_timeout_s', ESTIMATE_TIMEOUT_S,
              'Estimate older than this triggers the failsafe [s]', 1e-3, 3600.0),
    ParamSpec('latency_horizon_s', 0.0, 'Sonar-latency predictor: the estimate is carried '
              'from its stamp to now through the commands sent since, up to this age beyond '
              'estimate_timeout_s [s]; 0 = off', 0.0, 60.0),
    ParamSpec('diagnostics_rate_hz', 2.0, 'Rate of /diagnostics [Hz]', 0.01, 100.0,
              read_only=True),
    AUTOSTART,
    FRAME_PREFIX,
)
LAW_FIELDS = ('lambda1', 'lambda2', 'eta', 'phi', 'boundary_layer', 'z_limit', 'alpha_hat',
              'beta_hat', 'current_hat', 'max_propeller_speed', 'min_standoff', 'max_standoff',
              'setpoint_rate_limit', 'thruster_tau_hat', 'thrust_rolloff', 'thruster_tau_adaptive',
              'disturbance_observer',
              'observer_state', 'observer_process_noise', 'observer_measurement_noise',
              'latency_horizon_s')
STATE_NAMES = ('sigma', 'lambda1_x_err', 'lambda2_z', 'z', 'switching', 'x_err', 'xdot_err',
               'n_unlimited', 'setpoint')

_RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: ``setpoint_source`` on /diagnostics: the setpoint in use was set as a parameter, or came
#: on the ``/setpoint`` topic (which also set the parameter).
SOURCE_PARAMETER = 'parameter'
SOURCE_TOPIC = 'topic'


class SlidingModeControllerNode(LifecycleNode):
    """Sliding-mode position controller node (see module docstring)."""

    def __init__(self, node_name: str = 'sliding_mode_controller', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = declare_parameters(self, PARAMS)
        self.pipeline = ControllerPipeline(SlidingModeParams(**{k: v[k] for k in LAW_FIELDS}),
                                           1.0 / v['control_rate_hz'], v['estimate_timeout_s'])
        p = self.controller.params
        self._setpoint = check_setpoint(v['setpoint'], p.min_standoff, p.max_standoff)
        self.setpoint_source = SOURCE_PARAMETER     # where self.setpoint came from
        self._setting_from_topic = False    # True while _on_setpoint sets the parameter
        self.frame_prefix = resolve_frame_prefix(v['frame_prefix'], self.get_namespace())
        self.target_frame = prefixed_frame(self.frame_prefix, v['target_frame'])
        self.setpoints_refused = 0          # /setpoint messages refused since start
        self.refusal_burst = 0              # ... since the last accepted setpoint
        self.last_refusal: str | None = None
        self.trigger = v['trigger']
        self.command_interface = v['command_interface']
        self._wrench = self.command_interface == WRENCH
        self.mass_hat = float(v['mass_hat'])
        self.period = self.pipeline.period_s
        self._period_ns = int(round(self.period * 1e9))
        self.estimate: tuple[int, float, float] | None = None   # stamp ns, x, xdot
        self.estimates_received = 0
        self.failsafe_reason: str | None = 'no estimate yet'
        self._failsafe_cycles = 0
        self.cycles = 0
        self._last_cycle_ns: int | None = None   # time of the newest control cycle
        self._diagnostics_due = False            # held for the cycle of this tick
        self.last_output = None
        self.active = False             # lifecycle state active: commands are computed
        self.changes = StateChanges()   # what has been logged: failsafe, saturated, setpoint
        self.changes.value_changed('setpoint', self.setpoint)
        self._quiet_transitions = bool(v['autostart'])
        install_parameter_handlers(self, PARAMS, self._apply_parameters)
        self._now_ns = clock_ns_function(self.get_clock())     # once per cycle
        self._command_msg: Any = JointState(name=['propeller'])    # refilled every cycle
        if self._wrench:
            self._command_msg = WrenchStamped()
            self._command_msg.header.frame_id = prefixed_frame(self.frame_prefix, 'base_link')
        self._state_msg = JointState(name=list(STATE_NAMES))
        self._lag_msg = JointState(name=list(ESTIMATE_NAMES))
        self.command_pub = self.create_lifecycle_publisher(
            WrenchStamped if self._wrench else JointState,
            COMMAND_TOPICS[self.command_interface], _RELIABLE)
        self.state_pub = self.create_lifecycle_publisher(JointState, 'controller/state',
                                                         _RELIABLE)
        self.diag_pub = self.create_lifecycle_publisher(DiagnosticArray, '/diagnostics',
                                                        _RELIABLE)
        est_sub = self.create_subscription(Odometry, 'range_estimate', self._on_estimate,
                                           _RELIABLE)
        sp_sub = self.create_subscription(PointStamped, 'setpoint', self._on_setpoint,
                                          _RELIABLE)
        # the estimator's per-return statuses: why no estimate comes, in the failsafe reason
        self.withheld = WithheldRun()
        self.create_subscription(JointState, RETURN_STATUS_TOPIC, self._on_return_status,
                                 _RELIABLE)
        self._setpoint_topic = sp_sub.topic_name
        self.disturbance_pub = self.create_lifecycle_publisher(
            AccelWithCovarianceStamped, 'disturbance_estimate', _RELIABLE)
        self.lag_pub = self.create_lifecycle_publisher(JointState, 'controller/lag_estimate',
                                                       _RELIABLE)
        self.create_timer(self.period, self._on_timer)
        self.create_timer(1.0 / v['diagnostics_rate_hz'], self._on_diagnostics_timer)
        p = self.controller.params
        self.get_logger().info(
            f'lambda1 {float(p.lambda1):g} 1/s, lambda2 {float(p.lambda2):g} 1/s^2, eta '
            f'{float(p.eta):g} m/s^2, phi {float(p.phi):g} m/s, setpoint {self.setpoint:g} m, '
            f'limit {float(p.max_propeller_speed):g} rad/s; {est_sub.topic_name} + '
            f'{sp_sub.topic_name} -> {self.command_pub.topic_name} at '
            f'{v["control_rate_hz"]:g} Hz (trigger {self.trigger}), estimate timeout '
            f'{self.estimate_timeout_s:g} s; {time_source(self)}; '
            + ('autostart: active' if v['autostart'] else 'unconfigured, waiting for '
               f'{self.get_fully_qualified_name()}/change_state'))
        start(self, v['autostart'])
        self._quiet_transitions = False

    # -- lifecycle -----------------------------------------------------------------------
    def _transition_log(self, text: str) -> None:
        if not self._quiet_transitions:
            self.get_logger().info(text)

    def _publish_zero(self) -> None:
        command = self._command_msg
        command.header.stamp = self.get_clock().now().to_msg()
        self._fill_command(0.0)
        self.command_pub.publish(command)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """unconfigured -> inactive."""
        self._transition_log('configured (inactive)')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """inactive -> active: commands resume from the held integrator."""
        ret = super().on_activate(state)     # enables the lifecycle publishers
        self.active = True
        self.pipeline.last_control_ns = None  # first dt is one period, as after a failsafe
        self._transition_log(f'activated: resuming from integrator z = '
                             f'{float(self.controller.z):.4g} m s')
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """active -> inactive: one zero command, then nothing; the integrator is held."""
        self._publish_zero()
        self.active = False
        self._transition_log(f'deactivated: sent zero speed, integrator held at z = '
                             f'{float(self.controller.z):.4g} m s')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """inactive -> unconfigured: integrator zeroed, estimate and logged states forgotten."""
        self.controller.reset()
        self.estimate = None
        self.failsafe_reason = 'no estimate yet'
        self.last_output = None
        self.pipeline.last_control_ns = None
        self.changes.reset()
        self.changes.value_changed('setpoint', self.setpoint)
        self._transition_log('cleaned up: integrator zeroed (unconfigured)')
        return super().on_cleanup(state)

    def destroy_node(self) -> None:
        """Destroy the node and its lifecycle state machine (rclpy leaves the latter)."""
        super().destroy_node()
        destroy_state_machine(self)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Any state -> finalized: a last zero command if it was active."""
        if self.active:
            self._publish_zero()
            self.active = False
        self._transition_log('finalized')
        return super().on_shutdown(state)

    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        law = {k: changes[k] for k in LAW_FIELDS if k in changes}
        new = self.controller.params.replace(**law) if law else self.controller.params
        if 'setpoint' in changes or 'min_standoff' in law or 'max_standoff' in law:
            setpoint = check_setpoint(changes.get('setpoint', self.setpoint), new.min_standoff,
                                      new.max_standoff, 'setpoint' if 'setpoint' in changes
                                      else 'setpoint (in use)')
            if 'setpoint' in changes:
                self._accept_setpoint(setpoint, SOURCE_TOPIC if self._setting_from_topic
                                      else SOURCE_PARAMETER)
        if 'estimate_timeout_s' in changes:
            self.pipeline.estimate_timeout_s = float(changes['estimate_timeout_s'])
        if 'mass_hat' in changes:
            self.mass_hat = float(changes['mass_hat'])
        self.controller.params = new

    def _fill_command(self, n: float) -> None:
        """Put propeller speed ``n`` [rad/s] into the command message of the interface."""
        if self._wrench:
            self._command_msg.wrench.force.x = surge_force(
                n, float(self.controller.params.beta_hat), self.mass_hat)
        else:
            self._command_msg.velocity = [n]

    def _on_estimate(self, msg: Odometry) -> None:
        self.estimate = (stamp_to_ns(msg.header.stamp), float(msg.pose.pose.position.x),
                         float(msg.twist.twist.linear.x))
        self.estimates_received += 1
        if self.trigger == 'estimate' and self.active:
            self.control_step()

    def _on_timer(self) -> None:
        if self.active:
            if self.trigger == 'timer':
                self.control_step()
            elif self._failsafe_reason(self._now_ns()) is not None:
                self.control_step()     # publishes the failsafe zero command
        if self._diagnostics_due:
            self._diagnostics_due = False
            self.publish_diagnostics()

    def _on_diagnostics_timer(self) -> None:
        # The diagnostics of a tick report the state after that tick's control cycle: when
        # both timers fall due together (on sim time, every diagnostics tick) the executor
        # runs them in either order, so if the cycle has not run yet the report waits for
        # it (_on_timer publishes it). On wall time a cycle is due only if it is late.
        last = self._last_cycle_ns
        if (self.active and self.trigger == 'timer' and last is not None
                and self._now_ns() - last >= self._period_ns - 1_000):
            self._diagnostics_due = True
            return
        self.publish_diagnostics()

    estimate_timeout_s = property(lambda self: self.pipeline.estimate_timeout_s)

    @property
    def setpoint(self) -> float:
        """The setpoint in use [m, target frame] (the ``setpoint`` parameter or the last
        accepted ``/setpoint``; ``setpoint_source`` says which)."""
        return self._setpoint

    @property
    def failsafe_cycles(self) -> int:
        """Control cycles since start that sent the failsafe zero command."""
        return self._failsafe_cycles

    @property
    def controller(self) -> SlidingModeController:
        """The pipeline's sliding-mode law (assignable: replaces the pipeline's law)."""
        return self.pipeline.controller

    @controller.setter
    def controller(self, value: SlidingModeController) -> None:
        self.pipeline.controller = value

    def _on_return_status(self, msg: JointState) -> None:
        if len(msg.position) >= 2:
            self.withheld.add(msg.position[0], msg.position[1], self._now_ns())

    def _failsafe_reason(self, now_ns: int) -> str | None:
        stamp_ns, x, xdot = self.estimate or (None, math.nan, math.nan)
        timeout = self.pipeline.estimate_age_limit_s
        reason = failsafe_reason(now_ns, stamp_ns, x, xdot, timeout)
        why = withheld_why(self.withheld, now_ns, timeout) if reason is not None else ''
        return reason if not why else f'{reason}; {why}'

    def _on_setpoint(self, msg: PointStamped) -> None:
        p = self.controller.params
        try:
            check_setpoint_frame(msg.header.frame_id, self.target_frame)
            x = check_setpoint(msg.point.x, p.min_standoff, p.max_standoff, '/setpoint x')
        except ValueError as exc:
            self.setpoints_refused += 1
            self.refusal_burst += 1
            self.last_refusal = str(exc)
            if self.refusal_burst == 1:     # one WARN per burst of refusals
                self.get_logger().warn(f'refused {exc}; keeping setpoint {self.setpoint:g} m '
                                       '(further refusals are counted on /diagnostics)')
            return
        if x == self.setpoint:              # the parameter holds it already: no event
            self._accept_setpoint(x, SOURCE_TOPIC)
            return
        # through the parameter, so that `ros2 param get` shows the setpoint in use; the set
        # runs _apply_parameters (the same stand-off rule) and publishes one parameter event
        self._setting_from_topic = True
        try:
            result = self.set_parameters([Parameter('setpoint', Parameter.Type.DOUBLE, x)])[0]
        finally:
            self._setting_from_topic = False
        if not result.successful:           # not expected: the rule above is the same one
            self.get_logger().warn(f'/setpoint x = {x:g} not applied: {result.reason}')

    def _accept_setpoint(self, x: float, source: str) -> None:
        if self.refusal_burst:
            self.get_logger().info(f'setpoint {x:g} m accepted after {self.refusal_burst} '
                                   'refused /setpoint messages')
        self.refusal_burst = 0
        self._setpoint = x
        self.setpoint_source = source

    def control_step(self) -> None:
        """One control cycle: command from the newest estimate, or failsafe zero."""
        now_ns = self._now_ns()
        self.cycles += 1
        self._last_cycle_ns = now_ns
        stamp_ns, x, xdot = self.estimate or (NO_ESTIMATE_NS, math.nan, math.nan)
        step = self.pipeline.step(now_ns, stamp_ns, x, xdot, self.setpoint)
        command = self._command_msg
        changes = self.changes
        out = step.output
        reason = None if out is not None else self._failsafe_reason(now_ns)
        if changes.update('failsafe', reason is not None) is not None:
            self._log_failsafe(reason)
        if out is None:
            self.failsafe_reason = reason
            self._failsafe_cycles += 1
            command.header.stamp = self.get_clock().now().to_msg()
            self._fill_command(0.0)
            self.command_pub.publish(command)
            return
        self.failsafe_reason = None
        setpoint_change = changes.value_changed('setpoint', self.setpoint)
        if setpoint_change is not None:
            self._log_setpoint(*setpoint_change)
        self.last_output = out
        if changes.update('saturated', out.saturated) is not None:
            self._log_saturation(out)
        command.header.stamp.sec = stamp_ns // 1_000_000_000
        command.header.stamp.nanosec = stamp_ns % 1_000_000_000
        self._fill_command(float(out.n))
        self.command_pub.publish(command)
        state = self._state_msg
        state.header.stamp.sec = command.header.stamp.sec
        state.header.stamp.nanosec = command.header.stamp.nanosec
        state.position = [float(out.sigma), float(out.lambda1_x_err), float(out.lambda2_z),
                          float(out.z), float(out.switching), float(out.x_err),
                          float(out.xdot_err), float(out.n_unlimited), float(self.setpoint)]
        self.state_pub.publish(state)
        if self.controller.params.observer_on and math.isfinite(self.controller.d_hat):
            accel = AccelWithCovarianceStamped()
            accel.header.stamp = state.header.stamp
            accel.header.frame_id = self.target_frame
            accel.accel.accel.linear.x = float(self.controller.d_hat)
            accel.accel.covariance[0] = float(self.controller.d_hat_variance)
            self.disturbance_pub.publish(accel)
        if self.controller.params.lag_adaptive:
            lag = self._lag_msg
            lag.header.stamp = state.header.stamp
            lag.position = [float(v) for v in self.controller.tau_online]
            self.lag_pub.publish(lag)

    def _log_failsafe(self, reason: str | None) -> None:
        z = float(self.controller.z)
        if reason is not None:
            self.get_logger().warn(f'failsafe entered: {reason}; commanding zero speed, '
                                   f'integrator held at z = {z:.4g} m s')
        else:
            self.get_logger().info(f'failsafe left: fresh estimate, resuming from z = '
                                   f'{z:.4g} m s')

    def _log_saturation(self, out: Any) -> None:
        if self.changes.active('saturated'):
            self.get_logger().warn(f'saturation entered: command {float(out.n_unlimited):.1f} '
                                   f'rad/s clipped to {float(out.n):.1f}; integrator frozen')
        else:
            self.get_logger().info('saturation left: integrator running')

    def _log_setpoint(self, old: float, new: float) -> None:
        origin = (self._setpoint_topic if self.setpoint_source == SOURCE_TOPIC
                  else 'the setpoint parameter')
        self.get_logger().info(f'setpoint changed: {old:g} -> {new:g} m (from {origin})')

    def diagnostic_status(self) -> DiagnosticStatus:
        """The controller's current health as a DiagnosticStatus."""
        status = DiagnosticStatus(name=diagnostic_name(self.get_namespace(),
                                                  'sliding_mode_controller'),
                                  hardware_id='thruster')
        out = self.last_output
        if self.failsafe_reason is not None:
            status.level = DiagnosticStatus.ERROR
            status.message = f'failsafe: {self.failsafe_reason}; commanding zero speed'
        elif self.refusal_burst:
            status.level = DiagnosticStatus.WARN
            status.message = (f'{self.refusal_burst} /setpoint refused, keeping '
                              f'{self.setpoint:g} m: {self.last_refusal}')
        elif out is not None and bool(out.saturated):
            status.level = DiagnosticStatus.WARN
            status.message = 'propeller command saturated; integrator frozen'
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'tracking'
        values = {'setpoint_m': self.setpoint, 'setpoint_source': self.setpoint_source,
                  'cycles': self.cycles,
                  'failsafe_cycles': self.failsafe_cycles,
                  'setpoints_refused': self.setpoints_refused,
                  'z': float(self.controller.z)}
        # what a plot of the run needs (auv-servo analyze): the boundary layer, the limit and
        # the thrust map of the law's model
        law = self.controller.params
        values.update(phi=float(law.phi), max_propeller_speed=float(law.max_propeller_speed),
                      beta_hat=float(law.beta_hat), mass_hat=self.mass_hat)
        if out is not None:
            values.update(sigma=float(out.sigma), x_err=float(out.x_err), n=float(out.n))
        if self.controller.params.lag_adaptive:     # absent while the lag is not estimated
            tau, spread = self.controller.tau_online
            values.update(thruster_tau_estimate_s=float(tau),
                          thruster_tau_log_spread=float(spread),
                          thruster_tau_log_uncertainty=float(
                              self.controller.tau_log_uncertainty))
        status.values = [KeyValue(key=k, value=f'{v:.6g}' if isinstance(v, float) else str(v))
                         for k, v in values.items()]
        return status

    def publish_diagnostics(self) -> None:
        """Publish /diagnostics now."""
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [add_clock_diagnostics(self, self.diagnostic_status())]
        self.diag_pub.publish(msg)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run auv_sonar_servo sliding_mode_controller``."""
    return run_node(SlidingModeControllerNode, 'sliding_mode_controller', args,
                    description=__doc__, params=PARAMS, bound_exit=True)


if __name__ == '__main__':
    sys.exit(main())
