"""``auv-servo run``: the whole node graph in one process, on one executor.

On sim time (the default) the plant owns ``/clock`` and the runner steps it one plant period at
a time, in lockstep with the graph: the sonar return at ``t_k`` is filtered and reaches the
controller, then ``/clock`` moves to ``t_k`` and the controller's timer (on its ticks) sends the
command the plant then holds over ``[t_k, t_k+1)``. So a run is as fast as the middleware
allows and repeatable. ``--realtime`` runs every node on the wall clock instead.
"""

from __future__ import annotations

import argparse
import json
import math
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

from auv_msgs_util.metrics import format_settling, step_response_metrics
from auv_msgs_util.rosbag2_mcap import BagError, prepare_bag_dir
from auv_msgs_util.stop_signals import EXIT_INCOMPLETE, StopSignals
from auv_plant_sim.plant_sim_node import (PLANT_FIELDS, SONAR_FIELDS, WINDOW_FIELDS,
                                          PlantSimNode, flatten_windows)
from auv_sonar_servo.closed_loop import Scenario, available_scenarios, load_scenario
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
                '/range_estimate', '/controller/state', '/diagnostics', '/setpoint', '/clock')


class GraphError(RuntimeError):
    """The graph stopped making progress (a bug or a starved executor), with what was waited for."""


def _param(name: str, value: Any) -> Parameter:
    if isinstance(value, (np.floating, np.integer)):
        value = value.item()
    if isinstance(value, float) and math.isinf(value):
        value = 1e6 if value > 0 else -1e6
    return Parameter(name, value=value)


def node_overrides(scenario: Scenario, *, sim_time: bool) -> dict[str, list[Parameter]]:
    """Parameter overrides of each node that make the graph run ``scenario``."""
    if scenario.estimator is None:
        raise ValueError(f'scenario {scenario.name!r} feeds perfect state (estimator: perfect); '
                         'the node graph needs an estimator section')
    plant = [_param(k, getattr(scenario.plant, k)) for k in PLANT_FIELDS]
    plant += [_param(k, getattr(scenario.sonar, k)) for k in SONAR_FIELDS]
    plant += [_param(k, flatten_windows(getattr(scenario.sonar, k))) for k in WINDOW_FIELDS]
    plant += [_param('plant_rate_hz', float(scenario.plant_rate_hz)),
              _param('sonar_rate_hz', float(scenario.sonar_rate_hz)),
              _param('truth_rate_hz', float(scenario.truth_rate_hz)),
              _param('seed', int(scenario.seed)),
              _param('initial_position', float(scenario.initial_position_m)),
              _param('publish_clock', sim_time),
              _param('sim_speed', 1.0)]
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
    raise ValueError(f"executor = {kind!r} is not allowed: must be 'events' or 'single'")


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


