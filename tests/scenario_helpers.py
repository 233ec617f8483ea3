"""Scenarios the tests share (not shipped in any package), one copy each."""

from __future__ import annotations

from typing import Any

from auv_plant_sim.closed_loop import Scenario, load_scenario


def quiet_scenario(**changes: Any) -> Scenario:
    """The paper step (``paper_step``) without sonar noise (deterministic analytic steady
    states), with the fields in ``changes`` replaced."""
    sc = load_scenario('paper_step')
    return sc.replace(sonar=sc.sonar.replace(noise_model='none', noise_amplitude=0.0), **changes)


def run_recorded(bag: Any, duration_s: float = 6.0, **kw: Any) -> tuple[Any, dict[str, list]]:
    """``sonar_spikes`` for ``duration_s`` through the node graph in a Context of its own,
    recorded to ``bag``: the run's result and the bag's messages by topic, in file order
    (``kw`` goes to :func:`~auv_plant_sim.run_graph.run_scenario`)."""
    import rclpy
    from rclpy.context import Context

    from auv_msgs_util.rosbag2_mcap import iter_messages
    from auv_plant_sim.run_graph import run_scenario

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        sc = load_scenario('sonar_spikes').replace(duration_s=duration_s)
        result = run_scenario(sc, context=ctx, record_dir=bag, **kw)
    finally:
        rclpy.try_shutdown(context=ctx)
    by_topic: dict[str, list] = {}
    for m in iter_messages(bag):
        by_topic.setdefault(m.topic, []).append(m)
    return result, by_topic
