"""Run a scenario through the node graph (:class:`~auv_plant_sim.graph.graph.Graph`) and collect
histories and metrics: the engine of ``auv-servo run`` (command line:
:mod:`auv_plant_sim.graph.cli`).

On sim time (the default) the runner steps the graph in lockstep, so a run is as fast as the
middleware allows and repeatable; ``realtime`` runs every node on the wall clock instead.

Isolation: the caller picks the ROS domain (``auv-servo run`` leases one of its own by default,
:mod:`auv_msgs_util.ros_domain`); on a ``shared_domain`` a foreign publisher on one of the
graph's topics stops the run with a one-line error rather than being mixed in.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions

from auv_plant_sim.metrics.schema import schema_metrics
from auv_plant_sim.metrics.step import setpoint_changes
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.metrics.run import scenario_metrics
from auv_plant_sim.graph.args import DISCOVERY_WAIT_S
from auv_plant_sim.graph.graph import STALL_TIMEOUT_S, Graph, Vehicle
from auv_plant_sim.sim.tick import event_due

__all__ = ['DISCOVERY_WAIT_S', 'RunResult', 'run_scenario', 'vehicle_metrics']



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


def run_scenario(scenario: Scenario, *, duration_s: float | None = None,
                 context: Context | None = None, realtime: bool = False,
                 executor: str = 'events', record_dir: Path | None = None,
                 progress: Callable[[float], None] | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 stop_reason: Callable[[], str | None] | None = None,
                 domain_id: int | None = None, shared_domain: bool = False,
                 stall_timeout_s: float = STALL_TIMEOUT_S,
                 discovery_wait_s: float = DISCOVERY_WAIT_S,
                 vehicles: int | None = None,
                 foxglove: tuple[str, int] | tuple[str, int, float] | None = None
                 ) -> RunResult:
    """Run ``scenario`` through the node graph and return histories and metrics.

    ``vehicles`` (default: the scenario's ``vehicles`` key) > 1 runs that many vehicles in
    ``/auv1`` ... in one graph (:class:`Graph`); ``metrics['vehicles']`` lists each vehicle's
    metrics (the top-level keys are vehicle 1's) and the bag holds all of them.

    The run ends early, with metrics of the part that ran (``stopped_early``,
    ``stop_reason``), when ``should_stop()`` returns true (``stop_reason()`` names why) or
    when the recording fails (disk full: ``metrics['recording']['complete']`` is false).

    ``domain_id`` is the ROS domain of the context created here (``ROS_DOMAIN_ID`` when None;
    ignored with ``context``). The graph checks for foreign publishers on its topics before it
    returns; on a ``shared_domain`` also for ``discovery_wait_s`` [s, wall] before the first
    step (:data:`DISCOVERY_WAIT_S` by default; it ends at the first foreign publisher found)
    and every simulated second. Raises GraphError (ForeignPublisherError) when the graph
    stalls for ``stall_timeout_s`` [s, wall] or meets a foreign publisher; the bag is closed
    with everything recorded up to then.

    ``foxglove=(host, port[, max_rate_hz])`` serves the graph live over the Foxglove WebSocket
    protocol.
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
                      foxglove=foxglove, shared_domain=shared_domain)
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
    est: list[list[float]] = [[] for _ in graph.vehicles]
    pending = sorted(scenario.events, key=lambda e: e['t'])

    def sample(elapsed: float) -> None:
        # scenario events fall due on the run's own time axis, in both modes
        while pending and event_due(pending[0]['t'], elapsed):
            graph.apply_event(pending.pop(0))
        t.append(elapsed)
        for i, v in enumerate(graph.vehicles):
            x[i].append(v.plant.position - v.plant.sonar.params.target_position)
            n[i].append(v.plant.active_command())
            sp[i].append(v.controller.setpoint)
            last = v.controller.estimate     # the last estimate received, target frame
            est[i].append(math.nan if last is None else last[1])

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
            graph.watch_for_foreign(discovery_wait_s)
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
    per_vehicle = [vehicle_metrics(v, t_arr, np.asarray(xi), np.asarray(ni), np.asarray(si),
                                   np.asarray(ei))
                   for v, xi, ni, si, ei in zip(graph.vehicles, x, n, sp, est)]
    run: dict[str, Any] = {
        'wall_time_s': wall,
        'real_time_factor': per_vehicle[0]['duration_s'] / wall if wall > 0 else math.inf,
        'mode': 'realtime' if realtime else 'sim_time',
        'executor': executor,
        'stopped_early': bool(stop_why),
        'stop_reason': stop_why[0] if stop_why else None,
        'ros_domain_id': domain,
        'vehicles': per_vehicle,
    }
    if recorder is not None:
        run['recording'] = recorder.recording_status()
    metrics = schema_metrics('run', per_vehicle[0], **run)
    return RunResult(t_arr, np.asarray(x[0]), np.asarray(n[0]), np.asarray(sp[0]), metrics,
                     published, record_dir, vehicle_x=[np.asarray(xi) for xi in x],
                     vehicle_n=[np.asarray(ni) for ni in n],
                     vehicle_setpoint=[np.asarray(si) for si in sp])


def vehicle_metrics(vehicle: Vehicle, t: np.ndarray, x: np.ndarray, n: np.ndarray,
                    setpoint: np.ndarray, estimate: np.ndarray | None = None
                    ) -> dict[str, Any]:
    """One vehicle's metrics of a run (the per-vehicle keys of ``metrics.json``, by the names
    of the run-metrics schema, :mod:`auv_plant_sim.metrics.schema`).

    Step metrics per setpoint segment (``segments``, :func:`~auv_plant_sim.metrics.step.
    segment_metrics`) from the setpoint the controller held at each sample: scenario events,
    ``ros2 param set`` and ``/setpoint`` alike; the top-level overshoot is the largest segment's,
    the IAE their sum, the settling time the last segment's from its start.
    """
    sc = vehicle.scenario
    # each sample is taken before the plant step: the command and the estimate there are
    # the previous plant tick's (sample_delay=1)
    m = scenario_metrics(sc, t, x, setpoints=setpoint_changes(t, setpoint), command=n,
                         estimate=estimate, sample_delay=1)
    return schema_metrics(
        'run', m, scenario=sc.name, namespace=vehicle.namespace, seed=int(sc.seed),
        # the statuses the node emitted, one per return (auv_sonar_servo.return_counts)
        estimator_counts=vehicle.estimator.return_counts,
        failsafe_cycles=vehicle.controller.failsafe_cycles,
        estimator_screened=vehicle.estimator.screened,
        estimator_faults=vehicle.estimator.faults)

