"""``plant_sim`` node: the AUV surge dynamics and its sonar, as a thin adapter over the cores.

Publishes ``/sonar/range`` (sensor_msgs/Range), ``/truth/odom`` (nav_msgs/Odometry, ground
truth in ``odom``) and ``/thruster/thrust`` (geometry_msgs/WrenchStamped, actual lagged thrust
in N); subscribes ``/thruster/command`` (sensor_msgs/JointState, joint ``propeller``, rad/s)
and ``/thruster/wrench`` (geometry_msgs/WrenchStamped, ``force.x`` = surge force in N, the
controller's ``command_interface`` ``wrench``), whichever comes: a force becomes the propeller
speed of that bollard thrust at the plant's ``mass`` and ``beta``
(:func:`auv_plant_sim.plant.dynamics.propeller_speed_for_force`), then both are held alike.
At ``diagnostics_rate_hz`` of simulated time it publishes ``/diagnostics``: the thruster model
and the plant steps in its deadband and at its thrust rate limit (``docs/thruster_models.md``).
With sonar ``latency`` / ``latency_jitter`` each return is queued at acquisition and
published, stamped at acquisition, at the first step on or after its due time, in order
(:mod:`auv_plant_sim.plant.sonar_latency`).

Time: with ``publish_clock`` false the plant steps on a timer of its own clock (wall time, or
``/clock`` if ``use_sim_time``). With ``publish_clock`` true it owns simulated time: each step
advances by exactly one plant period and publishes ``/clock`` (so no other node's timer is
ever skipped; with ``clock_rate_hz`` every that many plant periods), paced at ``sim_speed``
times real time (0 = as fast as possible), or driven
step by step by an in-process runner through :meth:`PlantSimNode.advance`.
"""

from __future__ import annotations

import math
import sys
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, Range

from auv_msgs_util.namespaces import diagnostic_name, prefixed_frame, resolve_frame_prefix
from auv_msgs_util.errors import UserError
from auv_msgs_util.validation import require_divider
from auv_msgs_util.node_main import run_node
from auv_msgs_util.ros_params import (FRAME_PREFIX, ParamSpec, declare_parameters,
                                      install_parameter_handlers, stamp_to_ns)
from auv_msgs_util.node_lifecycle import time_source
from auv_msgs_util.state_changes import ENTERED, StateChanges
from auv_plant_sim.plant.dynamics import (SurgeParams, command_stale, held_command,
                                          initial_state, plant_step,
                                          propeller_speed_for_force, thrust_newtons,
                                          thrust_of_state)
from auv_plant_sim.plant import thruster
from auv_plant_sim.plant.sonar import (MULTIPATH_MODES, NOISE_MODELS, QUALITY_MODELS,
                                       SonarModel, SonarParams)
from auv_plant_sim.plant.sonar_latency import DeliveryQueue, has_latency

__all__ = ['PlantSimNode', 'PLANT_FIELDS', 'SONAR_FIELDS', 'WINDOW_FIELDS', 'PARAMS', 'main',
           'flatten_windows']

PLANT_FIELDS = ('alpha', 'beta', 'current', 'tau', 'max_propeller_speed', 'mass',
                'thruster_model', 'deadband', 'reverse_thrust_ratio', 'thrust_rate_limit',
                'thruster_reference_speed', 'bessa_viscous_fraction')
SONAR_FIELDS = ('target_position', 'noise_model', 'noise_amplitude', 'spike_probability',
                'spike_min', 'spike_max', 'dropout_probability', 'dropout_duration',
                'bad_value_probability', 'stamp_disorder_probability', 'min_range',
                'max_range', 'field_of_view', 'quality_model', 'variance_per_m',
                'low_quality_probability', 'low_quality_noise', 'multipath_mode',
                'multipath_range', 'latency', 'latency_jitter')
WINDOW_FIELDS = ('dropout_windows', 'frozen_windows', 'multipath_windows')

