"""``auv-servo run``: the whole node graph in one process, on one executor.

On sim time (the default) the plant owns ``/clock`` and the runner steps it one plant period at
a time, in lockstep with the graph: the sonar return at ``t_k`` is filtered and reaches the
controller, then ``/clock`` moves to ``t_k`` and the controller's timer (on its ticks) sends the
command the plant then holds over ``[t_k, t_k+1)``. So a run is as fast as the middleware
allows and repeatable. ``--realtime`` runs every node on the wall clock instead.

Isolation: by default the graph runs on a ROS domain of its own (``auv_msgs_util.ros_domain``:
no other process on the machine uses it) with localhost-only discovery, so concurrent runs and
a graph already running never cross-talk. ``--visible`` / ``--domain N`` put it on a shared
domain instead, where a foreign publisher on one of the graph's topics stops the run with a
one-line error rather than being mixed in.

Several vehicles (``--vehicles N``, :mod:`auv_plant_sim.fleet`): vehicle ``i`` runs in
``/auv{i+1}`` with seed ``seed + i``; vehicle 1's plant publishes the one ``/clock``, the others
follow it, and every plant is stepped in the same lockstep.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from auv_msgs_util.errors import UserError
from auv_msgs_util.metrics import format_settling, step_response_metrics
from auv_msgs_util.namespaces import GLOBAL_TOPICS, VEHICLE_TOPICS, namespace_prefix, topic_in
from auv_msgs_util.ros_domain import (MAX_DOMAIN_ID, DomainLease, DomainUnavailableError,
                                      acquire_domain, describe_foreign, foreign_publishers,
                                      parse_domain_id, user_domain)
from auv_msgs_util.rosbag2_mcap import BagError, prepare_bag_dir
from auv_msgs_util.stop_signals import EXIT_INCOMPLETE, StopSignals
from auv_plant_sim.plant_sim_node import (PLANT_FIELDS, SONAR_FIELDS, WINDOW_FIELDS,
                                          PlantSimNode, flatten_windows)
from auv_plant_sim.closed_loop import Scenario, available_scenarios, load_scenario
from auv_plant_sim.fleet import fleet_size, vehicle_namespaces, vehicle_scenarios
from auv_sonar_servo.range_estimator_node import FILTER_FIELDS, RangeEstimatorNode
from auv_sonar_servo.sliding_mode_controller_node import LAW_FIELDS, SlidingModeControllerNode

DEFAULT_SCENARIO = 'paper_step'
# True: the recorder and the Foxglove bridge spin their own executor in a thread, so their
# callbacks run while the lockstep loop waits in the middleware (up to 2x the recording run's
# speed with a free core, benchmarks/bench_graph.py). Off: the thread may fall behind the
# loop (seconds of sim time under load), so a full disk would stop the run later than the
# flush bound promises and a lag beyond the queue depth would drop messages.
SIDE_NODES_THREAD = False
GRAPH_TOPICS = ('/sonar/range', '/truth/odom', '/thruster/thrust', '/thruster/command',
                '/range_estimate', '/controller/state', '/diagnostics', '/setpoint', '/clock',
                '/disturbance_estimate')
#: Topics only the graph may publish (``/setpoint`` is the user's input).
OWNED_TOPICS = tuple(t for t in GRAPH_TOPICS if t != '/setpoint')


def graph_topics(namespaces: list[str]) -> tuple[str, ...]:
    """Every topic of a graph of vehicles in ``namespaces`` (``['/']``: :data:`GRAPH_TOPICS`):
    each vehicle's relative topics in its namespace, then ``/clock`` and ``/diagnostics``."""
    if list(namespaces) == ['/']:
        return GRAPH_TOPICS
    return tuple(topic_in(ns, t) for ns in namespaces for t in VEHICLE_TOPICS) + GLOBAL_TOPICS


def owned_topics(namespaces: list[str]) -> tuple[str, ...]:
    """The topics of :func:`graph_topics` only the graph may publish (not the setpoints)."""
    return tuple(t for t in graph_topics(namespaces) if not t.endswith('/setpoint'))


STALL_TIMEOUT_S = 5.0
DISCOVERY_WAIT_S = 2.0  # shared domain: wall seconds to discover foreign publishers first
#: Exit status of ``auv-servo run`` when the graph stalls or meets a foreign publisher.
GRAPH_FAILURE_EXIT = 3


class GraphError(RuntimeError):
    """The graph stopped making progress (a bug or a starved executor), with what was waited for."""


class ForeignPublisherError(GraphError):
    """Another process publishes one of the graph's own topics on the graph's domain."""


def _param(name: str, value: Any) -> Parameter:
    if isinstance(value, (np.floating, np.integer)):
        value = value.item()
    if isinstance(value, float) and math.isinf(value):
        value = 1e6 if value > 0 else -1e6
    return Parameter(name, value=value)