class Graph:
    """The three nodes of the servo loop (plus an optional recorder) on one executor."""

    def __init__(self, scenario: Scenario, *, context: Context, sim_time: bool = True,
                 executor: str = 'events', record_dir: Path | None = None,
                 foxglove: tuple[str, int] | None = None) -> None:
        self.scenario = scenario
        self.context = context
        self.sim_time = sim_time
        overrides = node_overrides(scenario, sim_time=sim_time)
        kw = dict(context=context)
        self.plant = PlantSimNode(parameter_overrides=overrides['plant_sim'], **kw)
        self.estimator = RangeEstimatorNode(parameter_overrides=overrides['range_estimator'],
                                            **kw)
        self.controller = SlidingModeControllerNode(
            parameter_overrides=overrides['sliding_mode_controller'], **kw)
        if sim_time:
            self.plant.timer.cancel()  # the runner steps the plant in lockstep instead
        self.nodes = {'plant_sim': self.plant, 'range_estimator': self.estimator,
                      'sliding_mode_controller': self.controller}
        self.recorder = None
        if record_dir is not None:
            from auv_msgs_util.recorder import BagRecorder
            self.recorder = BagRecorder(
                record_dir, topics=list(GRAPH_TOPICS), context=context,
                message_info=(executor != 'events'),
                parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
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
            self._wait_for_recorder()

    def _spin_side(self) -> None:
        never = Future()
        try:
            while not self._side_stop.is_set():
                self._side_executor.spin_until_future_complete(never, timeout_sec=0.02)
        except BaseException as exc:  # noqa: BLE001 - a bug: raised again by close()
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
                      if pub.topic_name in GRAPH_TOPICS]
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

    def spin_until(self, condition: Callable[[], bool], what: str, timeout_s: float = 5.0) -> None:
        """Spin the executor until ``condition()`` holds, or raise GraphError after timeout."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise GraphError(f'graph stalled: waited {timeout_s} s for {what}')
            self.executor.spin_once(timeout_sec=0.01)

    def set_parameters(self, node_name: str, values: dict[str, Any]) -> None:
        """Set parameters on a node through its validated path; raise ValueError if refused."""
        node = self.nodes[node_name]
        results = node.set_parameters([_param(k, v) for k, v in values.items()])
        for (name, _), result in zip(values.items(), results):
            if not result.successful:
                raise ValueError(f'{node_name}.{name}: {result.reason}')

    def apply_event(self, event: dict[str, Any]) -> None:
        """Apply a scenario event ``{'t': s, '<section>': {name: value}}`` through the nodes'
        validated parameter path (windows flattened to the parameters' form)."""
        sections = {'plant': 'plant_sim', 'sonar': 'plant_sim', 'estimator': 'range_estimator',
                    'controller': 'sliding_mode_controller'}
        for section, values in event.items():
            if section in sections and section != 'controller':
                self.set_parameters(sections[section], {
                    name: flatten_windows(v) if name in WINDOW_FIELDS else v
                    for name, v in values.items()})
        # controller fields and the setpoint in one atomic set: a stand-off interval and a
        # setpoint changed together are checked together (as Scenario checks them)
        ctl = dict(event.get('controller', {}))
        if 'setpoint_m' in event:
            ctl['setpoint'] = float(event['setpoint_m'])
        if ctl:
            result = self.nodes['sliding_mode_controller'].set_parameters_atomically(
                [_param(k, v) for k, v in ctl.items()])
            if not result.successful:
                raise ValueError(f'sliding_mode_controller: {result.reason}')

    def step_sim(self) -> None:
        """Advance the graph by one plant period in lockstep (sim-time mode)."""
        plant, est, ctl = self.plant, self.estimator, self.controller
        if plant.step_count % plant.sonar_div == 0:
            handled = est.received + 1
            plant.publish_sensors()
            self.spin_until(lambda: est.received >= handled, 'the sonar return at the estimator')
            self.spin_until(lambda: ctl.estimates_received >= est.published,
                            'the estimate at the controller')
        else:
            plant.publish_sensors()
        control_tick = plant.step_count > 0 and plant.step_count % self.control_div == 0
        if control_tick:
            # /clock moves one control period (the fastest timer in the graph) at a time, so
            # no timer is ever skipped; the controller's timer then sends its command.
            commands = plant.commands_received + 1
            plant.publish_clock_now()
            self.spin_until(lambda: plant.commands_received >= commands,
                            'the propeller command at the plant')
        # Between control ticks nothing the plant needs is in flight; queued messages (for
        # the recorder, diagnostics) are served by the next spin.
        plant.integrate()
        plant.sim_time_ns = int(round(plant.step_count * plant.dt * 1e9))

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
                 foxglove: tuple[str, int] | None = None) -> RunResult:
    """Run ``scenario`` through the node graph and return histories and metrics.

    The run ends early, with metrics of the part that ran (``stopped_early``,
    ``stop_reason``), when ``should_stop()`` returns true (``stop_reason()`` names why) or
    when the recording fails (disk full: ``metrics['recording']['complete']`` is false).
    ``foxglove=(host, port)`` serves the graph live over the Foxglove WebSocket protocol.
    """
    own_context = context is None
    if own_context:
        context = Context()
        # signals are the caller's (auv_msgs_util.stop_signals), not rclpy's
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    duration = scenario.duration_s if duration_s is None else duration_s
    try:
        graph = Graph(scenario, context=context, sim_time=not realtime, executor=executor,
                      record_dir=record_dir, foxglove=foxglove)
    except BaseException:
        if own_context:
            rclpy.try_shutdown(context=context)
        raise
    plant = graph.plant
    steps = int(round(duration * scenario.plant_rate_hz))
    target = plant.sonar.params.target_position
    t, x, n, sp = [], [], [], []
    pending = sorted(scenario.events, key=lambda e: e['t'])

    def sample(elapsed: float) -> None:
        # scenario events fall due on the run's own time axis, in both modes
        while pending and pending[0]['t'] <= elapsed + 1e-12:
            graph.apply_event(pending.pop(0))
        t.append(elapsed)
        x.append(plant.position - plant.sonar.params.target_position)
        n.append(plant._active_command())
        sp.append(graph.controller.setpoint)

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
        if not realtime:
            plant.publish_clock_now()
            for k in range(steps + 1):
                sample(plant.sim_time_s)
                if k == steps or stopping():
                    break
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
                if elapsed >= duration or stopping():
                    break
    finally:
        wall = time.perf_counter() - wall0
        published = dict(plant.published)
        graph.close()
        if own_context:
            rclpy.try_shutdown(context=context)
    t_arr, x_arr, n_arr = np.asarray(t), np.asarray(x), np.asarray(n)
    m = step_response_metrics(t_arr, x_arr, float(sp[-1]),
                              scenario.initial_position_m - target, command=n_arr,
                              noise_std=math.sqrt(plant.sonar.params.noise_variance))
    metrics = {
        'scenario': scenario.name,
        'final_error_m': m['final_error'],
        'overshoot_m': m['overshoot'],
        'settling_time_s': m['settling_time_s'],
        'settling_band_m': m['settling_band'],
        'settling_band_rule': m['settling_band_rule'],
        'iae_m_s': m['iae'],
        'late_p2p_m': m['late_p2p'],
        'late_propeller_std_rad_s': m['late_command_std'],
        'duration_s': m['duration_s'],
        'wall_time_s': wall,
        'real_time_factor': m['duration_s'] / wall if wall > 0 else math.inf,
        'mode': 'realtime' if realtime else 'sim_time',
        'executor': executor,
        'estimator_counts': {k: int(v) for k, v in graph.estimator.estimator.counts.items()},
        'failsafe_cycles': graph.controller.failsafe_cycles,
        'stopped_early': bool(stop_why),
        'stop_reason': stop_why[0] if stop_why else None,
    }
    if recorder is not None:
        metrics['recording'] = recorder.recording_status()
    return RunResult(t_arr, x_arr, n_arr, np.asarray(sp), metrics, published, record_dir)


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
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f'{key:<{width}}  {value}')