_P = SurgeParams()
_S = SonarParams()
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('plant_rate_hz', 100.0, 'Integration rate of the plant [Hz]', 1.0, 2000.0,
              read_only=True),
    ParamSpec('sonar_rate_hz', 20.0, 'Sonar ping rate [Hz]; must divide plant_rate_hz',
              0.1, 1000.0, read_only=True),
    ParamSpec('truth_rate_hz', 100.0, 'Rate of /truth/odom and /thruster/thrust [Hz]; must '
              'divide plant_rate_hz', 0.1, 2000.0, read_only=True),
    ParamSpec('publish_clock', False, 'Own simulated time: step by one plant period and '
              'publish /clock', read_only=True),
    ParamSpec('clock_rate_hz', 0.0, 'With publish_clock: rate of /clock [Hz], must divide '
              'plant_rate_hz; 0 = every plant step. The fastest timer of the graph (the '
              'control rate) is enough, and each /clock wakes every node on sim time',
              0.0, 2000.0, read_only=True),
    ParamSpec('sim_speed', 1.0, 'With publish_clock: simulated seconds per wall second '
              '(0 = as fast as possible)', 0.0, 10000.0, read_only=True),
    ParamSpec('initial_position', 0.0, 'Initial ground position x0 in odom [m]', -1e4, 1e4,
              read_only=True),
    ParamSpec('seed', 1, 'Seed of the sonar noise and fault generator', 0, 2**31 - 1,
              read_only=True),
    ParamSpec('command_timeout_s', 1.0, 'Propeller command older than this is dropped to '
              'zero speed [s]', 0.0, 3600.0),
    ParamSpec('alpha', float(_P.alpha), 'Quadratic drag coefficient alpha [1/m], > 0',
              1e-4, 10.0),
    ParamSpec('beta', float(_P.beta), 'Thrust coefficient beta [m/(s^2 (rad/s)^2)], > 0',
              1e-9, 1e-2),
    ParamSpec('current', float(_P.current), 'Ocean current along surge u_cx [m/s]',
              -10.0, 10.0),
    ParamSpec('tau', float(_P.tau), 'Thruster lag time constant [s], 0 = no lag', 0.0, 60.0),
    ParamSpec('max_propeller_speed', float(_P.max_propeller_speed),
              'Propeller speed limit [rad/s], > 0', 1e-3, 2000.0),
    ParamSpec('mass', float(_P.mass), 'Vehicle mass incl. added mass, for thrust in N [kg]',
              1.0, 1e6),
    ParamSpec('thruster_model', _P.thruster_model, 'Thruster dynamics (zero_order needs tau '
              '= 0, yoerger and bessa tau > 0)', choices=thruster.THRUSTER_MODELS,
              read_only=True),
    ParamSpec('deadband', float(_P.deadband), 'Propeller speed below which there is no '
              'thrust [rad/s]', 0.0, 2000.0),
    ParamSpec('reverse_thrust_ratio', float(_P.reverse_thrust_ratio), 'Reverse over forward '
              'thrust at the same propeller speed, > 0', 1e-3, 100.0),
    ParamSpec('thrust_rate_limit', float(_P.thrust_rate_limit), 'Largest rate of the thrust '
              'per unit mass [m/s^3]; 0 = none', 0.0, 1e6),
    ParamSpec('thruster_reference_speed', float(_P.thruster_reference_speed), 'Propeller '
              'speed at which the yoerger and bessa time constant is tau [rad/s]', 1e-3, 2000.0),
    ParamSpec('bessa_viscous_fraction', float(_P.bessa_viscous_fraction), 'Viscous share of '
              'the bessa motor damping at thruster_reference_speed', 0.0, 1.0),
    ParamSpec('diagnostics_rate_hz', 1.0, 'Rate of /diagnostics in simulated time [Hz]; must '
              'divide plant_rate_hz, 0 = none', 0.0, 2000.0, read_only=True),
    ParamSpec('target_position', _S.target_position, 'Sonar target position in odom [m]',
              -1e4, 1e4),
    ParamSpec('noise_model', _S.noise_model, 'Range noise model', choices=NOISE_MODELS),
    ParamSpec('noise_amplitude', _S.noise_amplitude, 'Uniform half-width or Gaussian std of '
              'range noise [m]', 0.0, 100.0),
    ParamSpec('spike_probability', _S.spike_probability, 'Probability a return is a spike',
              0.0, 1.0),
    ParamSpec('spike_min', _S.spike_min, 'Smallest spike offset [m]', -1e3, 1e3),
    ParamSpec('spike_max', _S.spike_max, 'Largest spike offset [m], >= spike_min', -1e3, 1e3),
    ParamSpec('dropout_probability', _S.dropout_probability, 'Probability per return that a '
              'dropout (no return, +inf) starts', 0.0, 1.0),
    ParamSpec('dropout_duration', _S.dropout_duration, 'Length of a random dropout [s]',
              0.0, 3600.0),
    ParamSpec('min_range', _S.min_range, 'Sonar minimum range [m]; closer reads -inf', 0.0,
              1000.0),
    ParamSpec('max_range', _S.max_range, 'Sonar maximum range [m]; farther reads +inf', 0.0,
              10000.0),
    ParamSpec('field_of_view', _S.field_of_view, 'Sonar beam width [rad]', 0.0, math.pi),
    ParamSpec('dropout_windows', [0.0, 0.0], 'Scheduled sonar dropouts as flattened '
              '[t_start, t_end, ...] pairs of sim time [s]; [0, 0] = none'),
    ParamSpec('frozen_windows', [0.0, 0.0], 'Intervals in which the sonar repeats its last '
              'return, flattened [t_start, t_end, ...] pairs [s]; [0, 0] = none'),
    ParamSpec('bad_value_probability', _S.bad_value_probability, 'Probability a return is '
              'replaced by NaN, +-inf, a negative or an out-of-range value', 0.0, 1.0),
    ParamSpec('stamp_disorder_probability', _S.stamp_disorder_probability,
              'Probability a sonar stamp is a duplicate of '
              'the previous one or one period behind it', 0.0, 1.0),
    ParamSpec('quality_model', _S.quality_model, "Per-return variance on /sonar/range: 'none' "
              "= the noise variance; 'range' = growing with range, with low-quality returns",
              choices=QUALITY_MODELS),
    ParamSpec('variance_per_m', _S.variance_per_m, 'Growth of the reported variance with '
              'range [m^2/m]', 0.0, 1e3),
    ParamSpec('low_quality_probability', _S.low_quality_probability, 'Probability a return is '
              'of low quality (extra noise, larger variance)', 0.0, 1.0),
    ParamSpec('low_quality_noise', _S.low_quality_noise, "Std of a low-quality return's extra "
              'noise [m]', 0.0, 1e3),
    ParamSpec('multipath_windows', [0.0, 0.0], 'Intervals in which the sonar locks on to a '
              'false echo, flattened [t_start, t_end, ...] pairs [s]; [0, 0] = none'),
    ParamSpec('multipath_mode', _S.multipath_mode, "The false echo: 'double' = twice the range, "
              "'reflector' = the fixed range multipath_range", choices=MULTIPATH_MODES),
    ParamSpec('multipath_range', _S.multipath_range, 'Range of the reflector [m]', 1e-6, 1e4),
    ParamSpec('latency', _S.latency, 'Sonar acquisition-to-publish delay [s]; the return '
              'keeps its acquisition stamp', 0.0, 60.0),
    ParamSpec('latency_jitter', _S.latency_jitter, 'Extra sonar delay, uniform in [0, '
              'latency_jitter] per return, delivered in order [s]', 0.0, 60.0),
    ParamSpec('frame_id', 'sonar', 'frame_id of /sonar/range', read_only=True),
    FRAME_PREFIX,
)

_RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def flatten_windows(pairs: Any) -> list[float]:
    """``((t0, t1), ...)`` to the flattened ``[t0, t1, ...]`` form of the window parameters."""
    flat = [float(v) for pair in pairs for v in pair]
    return flat or [0.0, 0.0]


def _windows(name: str, flat: Any) -> tuple[tuple[float, float], ...]:
    values = [float(v) for v in flat]
    if len(values) % 2:
        raise UserError(f'{name} = {values} is not allowed: must hold pairs '
                         '[t_start, t_end, ...] (s)')
    pairs = tuple((values[i], values[i + 1]) for i in range(0, len(values), 2))
    return tuple(p for p in pairs if p != (0.0, 0.0))


class PlantSimNode(Node):
    """Surge dynamics + sonar node (see module docstring)."""

    def __init__(self, node_name: str = 'plant_sim', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = declare_parameters(self, PARAMS)
        self.plant_params = SurgeParams(**{k: v[k] for k in PLANT_FIELDS})
        self.sonar = SonarModel(SonarParams(**{k: v[k] for k in SONAR_FIELDS},
                                            **{k: _windows(k, v[k]) for k in WINDOW_FIELDS}),
                                seed=v['seed'])
        self.sonar_queue = DeliveryQueue(v['seed'])   # returns in flight (sonar latency)
        self.plant_rate_hz = v['plant_rate_hz']
        self.dt = 1.0 / self.plant_rate_hz
        self.sonar_div = self._divider('sonar_rate_hz', v['sonar_rate_hz'])
        self.truth_div = self._divider('truth_rate_hz', v['truth_rate_hz'])
        self.clock_div = (self._divider('clock_rate_hz', v['clock_rate_hz'])
                          if v['clock_rate_hz'] > 0 else 1)
        self.diag_div = (self._divider('diagnostics_rate_hz', v['diagnostics_rate_hz'])
                         if v['diagnostics_rate_hz'] > 0 else 0)
        #: Plant steps with a demand in the thruster's deadband, and at its rate limit.
        self.deadband_steps = self.rate_limited_steps = 0
        self.command_timeout_s = v['command_timeout_s']
        self.frame_prefix = resolve_frame_prefix(v['frame_prefix'], self.get_namespace())
        self.frame_id = prefixed_frame(self.frame_prefix, v['frame_id'])
        self.publish_clock = v['publish_clock']
        self.state = initial_state(x0=v['initial_position'])
        self.step_count = 0
        self.n_command = 0.0
        self.command_stamp_ns: int | None = None
        self.command_received_ns: int | None = None
        self.commands_received = 0
        self.published = {'/sonar/range': 0, '/truth/odom': 0, '/thruster/thrust': 0,
                          '/clock': 0}
        install_parameter_handlers(self, PARAMS, self._apply_parameters)
        self._make_messages()
        self.range_pub = self.create_publisher(Range, 'sonar/range', _RELIABLE)
        self.odom_pub = self.create_publisher(Odometry, 'truth/odom', _RELIABLE)
        self.thrust_pub = self.create_publisher(WrenchStamped, 'thruster/thrust', _RELIABLE)
        self.diag_pub = (self.create_publisher(DiagnosticArray, '/diagnostics', _RELIABLE)
                         if self.diag_div else None)
        command_sub = self.create_subscription(JointState, 'thruster/command', self._on_command,
                                               _RELIABLE)
        wrench_sub = self.create_subscription(WrenchStamped, 'thruster/wrench', self._on_wrench,
                                              _RELIABLE)
        self.clock_pub = None
        self.clock_listeners: list[Callable[[ClockMsg], None]] = []
        self.timer = None
        if self.publish_clock:
            self.sim_time_ns = 0
            self.clock_pub = self.create_publisher(
                ClockMsg, '/clock', QoSProfile(depth=1,
                                               reliability=ReliabilityPolicy.BEST_EFFORT))
            speed = v['sim_speed']
            period = self.dt / speed if speed > 0 else 0.0
            self._wall = Clock(clock_type=ClockType.STEADY_TIME)
            # the first step (advance, or the runner's first publish_clock_now) announces
            # t = 0: a /clock sent here would reach no recorder created after this node, so
            # a bag would hold one /clock fewer than published
            self.timer = self.create_timer(period, self.advance, clock=self._wall)
        else:
            self.sim_time_ns = self.get_clock().now().nanoseconds
            self.timer = self.create_timer(self.dt, self._on_timer)
        self.changes = StateChanges()   # what has been logged: command timeout
        p, s = self.plant_params, self.sonar.params
        clock = (f'publishes /clock (sim_speed {v["sim_speed"]:g})' if self.publish_clock
                 else time_source(self))
        self.get_logger().info(
            f'x0 {v["initial_position"]:g} m, target {s.target_position:g} m, current '
            f'{float(p.current):g} m/s, tau {float(p.tau):g} s, noise {s.noise_model} '
            f'{s.noise_amplitude:g} m, seed {v["seed"]}; {self.range_pub.topic_name} at '
            f'{v["sonar_rate_hz"]:g} Hz, /truth/odom + /thruster/thrust at '
            f'{v["truth_rate_hz"]:g} Hz, plant {self.plant_rate_hz:g} Hz; commands from '
            f'{command_sub.topic_name} or {wrench_sub.topic_name} (timeout '
            f'{self.command_timeout_s:g} s); {clock}')

    # -- configuration -------------------------------------------------------------------
    def _divider(self, name: str, rate: float) -> int:
        return require_divider(name, rate, 'plant_rate_hz', self.plant_rate_hz)

    def _apply_parameters(self, changes: dict[str, Any]) -> None:
        plant = {k: changes[k] for k in PLANT_FIELDS if k in changes}
        sonar = {k: changes[k] for k in SONAR_FIELDS if k in changes}
        for key in WINDOW_FIELDS:
            if key in changes:
                sonar[key] = _windows(key, changes[key])

        new_plant = self.plant_params.replace(**plant) if plant else self.plant_params
        new_sonar = self.sonar.params.replace(**sonar) if sonar else self.sonar.params
        if 'command_timeout_s' in changes:
            self.command_timeout_s = float(changes['command_timeout_s'])
        self.plant_params = new_plant
        self.sonar.params = new_sonar

    # -- I/O -----------------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        try:
            i = list(msg.name).index('propeller') if msg.name else 0
            n = float(msg.velocity[i])
        except (ValueError, IndexError):
            self.get_logger().warn('ignoring /thruster/command without a propeller velocity',
                                   throttle_duration_sec=5.0)
            return
        if not math.isfinite(n):
            self.get_logger().warn(f'ignoring non-finite propeller command {n}',
                                   throttle_duration_sec=5.0)
            return
        self._hold(n, msg.header.stamp)

    def _on_wrench(self, msg: WrenchStamped) -> None:
        force = float(msg.wrench.force.x)
        if not math.isfinite(force):
            self.get_logger().warn(f'ignoring non-finite surge force {force} on '
                                   '/thruster/wrench', throttle_duration_sec=5.0)
            return
        self._hold(float(propeller_speed_for_force(force, self.plant_params)), msg.header.stamp)

    def _hold(self, n: float, stamp: Any) -> None:
        self.n_command = n
        self.command_stamp_ns = stamp_to_ns(stamp)
        self.command_received_ns = self.sim_time_ns
        self.commands_received += 1

    def _command_timed_out(self) -> bool:
        # the plant's own rule (dynamics.held_command) decides; this only reads it for the log
        return self.command_received_ns is not None and held_command(
            1.0, self.command_received_ns, self.sim_time_ns, self.command_timeout_s) == 0.0

    def _log_command_timeout(self, change: str) -> None:
        if change == ENTERED:
            self.get_logger().warn(f'command timeout: no /thruster/command for more than '
                                   f'{self.command_timeout_s:g} s; propeller speed 0')
        else:
            self.get_logger().info('commands resumed')

    def active_command(self) -> float:
        """The propeller speed [rad/s] the plant applies now: the last command while it is at
        most ``command_timeout_s`` old, zero before any command and after a timeout."""
        return held_command(self.n_command, self.command_received_ns, self.sim_time_ns,
                            self.command_timeout_s)

    def publish_clock_now(self) -> None:
        """Publish the current simulated time on /clock (publish_clock mode) and hand the
        message to each of :attr:`clock_listeners` (in-process nodes whose time an in-process
        runner sets directly, :func:`auv_plant_sim.graph.setup.direct_time_source`)."""
        if self.clock_pub is not None:
            msg = self._clock_msg      # refilled: publish and the listeners only read it
            msg.clock.sec, msg.clock.nanosec = divmod(self.sim_time_ns, 1_000_000_000)
            self.clock_pub.publish(msg)
            self.published['/clock'] += 1
            for listener in self.clock_listeners:
                listener(msg)

    def _make_messages(self) -> None:
        # Messages are built once and refilled each step (message construction dominates
        # the cost of a publish in rclpy).
        self._range_msg = Range(radiation_type=Range.ULTRASOUND)
        self._range_msg.header.frame_id = self.frame_id
        self._odom_msg = Odometry()
        self._odom_msg.header.frame_id = prefixed_frame(self.frame_prefix, 'odom')
        self._odom_msg.child_frame_id = prefixed_frame(self.frame_prefix, 'base_link')
        self._odom_msg.pose.pose.orientation.w = 1.0
        self._clock_msg = ClockMsg()
        self._wrench_msg = WrenchStamped()
        self._wrench_msg.header.frame_id = prefixed_frame(self.frame_prefix, 'base_link')

    def _sonar_stamp_ns(self) -> int:
        # A faulty driver (stamp_disorder fault) repeats or steps back its stamps.
        return self.sonar.stamp_ns(self.sim_time_ns, int(round(self.dt * self.sonar_div * 1e9)))

    def publish_sensors(self) -> None:
        """Publish the sonar return and ground truth due at the current step."""
        sec, nanosec = divmod(self.sim_time_ns, 1_000_000_000)
        t = self.sim_time_ns * 1e-9
        if self.step_count % self.sonar_div == 0:
            p = self.sonar.params
            msg = self._range_msg
            stamp_ns = self._sonar_stamp_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            msg.field_of_view = float(p.field_of_view)
            msg.min_range = float(p.min_range)
            msg.max_range = float(p.max_range)
            msg.range = float(self.sonar.measure(self.state[0], t))
            msg.variance = float(self.sonar.variance)   # the noise variance, or per return
            if has_latency(p) or len(self.sonar_queue):
                self.sonar_queue.push(self.sim_time_ns, stamp_ns, p.latency, p.latency_jitter,
                                      msg.field_of_view, msg.min_range, msg.max_range,
                                      msg.range, msg.variance)
            else:
                self.range_pub.publish(msg)
                self.published['/sonar/range'] += 1
        if len(self.sonar_queue):
            self._deliver_late_returns()
        if self.step_count % self.truth_div == 0:
            odom = self._odom_msg
            odom.header.stamp.sec, odom.header.stamp.nanosec = sec, nanosec
            odom.pose.pose.position.x = float(self.state[0])
            odom.twist.twist.linear.x = float(self.state[1] + self.plant_params.current)
            self.odom_pub.publish(odom)
            wrench = self._wrench_msg
            wrench.header.stamp.sec, wrench.header.stamp.nanosec = sec, nanosec
            wrench.wrench.force.x = float(thrust_newtons(self.state, self.plant_params))
            self.thrust_pub.publish(wrench)
            self.published['/truth/odom'] += 1
            self.published['/thruster/thrust'] += 1
        if self.diag_pub is not None and self.step_count % self.diag_div == 0:
            diag = DiagnosticArray()
            diag.header.stamp.sec, diag.header.stamp.nanosec = sec, nanosec
            diag.status = [self.diagnostic_status()]
            self.diag_pub.publish(diag)

    def diagnostic_status(self) -> DiagnosticStatus:
        """The plant's /diagnostics status: the thruster model, the plant steps with a demand
        in its deadband and at its thrust rate limit, the thrust [N] and propeller speed."""
        p = self.plant_params
        status = DiagnosticStatus(name=diagnostic_name(self.get_namespace(), 'plant_sim'),
                                  level=DiagnosticStatus.OK,
                                  message=f'thruster {p.thruster_model}')
        speed = (self.state[2] if p.thruster_model in ('yoerger', 'bessa')
                 else self.active_command())
        values = {'thruster_model': p.thruster_model, 'steps': str(self.step_count),
                  'deadband_steps': str(self.deadband_steps),
                  'rate_limited_steps': str(self.rate_limited_steps),
                  'thrust_n': f'{float(thrust_newtons(self.state, p)):.6g}',
                  'propeller_speed_rad_s': f'{float(speed):.6g}'}
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return status

    def _deliver_late_returns(self) -> None:
        # the returns due by now (sonar latency), in order, each with its acquisition stamp
        msg = self._range_msg
        for item in self.sonar_queue.pop_due(self.sim_time_ns):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(item.stamp_ns),
                                                                    1_000_000_000)
            (msg.field_of_view, msg.min_range, msg.max_range, msg.range,
             msg.variance) = item.payload
            self.range_pub.publish(msg)
            self.published['/sonar/range'] += 1

    def integrate(self) -> None:
        """Advance the dynamics by one plant period with the active command held.

        RK4 sub-steps are added when the drag time scale 1/(alpha |u|) gets short against the
        plant period (an extreme live retune), so the integration stays stable; at the paper's
        values one step suffices (:func:`auv_plant_sim.plant.dynamics.plant_step`).
        """
        # held_command's rule (command_stale) decided once for the log and the command
        received = self.command_received_ns
        stale = received is not None and bool(command_stale(received, self.sim_time_ns,
                                                            self.command_timeout_s))
        change = self.changes.update('command_timeout', stale)
        if change is not None:
            self._log_command_timeout(change)
        n = 0.0 if received is None or stale else float(self.n_command)
        before, p = self.state, self.plant_params
        self.state = plant_step(before, n, p, self.dt)
        if not p.thruster_default:     # the paper's thruster has neither (no cost per step)
            th = p.thruster()
            limit = min(max(n, -p.max_propeller_speed), p.max_propeller_speed)
            self.deadband_steps += bool(thruster.SCALAR.in_deadband(limit, self.state[2], th))
            self.rate_limited_steps += bool(thruster.SCALAR.rate_limited(
                float(thrust_of_state(before, p)), float(thrust_of_state(self.state, p)),
                self.dt, th[4]))
        self.step_count += 1

    def advance(self) -> None:
        """One simulated step (publish_clock mode): sensors and (every ``clock_rate_hz``
        period) /clock at t, then integrate."""
        self.publish_sensors()
        if self.step_count % self.clock_div == 0:
            self.publish_clock_now()
        self.integrate()
        self.sim_time_ns = int(round(self.step_count * self.dt * 1e9))

    def _on_timer(self) -> None:
        self.sim_time_ns = self.get_clock().now().nanoseconds
        self.publish_sensors()
        self.integrate()

    @property
    def sim_time_s(self) -> float:
        """Simulated time of the plant [s]."""
        return self.sim_time_ns * 1e-9

    @property
    def position(self) -> float:
        """Ground position x [m]."""
        return float(self.state[0])


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run auv_plant_sim plant_sim``."""
    return run_node(PlantSimNode, 'plant_sim', args, description=__doc__, params=PARAMS,
                    bound_exit=True)


if __name__ == '__main__':
    sys.exit(main())