def node_overrides(scenario: Scenario, *, sim_time: bool,
                   clock_owner: bool = True) -> dict[str, list[Parameter]]:
    """Parameter overrides of each node that make the graph run ``scenario``.

    On sim time exactly one plant of a graph (``clock_owner``) publishes ``/clock``; the others
    follow it (``use_sim_time``) and are stepped by the runner in the same lockstep.
    """
    if scenario.estimator is None:
        raise UserError(f'scenario {scenario.name!r} feeds perfect state (estimator: perfect); '
                         'the node graph needs an estimator section')
    plant = [_param(k, getattr(scenario.plant, k)) for k in PLANT_FIELDS]
    plant += [_param(k, getattr(scenario.sonar, k)) for k in SONAR_FIELDS]
    plant += [_param(k, flatten_windows(getattr(scenario.sonar, k))) for k in WINDOW_FIELDS]
    plant += [_param('plant_rate_hz', float(scenario.plant_rate_hz)),
              _param('sonar_rate_hz', float(scenario.sonar_rate_hz)),
              _param('truth_rate_hz', float(scenario.truth_rate_hz)),
              _param('seed', int(scenario.seed)),
              _param('initial_position', float(scenario.initial_position_m)),
              _param('publish_clock', sim_time and clock_owner),
              _param('command_timeout_s', float(scenario.command_timeout_s)),
              _param('sim_speed', 1.0)]
    if sim_time and not clock_owner:
        plant.append(Parameter('use_sim_time', value=True))
    est = [_param(k, getattr(scenario.estimator, k)) for k in FILTER_FIELDS]
    est.append(_param('max_range_variance', scenario.estimator.max_variance[0]))
    est.append(_param('coast_timeout_s', float(scenario.coast_timeout_s)))
    ctl = [_param(k, getattr(scenario.controller, k)) for k in LAW_FIELDS]
    ctl += [_param('setpoint', float(scenario.setpoint_m)),
            _param('estimate_timeout_s', float(scenario.estimate_timeout_s)),
            _param('control_rate_hz', float(scenario.control_rate_hz))]
    use_sim = [Parameter('use_sim_time', value=sim_time)]
    return {'plant_sim': plant, 'range_estimator': est + use_sim,
            'sliding_mode_controller': ctl + use_sim}


def make_executor(kind: str, context: Context) -> Any:
    """``events`` (rclpy.experimental.EventsExecutor) or ``single`` (SingleThreadedExecutor)."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise UserError(f"executor = {kind!r} is not allowed: must be 'events' or 'single'")


@dataclass
class RunResult:
    """Histories sampled at every plant step and the metrics of a graph run."""

    t: np.ndarray
    x: np.ndarray               # target frame [m]
    n: np.ndarray               # propeller command held by the plant [rad/s]
    setpoint: np.ndarray
    metrics: dict[str, Any]
    published: dict[str, int] = field(default_factory=dict)
    bag: Path | None = None
    #: per vehicle (vehicle 1 first): target-frame position, command, setpoint histories
    vehicle_x: list[np.ndarray] = field(default_factory=list)
    vehicle_n: list[np.ndarray] = field(default_factory=list)
    vehicle_setpoint: list[np.ndarray] = field(default_factory=list)


@dataclass
class Vehicle:
    """One vehicle's three nodes in its namespace (``/`` for a single vehicle)."""

    namespace: str
    scenario: Scenario
    plant: PlantSimNode
    estimator: RangeEstimatorNode
    controller: SlidingModeControllerNode

    def nodes(self) -> dict[str, Any]:
        """The three nodes by name."""
        return {'plant_sim': self.plant, 'range_estimator': self.estimator,
                'sliding_mode_controller': self.controller}


