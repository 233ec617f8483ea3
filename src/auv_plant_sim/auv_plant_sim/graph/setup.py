"""What the node graph of ``auv-servo run`` is made of: its topics, the parameter overrides
that make each node run a scenario, and the executor kinds (:mod:`auv_plant_sim.graph.graph`)."""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from auv_msgs_util.errors import UserError
from auv_msgs_util.namespaces import topic_in
from auv_sonar_servo.topics import GLOBAL_TOPICS, VEHICLE_TOPICS
from auv_msgs_util.rclpy_compat import detach_clock_subscription
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.plant.node import PLANT_FIELDS, SONAR_FIELDS, WINDOW_FIELDS, flatten_windows
from auv_sonar_servo.range_estimator_node import FILTER_FIELDS
from auv_sonar_servo.sliding_mode_controller_node import LAW_FIELDS

__all__ = ['GRAPH_TOPICS', 'OWNED_TOPICS', 'graph_topics', 'owned_topics', 'to_parameter',
           'node_overrides', 'make_executor', 'direct_time_source']

#: Every topic of a one-vehicle graph (the servo's topic list in the root namespace).
GRAPH_TOPICS = tuple(topic_in('/', t) for t in VEHICLE_TOPICS) + GLOBAL_TOPICS
#: Topics only the graph may publish (``/setpoint`` is the user's input).
OWNED_TOPICS = tuple(t for t in GRAPH_TOPICS if t != '/setpoint')


def graph_topics(namespaces: list[str]) -> tuple[str, ...]:
    """Every topic of a graph of vehicles in ``namespaces`` (``['/']``: :data:`GRAPH_TOPICS`):
    each vehicle's relative topics in its namespace, then ``/clock`` and ``/diagnostics``."""
    return tuple(topic_in(ns, t) for ns in namespaces for t in VEHICLE_TOPICS) + GLOBAL_TOPICS


def owned_topics(namespaces: list[str]) -> tuple[str, ...]:
    """The topics of :func:`graph_topics` only the graph may publish (not the setpoints)."""
    return tuple(t for t in graph_topics(namespaces) if not t.endswith('/setpoint'))


def to_parameter(name: str, value: Any) -> Parameter:
    """``Parameter(name, value)`` with a numpy scalar as the Python one and +-inf as +-1e6."""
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
    plant = [to_parameter(k, getattr(scenario.plant, k)) for k in PLANT_FIELDS]
    plant += [to_parameter(k, getattr(scenario.sonar, k)) for k in SONAR_FIELDS]
    plant += [to_parameter(k, flatten_windows(getattr(scenario.sonar, k)))
              for k in WINDOW_FIELDS]
    plant += [to_parameter('plant_rate_hz', float(scenario.plant_rate_hz)),
              to_parameter('sonar_rate_hz', float(scenario.sonar_rate_hz)),
              to_parameter('truth_rate_hz', float(scenario.truth_rate_hz)),
              to_parameter('seed', int(scenario.seed)),
              to_parameter('initial_position', float(scenario.initial_position_m)),
              to_parameter('publish_clock', sim_time and clock_owner),
              to_parameter('command_timeout_s', float(scenario.command_timeout_s)),
              to_parameter('sim_speed', 1.0)]
    if sim_time and not clock_owner:
        plant.append(Parameter('use_sim_time', value=True))
    est = [to_parameter(k, getattr(scenario.estimator, k)) for k in FILTER_FIELDS]
    est.append(to_parameter('max_range_variance', scenario.estimator.max_variance[0]))
    est.append(to_parameter('coast_timeout_s', float(scenario.coast_timeout_s)))
    ctl = [to_parameter(k, getattr(scenario.controller, k)) for k in LAW_FIELDS]
    ctl += [to_parameter('setpoint', float(scenario.setpoint_m)),
            to_parameter('estimate_timeout_s', float(scenario.estimate_timeout_s)),
            to_parameter('control_rate_hz', float(scenario.control_rate_hz))]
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



def direct_time_source(node: Any) -> Callable[[Any], None] | None:
    """Let an in-process runner set ``node``'s simulated time instead of ``/clock``.

    Drops the ``/clock`` subscription of the node's rclpy ``TimeSource`` and returns that
    source's own ``clock_callback`` (rosgraph_msgs/Clock -> every clock of the node, its timers
    woken as on a ``/clock`` delivery); ``None`` when the node is not on sim time. The lockstep
    runner hands it each ``/clock`` it publishes (``PlantSimNode.clock_listeners``), so a
    tick costs no middleware delivery and executor callback per node; ``/clock`` is still
    published for every other subscriber (recorder, bridge, other processes). A node whose
    time source has no subscription is left alone
    (:func:`auv_msgs_util.rclpy_compat.detach_clock_subscription`).
    """
    source = detach_clock_subscription(node)
    if source is None:
        return None
    callback: Callable[[Any], None] = source.clock_callback
    return callback