def run(args: argparse.Namespace) -> int:
    """``auv-servo run``."""
    scenario = load_scenario(args.scenario)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise ValueError(f'--duration = {args.duration} is not allowed: must be > 0 (s)')
    foxglove = None
    if getattr(args, 'foxglove', False):
        from auv_msgs_util.foxglove_bridge import check_port
        if check_port(args.port):
            raise ValueError(check_port(args.port))
        foxglove = (args.host, args.port)
    out: Path = args.out
    bag = None if args.no_record else out / 'bag'
    if bag is not None:
        try:
            prepare_bag_dir(bag, overwrite=args.overwrite)
        except BagError as exc:
            raise ValueError(str(exc)) from None
    out.mkdir(parents=True, exist_ok=True)

    def progress(fraction: float) -> None:
        print(f'\r  running {scenario.name}: {100 * fraction:5.1f} %', end='', file=sys.stderr,
              flush=True)

    with StopSignals() as stop:
        try:
            result = run_scenario(scenario, duration_s=args.duration, realtime=args.realtime,
                                  executor=args.executor, record_dir=bag,
                                  progress=progress if sys.stderr.isatty() else None,
                                  should_stop=stop, stop_reason=lambda: stop.name,
                                  foxglove=foxglove)
        except BagError as exc:   # the bag cannot even be started (e.g. disk already full)
            print(f'auv-servo: error: cannot record: {exc}', file=sys.stderr)
            return EXIT_INCOMPLETE
        if sys.stderr.isatty():
            print(file=sys.stderr)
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