class Graph:
    """The three nodes of the servo loop per vehicle (plus an optional recorder) on one
    executor.

    ``vehicles`` > 1 (or a scenario ``vehicles`` key) puts vehicle ``i`` in ``/auv{i+1}`` with
    seed ``seed + i`` (:mod:`auv_plant_sim.fleet`); on sim time only vehicle 1's plant
    publishes ``/clock`` and the runner steps every plant in the one lockstep. ``plant``,
    ``estimator``, ``controller`` are vehicle 1's nodes; ``nodes`` holds every node by name
    (``auv2/plant_sim`` ... when namespaced).
    """

    def __init__(self, scenario: Scenario, *, context: Context, sim_time: bool = True,
                 executor: str = 'events', record_dir: Path | None = None,
                 vehicles: int | None = None,
                 foxglove: tuple[str, int] | None = None) -> None:
        self.scenario = scenario
        self.context = context
        self.sim_time = sim_time
        scenarios = vehicle_scenarios(scenario, vehicles)
        namespaces = vehicle_namespaces(len(scenarios))
        self.topics = graph_topics(namespaces)
        self.owned_topics = owned_topics(namespaces)
        self.vehicles: list[Vehicle] = []
        self.nodes: dict[str, Any] = {}
        for i, (ns, sc) in enumerate(zip(namespaces, scenarios)):
            overrides = node_overrides(sc, sim_time=sim_time, clock_owner=(i == 0))
            kw = dict(context=context, namespace=ns)
            vehicle = Vehicle(
                ns, sc, PlantSimNode(parameter_overrides=overrides['plant_sim'], **kw),
                RangeEstimatorNode(parameter_overrides=overrides['range_estimator'], **kw),
                SlidingModeControllerNode(
                    parameter_overrides=overrides['sliding_mode_controller'], **kw))
            if sim_time:
                vehicle.plant.timer.cancel()  # the runner steps the plant in lockstep instead
                vehicle.plant.sim_time_ns = 0
            self.vehicles.append(vehicle)
            self.nodes.update({namespace_prefix(ns) + k: node
                               for k, node in vehicle.nodes().items()})
        first = self.vehicles[0]
        self.plant, self.estimator, self.controller = (first.plant, first.estimator,
                                                       first.controller)
        self.recorder = None
        if record_dir is not None:
            from auv_msgs_util.recorder import BagRecorder
            self.recorder = BagRecorder(
                record_dir, topics=list(self.topics), context=context,
                message_info=(executor != 'events'),
                parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
        self.stall_timeout_s = STALL_TIMEOUT_S
        self.bridge = None
        if foxglove is not None:   # live view (auv_msgs_util.foxglove_bridge), same context
            from auv_msgs_util.foxglove_bridge import FoxgloveBridge
            self.bridge = FoxgloveBridge(
                host=foxglove[0], port=foxglove[1], context=context,
                parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
        self.executor = make_executor(executor, context)
        side = [n for n in (self.recorder, self.bridge) if n is not None]
        for node in self.all_nodes():
            if node not in side or not SIDE_NODES_THREAD:
                self.executor.add_node(node)
        self._side_thread: threading.Thread | None = None
        self._side_error: BaseException | None = None
        if side and SIDE_NODES_THREAD:
            self._side_executor = make_executor(executor, context)
            for node in side:
                self._side_executor.add_node(node)
            self._side_stop = threading.Event()
            self._side_thread = threading.Thread(target=self._spin_side, daemon=True)
            self._side_thread.start()
        if self.recorder is not None:
            try:
                self._wait_for_recorder()
            except BaseException:
                self.close()  # the bag is finalised even when the graph never started
                raise

    def own_publisher_counts(self) -> dict[str, int]:
        """Publishers the graph itself has on each of its owned topics (:func:`owned_topics`)."""
        counts = dict.fromkeys(self.owned_topics, 0)
        for node in self.nodes.values():
            for pub in node.publishers:
                if pub.topic_name in counts:
                    counts[pub.topic_name] += 1
        return counts

    def foreign_publishers(self) -> dict[str, list[str]]:
        """Graph topics with more publishers on the domain than the graph's own, with names."""
        observed = {}
        for topic in self.owned_topics:
            infos = self.plant.get_publishers_info_by_topic(topic)
            observed[topic] = [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos]
        return foreign_publishers(observed, self.own_publisher_counts())

    def check_foreign(self) -> None:
        """Raise ForeignPublisherError if another process publishes one of the graph's topics."""
        foreign = self.foreign_publishers()
        if foreign:
            raise ForeignPublisherError(describe_foreign(
                foreign, self.own_publisher_counts(), self.context.get_domain_id()))

    def watch_for_foreign(self, duration_s: float) -> None:
        """Spin for ``duration_s`` (wall) while discovery runs, checking for foreign publishers."""
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.check_foreign()
            self.executor.spin_once(timeout_sec=0.02)
        self.check_foreign()

    def _spin_side(self) -> None:
        never = Future()
        try:
            while not self._side_stop.is_set():
                self._side_executor.spin_until_future_complete(never, timeout_sec=0.02)
        except BaseException as exc:  # a bug: raised again by close()
            self._side_error = exc

    def _stop_side(self) -> None:
        if self._side_thread is not None:
            self._side_stop.set()
            self._side_thread.join()
            self._side_thread = None
            self._side_executor.shutdown()
            if self._side_error is not None:
                raise self._side_error

    def _wait_for_recorder(self, timeout_s: float = 10.0) -> None:
        # Nothing may be published before the recorder's subscriptions are matched, or the
        # first messages (the /clock at t = 0 among them) would be missing from the bag.
        publishers = [pub for node in self.nodes.values() for pub in node.publishers
                      if pub.topic_name in self.topics]
        topics = {pub.topic_name for pub in publishers}

        def ready() -> bool:
            self.recorder.discover_now()
            if not topics <= set(self.recorder.subscribed_topics()):
                return False
            return all(pub.get_subscription_count() >= self.plant.count_subscribers(
                pub.topic_name) for pub in publishers)

        self.spin_until(ready, 'the recorder to subscribe to every graph topic', timeout_s)

    def all_nodes(self) -> list[Any]:
        """Every node of the graph, recorder included."""
        return (list(self.nodes.values()) + ([self.recorder] if self.recorder else [])
                + ([self.bridge] if self.bridge else []))

    def spin_until(self, condition: Callable[[], bool], what: str,
                   timeout_s: float | None = None) -> None:
        """Spin the executor until ``condition()`` holds, or raise GraphError after timeout
        (``stall_timeout_s`` [s, wall] when None) naming what was waited for and the likely
        cause."""
        timeout_s = self.stall_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise self._stall(what, timeout_s)
            self.executor.spin_once(timeout_sec=0.01)

    def _stall(self, what: str, timeout_s: float) -> GraphError:
        foreign = self.foreign_publishers()
        if foreign:
            cause = describe_foreign(foreign, self.own_publisher_counts(),
                                     self.context.get_domain_id())
            return ForeignPublisherError(f'graph stalled: waited {timeout_s:g} s for {what}: '
                                         f'{cause}')
        return GraphError(
            f'graph stalled: waited {timeout_s:g} s (wall) for {what} at sim time '
            f'{self.plant.sim_time_s:.3f} s; likely cause: the process was starved of CPU '
            '(machine overloaded) or a node stopped responding: rerun, or raise '
            '--stall-timeout')

    def set_parameters(self, node_name: str, values: dict[str, Any]) -> None:
        """Set parameters on a node through its validated path; raise ValueError if refused."""
        node = self.nodes[node_name]
        results = node.set_parameters([_param(k, v) for k, v in values.items()])
        for (name, _), result in zip(values.items(), results):
            if not result.successful:
                raise UserError(f'{node_name}.{name}: {result.reason}')

    def apply_event(self, event: dict[str, Any]) -> None:
        """Apply a scenario event ``{'t': s, '<section>': {name: value}}`` to every vehicle
        through the nodes' validated parameter path (windows flattened to the parameters'
        form)."""
        sections = {'plant': 'plant_sim', 'sonar': 'plant_sim', 'estimator': 'range_estimator',
                    'controller': 'sliding_mode_controller'}
        prefixes = [k[:-len('plant_sim')] for k in self.nodes if k.endswith('plant_sim')]
        for prefix in prefixes:
            for section, values in event.items():
                if section in sections and section != 'controller':
                    self.set_parameters(prefix + sections[section], {
                        name: flatten_windows(v) if name in WINDOW_FIELDS else v
                        for name, v in values.items()})
            # controller fields and the setpoint in one atomic set: a stand-off interval and a
            # setpoint changed together are checked together (as Scenario checks them)
            ctl = dict(event.get('controller', {}))
            if 'setpoint_m' in event:
                ctl['setpoint'] = float(event['setpoint_m'])
            if ctl:
                result = self.nodes[prefix + 'sliding_mode_controller'].set_parameters_atomically(
                    [_param(k, v) for k, v in ctl.items()])
                if not result.successful:
                    raise UserError(f'{prefix}sliding_mode_controller: {result.reason}')

    def step_sim(self) -> None:
        """Advance the graph by one plant period in lockstep (sim-time mode): every vehicle's
        sonar return reaches its estimator and the estimate its controller, then vehicle 1's
        plant moves the one ``/clock`` and every plant gets its command."""
        clock = self.plant
        due = [v for v in self.vehicles if v.plant.step_count % v.plant.sonar_div == 0]
        handled = [v.estimator.received + 1 for v in due]
        for v in self.vehicles:
            v.plant.publish_sensors()
        for v, count in zip(due, handled):
            est, ctl = v.estimator, v.controller
            self.spin_until(lambda: est.received >= count, 'the sonar return at the estimator'
                            + self._where(v))
            self.spin_until(lambda: ctl.estimates_received >= est.published,
                            'the estimate at the controller' + self._where(v))
        control_tick = clock.step_count > 0 and clock.step_count % self.control_div == 0
        if control_tick:
            # /clock moves one control period (the fastest timer in the graph) at a time, so
            # no timer is ever skipped; the controllers' timers then send their commands.
            commands = [v.plant.commands_received + 1 for v in self.vehicles]
            clock.publish_clock_now()
            for v, count in zip(self.vehicles, commands):
                plant = v.plant
                self.spin_until(lambda: plant.commands_received >= count,
                                'the propeller command at the plant' + self._where(v))
        # Between control ticks nothing the plant needs is in flight; queued messages (for
        # the recorder, diagnostics) are served by the next spin.
        for v in self.vehicles:
            plant = v.plant
            plant.integrate()
            plant.sim_time_ns = int(round(plant.step_count * plant.dt * 1e9))

    def _where(self, vehicle: Vehicle) -> str:
        return '' if vehicle.namespace == '/' else f' of {vehicle.namespace}'

    @property
    def control_div(self) -> int:
        """Plant steps per control period."""
        return int(round(self.scenario.plant_rate_hz / self.scenario.control_rate_hz))

    def close(self) -> None:
        """Finish the recording and destroy the nodes."""
        if self.recorder is not None:
            # let in-flight messages reach the recorder before closing the bag
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                self.executor.spin_once(timeout_sec=0.02)
        self._stop_side()
        if self.recorder is not None:
            try:
                self.recorder.close()
            except BagError:
                pass  # kept in recorder.error, reported by recording_status()
        if self.bridge is not None:
            self.bridge.close()
        self.executor.shutdown()
        for node in self.all_nodes():
            node.destroy_node()


def run_scenario(scenario: Scenario, *, duration_s: float | None = None,
                 context: Context | None = None, realtime: bool = False,
                 executor: str = 'events', record_dir: Path | None = None,
                 progress: Callable[[float], None] | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 stop_reason: Callable[[], str | None] | None = None,
                 domain_id: int | None = None, shared_domain: bool = False,
                 stall_timeout_s: float = STALL_TIMEOUT_S,
                 vehicles: int | None = None,
                 foxglove: tuple[str, int] | None = None) -> RunResult:
    """Run ``scenario`` through the node graph and return histories and metrics.

    ``vehicles`` (default: the scenario's ``vehicles`` key) > 1 runs that many vehicles in
    ``/auv1`` ... in one graph (:class:`Graph`); ``metrics['vehicles']`` lists each vehicle's
    metrics (the top-level keys are vehicle 1's) and the bag holds all of them.

    The run ends early, with metrics of the part that ran (``stopped_early``,
    ``stop_reason``), when ``should_stop()`` returns true (``stop_reason()`` names why) or
    when the recording fails (disk full: ``metrics['recording']['complete']`` is false).

    ``domain_id`` is the ROS domain of the context created here (``ROS_DOMAIN_ID`` when None;
    ignored with ``context``). The graph checks for foreign publishers on its topics before it
    returns; on a ``shared_domain`` also for :data:`DISCOVERY_WAIT_S` [s, wall] before the first
    step and every simulated second. Raises GraphError (ForeignPublisherError) when the graph
    stalls for ``stall_timeout_s`` [s, wall] or meets a foreign publisher; the bag is closed
    with everything recorded up to then.

    ``foxglove=(host, port)`` serves the graph live over the Foxglove WebSocket protocol.
    """
    own_context = context is None
    if own_context:
        context = Context()
        # signals are the caller's (auv_msgs_util.stop_signals), not rclpy's
        rclpy.init(context=context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
    duration = scenario.duration_s if duration_s is None else duration_s
    graph = None
    try:
        graph = Graph(scenario, context=context, sim_time=not realtime, executor=executor,
                      record_dir=record_dir, vehicles=vehicles,
                      foxglove=foxglove)
    finally:
        if graph is None and own_context:
            rclpy.try_shutdown(context=context)
    graph.stall_timeout_s = stall_timeout_s
    domain = context.get_domain_id()
    plant = graph.plant
    steps = int(round(duration * scenario.plant_rate_hz))
    # plant steps between foreign-publisher checks: one simulated second on a shared domain
    check_every = max(1, int(round(scenario.plant_rate_hz))) if shared_domain else steps + 1
    t: list[float] = []
    x: list[list[float]] = [[] for _ in graph.vehicles]
    n: list[list[float]] = [[] for _ in graph.vehicles]
    sp: list[list[float]] = [[] for _ in graph.vehicles]
    pending = sorted(scenario.events, key=lambda e: e['t'])

    def sample(elapsed: float) -> None:
        # scenario events fall due on the run's own time axis, in both modes
        while pending and pending[0]['t'] <= elapsed + 1e-12:
            graph.apply_event(pending.pop(0))
        t.append(elapsed)
        for i, v in enumerate(graph.vehicles):
            x[i].append(v.plant.position - v.plant.sonar.params.target_position)
            n[i].append(v.plant._active_command())
            sp[i].append(v.controller.setpoint)

    recorder = graph.recorder
    stop_why: list[str] = []

    def stopping() -> bool:
        if recorder is not None and recorder.error is not None:
            stop_why.append('recording failed')
        elif should_stop is not None and should_stop():
            stop_why.append((stop_reason() if stop_reason else None) or 'stop requested')
        return bool(stop_why)

    wall0 = time.perf_counter()
    try:
        if shared_domain:
            graph.watch_for_foreign(DISCOVERY_WAIT_S)
            wall0 = time.perf_counter()
        if not realtime:
            plant.publish_clock_now()
            for k in range(steps + 1):
                sample(plant.sim_time_s)
                if k == steps or stopping():
                    break
                if k % check_every == 0 and k:
                    graph.check_foreign()
                graph.step_sim()
                if progress and k % 500 == 0:
                    progress(plant.sim_time_s / duration)
        else:
            start = plant.sim_time_ns
            last_step = -1
            while True:
                graph.executor.spin_once(timeout_sec=0.005)
                elapsed = (plant.sim_time_ns - start) * 1e-9
                if plant.step_count != last_step:
                    last_step = plant.step_count
                    sample(elapsed)
                    if last_step % check_every == 0 and last_step:
                        graph.check_foreign()
                if elapsed >= duration or stopping():
                    break
        # A publisher whose messages reached the graph has been discovered by now: a last
        # check, so nothing foreign is ever mixed into a run that reports success.
        graph.check_foreign()
    finally:
        wall = time.perf_counter() - wall0
        published = dict(plant.published)
        graph.close()
        if own_context:
            rclpy.try_shutdown(context=context)
    t_arr = np.asarray(t)
    per_vehicle = [vehicle_metrics(v, t_arr, np.asarray(xi), np.asarray(ni), np.asarray(si))
                   for v, xi, ni, si in zip(graph.vehicles, x, n, sp)]
    metrics = dict(per_vehicle[0])
    metrics.update({
        'wall_time_s': wall,
        'real_time_factor': metrics['duration_s'] / wall if wall > 0 else math.inf,
        'mode': 'realtime' if realtime else 'sim_time',
        'executor': executor,
        'stopped_early': bool(stop_why),
        'stop_reason': stop_why[0] if stop_why else None,
        'ros_domain_id': domain,
        'vehicles': per_vehicle,
    })
    if recorder is not None:
        metrics['recording'] = recorder.recording_status()
    return RunResult(t_arr, np.asarray(x[0]), np.asarray(n[0]), np.asarray(sp[0]), metrics,
                     published, record_dir, vehicle_x=[np.asarray(xi) for xi in x],
                     vehicle_n=[np.asarray(ni) for ni in n],
                     vehicle_setpoint=[np.asarray(si) for si in sp])


def vehicle_metrics(vehicle: Vehicle, t: np.ndarray, x: np.ndarray, n: np.ndarray,
                    setpoint: np.ndarray) -> dict[str, Any]:
    """One vehicle's metrics of a run (the per-vehicle keys of ``metrics.json``)."""
    sc, plant = vehicle.scenario, vehicle.plant
    target = plant.sonar.params.target_position
    m = step_response_metrics(t, x, float(setpoint[-1]), sc.initial_position_m - target,
                              command=n, noise_std=math.sqrt(plant.sonar.params.noise_variance))
    return {
        'scenario': sc.name,
        'namespace': vehicle.namespace,
        'seed': int(sc.seed),
        'final_error_m': m['final_error'],
        'overshoot_m': m['overshoot'],
        'settling_time_s': m['settling_time_s'],
        'settling_band_m': m['settling_band'],
        'settling_band_rule': m['settling_band_rule'],
        'iae_m_s': m['iae'],
        'late_p2p_m': m['late_p2p'],
        'late_propeller_std_rad_s': m['late_command_std'],
        'duration_s': m['duration_s'],
        'estimator_counts': {k: int(v) for k, v in vehicle.estimator.estimator.counts.items()},
        'failsafe_cycles': vehicle.controller.failsafe_cycles,
        'estimator_screened': vehicle.estimator.screened,
    }


# -- command line -----------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-servo run``."""
    parser.add_argument('--scenario', default=DEFAULT_SCENARIO, metavar='NAME|FILE.yaml',
                        help='shipped scenario name or a scenario YAML file '
                             f'(default {DEFAULT_SCENARIO}; shipped: '
                             f'{", ".join(available_scenarios())})')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help="simulated seconds to run (default: the scenario's duration_s)")
    parser.add_argument('--out', type=Path, default=Path('out/run'), metavar='DIR',
                        help='output directory for metrics.json and the bag (default out/run)')
    parser.add_argument('--realtime', action='store_true',
                        help='run on the wall clock instead of as-fast-as-possible sim time')
    parser.add_argument('--executor', choices=('events', 'single'), default='events',
                        help='rclpy executor: experimental EventsExecutor (default) or '
                             'SingleThreadedExecutor')
    parser.add_argument('--no-record', action='store_true',
                        help='do not record the graph topics to OUT/bag')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing recording in OUT/bag (default: refuse; '
                             'metrics.json is always replaced)')
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--visible', action='store_true',
                       help="run on this shell's ROS domain (ROS_DOMAIN_ID, default 0) and "
                            'discovery range, so ros2 topic echo can watch; refuses when '
                            "another process publishes the graph's topics there (default: a "
                            'private domain no other process uses, localhost discovery)')
    where.add_argument('--domain', default=None, metavar='N',
                       help=f'run on ROS domain N (0..{MAX_DOMAIN_ID}), visible like --visible')
    parser.add_argument('--vehicles', type=int, default=None, metavar='N',
                        help="N vehicles in namespaces /auv1 ... /auvN in one graph on one "
                             "/clock, vehicle i with seed + i - 1 (default: the scenario's "
                             'vehicles key, 1 = no namespace)')
    parser.add_argument('--stall-timeout', type=float, default=STALL_TIMEOUT_S, metavar='S',
                        help='wall seconds the graph may wait for a message before the run '
                             f'fails as stalled (default {STALL_TIMEOUT_S:g})')
    parser.add_argument('--set', action='append', default=[], metavar='SECTION.FIELD=VALUE',
                        help='override a scenario field (repeatable), e.g. plant.tau=0.5, as '
                             'auv-servo sweep --grid does')
    parser.add_argument('--foxglove', action='store_true',
                        help='serve the graph live over the Foxglove WebSocket protocol '
                             '(auv_msgs_util foxglove_bridge, in this process); with '
                             '--realtime to watch at the speed of the vehicle')
    parser.add_argument('--port', type=int, default=8765, metavar='P',
                        help='with --foxglove: TCP port (default 8765, 0 = any free port)')
    parser.add_argument('--host', default='127.0.0.1', metavar='ADDR',
                        help='with --foxglove: address to bind (default 127.0.0.1, this '
                             'machine only; another address is warned about)')


def _print_metrics(metrics: dict[str, Any]) -> None:
    rows = [('scenario', metrics['scenario']), ('mode', metrics['mode']),
            ('simulated time', f"{metrics['duration_s']:.2f} s"),
            ('wall time', f"{metrics['wall_time_s']:.2f} s"),
            ('real-time factor', f"{metrics['real_time_factor']:.1f}x"),
            ('final error', f"{metrics['final_error_m']:+.4f} m"),
            ('overshoot', f"{metrics['overshoot_m']:.4f} m"),
            ('settling time', format_settling(metrics)),
            ('IAE', f"{metrics['iae_m_s']:.3f} m s"),
            ('late propeller std', f"{metrics['late_propeller_std_rad_s']:.2f} rad/s"),
            ('sonar accepted/rejected/invalid',
             '{accepted}/{rejected}/{invalid}'.format(**metrics['estimator_counts'])),
            ('failsafe cycles', str(metrics['failsafe_cycles']))]
    if 'ros_domain_id' in metrics:
        rows.append(('ROS domain', f"{metrics['ros_domain_id']} "
                                   f"({metrics.get('isolation', 'given')})"))
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f'{key:<{width}}  {value}')
    if len(metrics.get('vehicles', ())) > 1:
        print(f"{'vehicle':<8} {'seed':>6} {'final error':>12} {'overshoot':>10} "
              f"{'settling':>9} {'IAE':>8}  sonar a/r/i")
        for v in metrics['vehicles']:
            settle = v['settling_time_s']
            settle = f'{settle:.2f} s' if settle is not None and math.isfinite(settle) else 'never'
            print(f"{v['namespace']:<8} {v['seed']:>6} {v['final_error_m']:>+10.4f} m "
                  f"{v['overshoot_m']:>8.4f} m {settle:>9} {v['iae_m_s']:>8.3f}  "
                  '{accepted}/{rejected}/{invalid}'.format(**v['estimator_counts']))


