"""The node graph of ``auv-servo run``: each vehicle's plant, range estimator and controller
(plus an optional recorder and Foxglove bridge) on one executor, stepped in lockstep.

On sim time the plant owns ``/clock`` and :meth:`Graph.step_sim` steps it one plant period at
a time, in lockstep with the graph: the sonar return at ``t_k`` is filtered and reaches the
controller, then ``/clock`` moves to ``t_k`` and the controller's timer (on its ticks) sends the
command the plant then holds over ``[t_k, t_k+1)``. A wait that never ends raises
:class:`GraphError` naming what was waited for; another process publishing one of the graph's
own topics raises :class:`ForeignPublisherError`. In lockstep the graph's own topics go from
publisher to subscriber (and recorder) inside the publish call, without the middleware, while
no other subscriber listens (:mod:`auv_plant_sim.graph.delivery`), and the nodes' sim-time
timers are called by the runner (:class:`LockstepTimer`): a step waits for nothing in flight.

Several vehicles (:mod:`auv_plant_sim.graph.fleet`): vehicle ``i`` runs in ``/auv{i+1}`` with seed
``seed + i``; vehicle 1's plant publishes the one ``/clock``, the others follow it, and every
plant is stepped in the same lockstep. :func:`auv_plant_sim.graph.run.run_scenario` runs a
scenario through a graph.
"""

from __future__ import annotations

import functools
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.task import Future

from auv_msgs_util.errors import UserError
from auv_msgs_util.namespaces import namespace_prefix
from auv_msgs_util.ros_domain import describe_foreign, foreign_publishers
from auv_msgs_util.rosbag2_mcap import BagError
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.graph.delivery import deliver_in_process
from auv_plant_sim.graph.fleet import vehicle_namespaces, vehicle_scenarios
from auv_plant_sim.graph.setup import (direct_time_source, graph_topics, make_executor,
                                       node_overrides, owned_topics, to_parameter)
from auv_plant_sim.plant.node import WINDOW_FIELDS, PlantSimNode, flatten_windows
from auv_plant_sim.graph.args import STALL_TIMEOUT_S  # auv-servo run --help shows it
from auv_sonar_servo.range_estimator_node import RangeEstimatorNode
from auv_sonar_servo.sliding_mode_controller_node import SlidingModeControllerNode

__all__ = ['SIDE_NODES_THREAD', 'DIRECT_TIME', 'BRIDGE_TAP', 'RECORDER_DRAIN', 'DIRECT_DELIVERY',
           'STALL_TIMEOUT_S',
           'GraphError',
           'ForeignPublisherError', 'LockstepTimer', 'lockstep_timers',
           'Vehicle', 'Graph']

# True: the recorder and the Foxglove bridge spin their own executor in a thread, so their
# callbacks run while the lockstep loop waits in the middleware (up to 2x the recording run's
# speed with a free core, benchmarks/bench_graph.py). Off: the thread may fall behind the
# loop (seconds of sim time under load), so a full disk would stop the run later than the
# flush bound promises and a lag beyond the queue depth would drop messages.
SIDE_NODES_THREAD = False
# True: on sim time the runner sets every in-process node's time as it publishes /clock
# (graph_setup.direct_time_source) and the bridge forwards the graph's publishers without
# subscribing (FoxgloveBridge.tap). False: the path before (a /clock subscription per node, a
# bridge subscription per watched topic), kept for benchmarks/bench_graph.py and
# bench_foxglove.py, which run both side by side.
DIRECT_TIME = True
BRIDGE_TAP = True
# True: on sim time the recorder is on no executor; the lockstep loop drains its subscriptions
# at the end of each control tick (BagRecorder.drain): the same messages in the same order
# without an executor callback per message, each logged at the first /clock at or after its
# send time (on the executor: at whatever /clock its callback happened to run). False: the
# recorder on the graph's executor (the path before, kept for benchmarks/bench_graph.py).
RECORDER_DRAIN = True
# True: on sim time (with DIRECT_TIME) the graph's own topics reach the graph's own nodes
# and the recorder inside the publisher's call (auv_plant_sim.graph.delivery): each message
# serialized once, and only when the recorder or a subscriber in another process takes it;
# the middleware carries only what another process subscribes to. The lockstep waits for
# nothing in flight. The servo nodes' sim-time timers are then the runner's (LockstepTimer):
# called in node order at each /clock they fall due at, with no executor dispatch per tick;
# the executor serves everything else (services, foreign messages) one event a simulated
# second.
# False: every message through the middleware (the path before, for bench_run_record.py).
DIRECT_DELIVERY = True


