"""Scenarios the tests share (not shipped in any package), one copy each."""

from __future__ import annotations

from typing import Any

from auv_plant_sim.scenario.model import Scenario, load_scenario


def quiet_scenario(**changes: Any) -> Scenario:
    """The paper step (``paper_step``) without sonar noise (deterministic analytic steady
    states), with the fields in ``changes`` replaced."""
    sc = load_scenario('paper_step')
    return sc.replace(sonar=sc.sonar.replace(noise_model='none', noise_amplitude=0.0), **changes)


def run_graph(sc: Scenario, bag: Any = None, **kw: Any) -> Any:
    """``sc`` through the node graph in an rclpy Context of its own (shut down after it),
    recorded to ``bag`` if given; the :class:`~auv_plant_sim.graph.run.RunResult` (``kw`` goes
    to :func:`~auv_plant_sim.graph.run.run_scenario`)."""
    import rclpy
    from rclpy.context import Context

    from auv_plant_sim.graph.run import run_scenario

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        return run_scenario(sc, context=ctx, record_dir=bag, **kw)
    finally:
        rclpy.try_shutdown(context=ctx)


def estimator_node_values(sc: Scenario) -> dict[str, Any]:
    """The range_estimator parameters the graph starts the node with for ``sc`` (what
    ``auv-servo reestimate`` takes to re-run the same estimator)."""
    from auv_sonar_servo.estimator_pipeline import FILTER_FIELDS
    from auv_sonar_servo.range_estimator_node import PARAMS

    values = {p.name: p.default for p in PARAMS}
    values.update({k: getattr(sc.estimator, k) for k in FILTER_FIELDS})
    values['max_range_variance'] = sc.estimator.max_variance[0]
    values['coast_timeout_s'] = sc.coast_timeout_s
    return values


def run_recorded(bag: Any, duration_s: float = 6.0, **kw: Any) -> tuple[Any, dict[str, list]]:
    """``sonar_spikes`` for ``duration_s`` through the node graph in a Context of its own,
    recorded to ``bag``: the run's result and the bag's messages by topic, in file order
    (``kw`` goes to :func:`~auv_plant_sim.graph.run.run_scenario`)."""
    from auv_msgs_util.rosbag2_mcap import iter_messages

    result = run_graph(load_scenario('sonar_spikes').replace(duration_s=duration_s), bag, **kw)
    by_topic: dict[str, list] = {}
    for m in iter_messages(bag):
        by_topic.setdefault(m.topic, []).append(m)
    return result, by_topic