def select_domain(visible: bool, domain: str | None) -> tuple[int, DomainLease | None, str]:
    """The run's domain, the lease holding it (private mode) and a header line describing it.

    Private (default): a leased domain no other process uses, localhost-only discovery (set in
    this process's environment before ``rclpy.init``). ``visible``: the shell's domain and
    discovery settings. ``domain``: that domain, discovery as the shell's.
    """
    if domain is not None:
        number = parse_domain_id(domain, '--domain')
        return number, None, f'ROS domain {number} (visible, --domain)'
    if visible:
        number = user_domain()
        return number, None, f'ROS domain {number} (visible: this shell\'s ROS_DOMAIN_ID)'
    lease = acquire_domain()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    return (lease.domain_id, lease,
            f'ROS domain {lease.domain_id} (private: no other process uses it; localhost '
            'discovery; --visible to watch it)')


def run(args: argparse.Namespace) -> int:
    """``auv-servo run``."""
    scenario = load_scenario(args.scenario)
    if getattr(args, 'set', None):
        from auv_plant_sim.overrides import apply_overrides, parse_sets
        scenario = apply_overrides(scenario, parse_sets(args.set))
    n_vehicles = fleet_size(scenario, getattr(args, 'vehicles', None))
    vehicle_scenarios(scenario, n_vehicles)    # a bad vehicle override is refused before a run
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise UserError(f'--duration = {args.duration} is not allowed: must be > 0 (s)')
    stall_timeout = getattr(args, 'stall_timeout', STALL_TIMEOUT_S)
    if not (stall_timeout > 0 and math.isfinite(stall_timeout)):
        raise UserError(f'--stall-timeout = {stall_timeout} is not allowed: must be > 0 '
                         '(s)')
    visible = getattr(args, 'visible', False) or getattr(args, 'domain', None) is not None
    try:
        domain, lease, header = select_domain(getattr(args, 'visible', False),
                                              getattr(args, 'domain', None))
    except DomainUnavailableError as exc:
        print(f'auv-servo: error: {exc}', file=sys.stderr)
        return GRAPH_FAILURE_EXIT
    foxglove = None
    if getattr(args, 'foxglove', False):
        from auv_msgs_util.foxglove_bridge import check_port
        if check_port(args.port):
            raise UserError(check_port(args.port))
        foxglove = (args.host, args.port)
    out: Path = args.out
    bag = None if args.no_record else out / 'bag'
    if bag is not None:
        try:
            prepare_bag_dir(bag, overwrite=args.overwrite)
        except BagError as exc:
            raise UserError(str(exc)) from None
    out.mkdir(parents=True, exist_ok=True)

    def progress(fraction: float) -> None:
        print(f'\r  running {scenario.name}: {100 * fraction:5.1f} %', end='', file=sys.stderr,
              flush=True)

    fleet = f' x {n_vehicles} vehicles (/auv1 ... /auv{n_vehicles})' if n_vehicles > 1 else ''
    print(f'auv-servo run: {scenario.name}{fleet} on {header}', flush=True)
    with StopSignals() as stop:
        try:
            result = run_scenario(scenario, duration_s=args.duration, realtime=args.realtime,
                                  executor=args.executor, record_dir=bag,
                                  progress=progress if sys.stderr.isatty() else None,
                                  should_stop=stop, stop_reason=lambda: stop.name,
                                  domain_id=domain, stall_timeout_s=stall_timeout,
                                  shared_domain=visible, vehicles=n_vehicles,
                                  foxglove=foxglove)
        except BagError as exc:   # the bag cannot even be started (e.g. disk already full)
            print(f'auv-servo: error: cannot record: {exc}', file=sys.stderr)
            return EXIT_INCOMPLETE
        except GraphError as exc:
            if sys.stderr.isatty():
                print(file=sys.stderr)
            kept = f' (bag finalised: {bag})' if bag is not None and bag.exists() else ''
            print(f'auv-servo: error: {exc}{kept}', file=sys.stderr)
            return GRAPH_FAILURE_EXIT
        finally:
            if lease is not None:
                lease.release()
        if sys.stderr.isatty():
            print(file=sys.stderr)
        result.metrics['isolation'] = 'visible' if visible else 'private'
        return _report(result, out, bag, stop)


def _report(result: RunResult, out: Path, bag: Path | None, stop: StopSignals) -> int:
    """Write metrics.json, print the table and return the exit status (see README)."""
    metrics = result.metrics
    recording = metrics.get('recording')
    try:
        (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    except OSError as exc:
        print(f'auv-servo: error: cannot write {out / "metrics.json"}: '
              f'{exc.strerror or exc}', file=sys.stderr)
        return EXIT_INCOMPLETE
    _print_metrics(metrics)
    if recording is not None and not recording['complete']:
        print(f"auv-servo: error: recording incomplete, run stopped at "
              f"t = {metrics['duration_s']:.3f} s: {recording['error']}; "
              f"metrics: {out / 'metrics.json'}", file=sys.stderr)
        return EXIT_INCOMPLETE
    print(f'metrics: {out / "metrics.json"}' + (f'   bag: {bag}' if bag else ''))
    if metrics['stopped_early']:
        print(f"auv-servo: stopped early by {metrics['stop_reason']} at "
              f"t = {metrics['duration_s']:.3f} s; bag and metrics.json finalised",
              file=sys.stderr)
        return stop.exit_status()
    return 0