@dataclass
class LockstepTimer:
    """A node's sim-time timer run by the lockstep runner (:data:`DIRECT_DELIVERY`): due at
    ``next_ns`` [ns, sim time], every ``period_ns``; a call advances ``next_ns`` as rcl does
    (one period, or past ``now`` when a period was skipped)."""

    period_ns: int
    next_ns: int
    callback: Callable[[], Any]

    def run_due(self, now_ns: int) -> None:
        """Call the callback if due at ``now_ns`` and move to the next call time."""
        if self.next_ns <= now_ns:
            nxt = self.next_ns + self.period_ns
            if nxt < now_ns:
                nxt += (1 + (now_ns - nxt) // self.period_ns) * self.period_ns
            self.next_ns = nxt
            self.callback()


def lockstep_timers(nodes: list[Any]) -> list[LockstepTimer]:
    """Take the sim-time timers of ``nodes`` (on the node's own clock, ROS time active, not
    cancelled) out of rclpy into :class:`LockstepTimer` s, in node and creation order; the
    rclpy timers are destroyed, so no executor calls them too."""
    timers = []
    for node in nodes:
        clock = node.get_clock()
        if not clock.ros_time_is_active:
            continue
        now = clock.now().nanoseconds
        for timer in list(node.timers):
            if timer.clock is clock and not timer.is_canceled():
                until = timer.time_until_next_call()
                timers.append(LockstepTimer(int(timer.timer_period_ns), now + int(until),
                                            timer.callback))
                node.destroy_timer(timer)
    return timers


class GraphError(RuntimeError):
    """The graph stopped making progress (a bug or a starved executor), with what was waited for."""


class ForeignPublisherError(GraphError):
    """Another process publishes one of the graph's own topics on the graph's domain."""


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
    seed ``seed + i`` (:mod:`auv_plant_sim.graph.fleet`); on sim time only vehicle 1's plant
    publishes ``/clock`` and the runner steps every plant in the one lockstep. ``plant``,
    ``estimator``, ``controller`` are vehicle 1's nodes; ``nodes`` holds every node by name
    (``auv2/plant_sim`` ... when namespaced).
    """

    def __init__(self, scenario: Scenario, *, context: Context, sim_time: bool = True,
                 executor: str = 'events', record_dir: Path | None = None,
                 vehicles: int | None = None,
                 foxglove: tuple[str, int] | tuple[str, int, float] | None = None,
                 shared_domain: bool = False) -> None:
        self.scenario = scenario
        # on a shared domain or with a live view, what comes from outside (parameter sets,
        # lifecycle calls, /setpoint) is served every control tick, else once a simulated
        # second (step_sim)
        self.outside_every_tick = shared_domain or foxglove is not None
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
        # the graph's own topics delivered in-process (DIRECT_DELIVERY), the recorder fed
        self.direct = sim_time and DIRECT_DELIVERY and DIRECT_TIME and RECORDER_DRAIN
        if record_dir is not None:
            from auv_msgs_util.recorder import BagRecorder
            self.recorder = BagRecorder(
                record_dir, topics=list(self.topics), context=context,
                message_info=(executor != 'events'),
                fed_topics=self.owned_topics if self.direct else (),
                parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
        self.stall_timeout_s = STALL_TIMEOUT_S
        self.bridge = None
        if foxglove is not None:   # live view (auv_msgs_util.foxglove_bridge), same context
            from auv_msgs_util.foxglove_bridge import FoxgloveBridge
            from auv_msgs_util.foxglove_channels import DEFAULT_MAX_RATE_HZ
            self.bridge = FoxgloveBridge(
                host=foxglove[0], port=foxglove[1], context=context,
                max_rate_hz=foxglove[2] if len(foxglove) > 2 else DEFAULT_MAX_RATE_HZ,
                parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
        if sim_time and DIRECT_TIME:   # the runner sets every in-process node's time
            for node in self.all_nodes():
                listener = direct_time_source(node) if node is not self.plant else None
                if listener is not None:
                    self.plant.clock_listeners.append(listener)
        # the servo nodes' sim-time timers, run by step_sim (DIRECT_DELIVERY)
        self.timers: list[LockstepTimer] = []
        if self.direct:
            recorder = self.recorder
            deliver_in_process(self.nodes.values(), self.owned_topics,
                               recorder.fed_queue if recorder is not None else lambda t: None)
            self.timers = lockstep_timers(list(self.nodes.values()))
        if self.bridge is not None:   # after delivery: the bridge wraps the delivering publish
            for pub in [p for n in self.nodes.values() for p in n.publishers]:
                if BRIDGE_TAP and pub.topic_name in self.owned_topics:
                    self.bridge.tap(pub)   # no subscription in this process: forwarded as sent
        self.executor = make_executor(executor, context)
        # the recorder drained by step_sim, on no executor (RECORDER_DRAIN)
        self.drained = self.recorder if (sim_time and RECORDER_DRAIN) else None
        side = [n for n in (self.recorder, self.bridge) if n is not None and n is not self.drained]
        for node in self.all_nodes():
            if node is not self.drained and (node not in side or not SIDE_NODES_THREAD):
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
        results = node.set_parameters([to_parameter(k, v) for k, v in values.items()])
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
                    [to_parameter(k, v) for k, v in ctl.items()])
                if not result.successful:
                    raise UserError(f'{prefix}sliding_mode_controller: {result.reason}')

    def step_sim(self) -> None:
        """Advance the graph by one plant period in lockstep (sim-time mode): every vehicle's
        sonar return reaches its estimator and the estimate its controller, then vehicle 1's
        plant moves the one ``/clock`` and every plant gets its command."""
        clock = self.plant
        # the returns sent at this step: one on a sonar tick, any number (or none) with latency
        before = [(v.plant.published['/sonar/range'], v.estimator.received)
                  for v in self.vehicles]
        for v in self.vehicles:
            v.plant.publish_sensors()
        due, handled = [], []
        for v, (sent, received) in zip(self.vehicles, before):
            if v.plant.published['/sonar/range'] > sent:
                due.append(v)
                handled.append(received + v.plant.published['/sonar/range'] - sent)
        # Each wait is entered only when its message has not arrived yet (the condition and
        # the message naming the wait cost a call and a string per step otherwise).
        for v, count in zip(due, handled):
            est, ctl = v.estimator, v.controller
            if est.received < count:
                self.spin_until(lambda: est.received >= count,
                                'the sonar return at the estimator' + self._where(v))
            if ctl.estimates_received < est.published:
                self.spin_until(lambda: ctl.estimates_received >= est.published,
                                'the estimate at the controller' + self._where(v))
        control_tick = clock.step_count > 0 and clock.step_count % self.control_div == 0
        if control_tick:
            # /clock moves one control period (the fastest timer in the graph) at a time, so
            # no timer is ever skipped; the controllers' timers then send their commands.
            commands = [v.plant.commands_received + 1 for v in self.vehicles]
            if self.timers and (self.outside_every_tick
                                or clock.step_count % self._spin_div == 0):
                # what came from outside the lockstep (services, foreign messages): one event
                # a simulated second in a private domain (a spin yields the CPU: 0.1-1.5 ms of
                # wall time, often more than the tick's own work), every control tick where
                # someone may call in (shared domain, live view)
                self.executor.spin_once(timeout_sec=0.0)
            clock.publish_clock_now()
            now_ns = clock.sim_time_ns
            for timer in self.timers:     # the controllers' commands are sent here
                timer.run_due(now_ns)
            for v, count in zip(self.vehicles, commands):
                plant = v.plant
                if plant.commands_received < count:
                    self.spin_until(lambda: plant.commands_received >= count,
                                    'the propeller command at the plant' + self._where(v))
        if self.drained is not None and (control_tick or clock.step_count == 0):
            # everything sent up to this /clock (t = 0: the runner's first), logged at it:
            # never before its send time and less than one control period after it
            self.drained.drain()
        # Between control ticks nothing the plant needs is in flight; queued messages (for
        # the recorder, diagnostics) are served by the next spin.
        for v in self.vehicles:
            plant = v.plant
            plant.integrate()
            plant.sim_time_ns = int(round(plant.step_count * plant.dt * 1e9))

    def _where(self, vehicle: Vehicle) -> str:
        return '' if vehicle.namespace == '/' else f' of {vehicle.namespace}'

    @functools.cached_property
    def _spin_div(self) -> int:
        # plant steps between the executor spins of a direct-delivery lockstep: the control
        # ticks of about one simulated second (a multiple of control_div)
        return self.control_div * max(1, int(round(self.scenario.control_rate_hz)))

    @functools.cached_property
    def control_div(self) -> int:
        """Plant steps per control period (computed once: the scenario is fixed at start-up
        and the lockstep loop asks every step)."""
        return self.scenario.control_div

    def close(self) -> None:
        """Finish the recording and destroy the nodes."""
        if self.recorder is not None:
            # let in-flight messages reach the recorder before closing the bag
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                self.executor.spin_once(timeout_sec=0.02)
                if self.drained is not None:
                    self.drained.drain()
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

