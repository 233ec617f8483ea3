"""The plant's ``clock_rate_hz``: /clock every that many plant periods, not every step."""

from __future__ import annotations

import pytest
from rclpy.parameter import Parameter

from auv_msgs_util.errors import UserError
from auv_plant_sim.plant.node import PlantSimNode

pytestmark = pytest.mark.graph


def _plant(context, **params):
    overrides = [Parameter('publish_clock', value=True), Parameter('sim_speed', value=0.0)]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return PlantSimNode(context=context, parameter_overrides=overrides)


@pytest.mark.parametrize('clock_hz, expected', [(0.0, 20), (20.0, 4), (100.0, 20)])
def test_clock_published_at_its_rate_and_the_plant_steps_every_period(context, clock_hz,
                                                                      expected):
    plant = _plant(context, plant_rate_hz=100.0, clock_rate_hz=clock_hz)
    try:
        plant.timer.cancel()
        stamps = []
        plant.clock_listeners.append(lambda m: stamps.append(
            m.clock.sec * 10**9 + m.clock.nanosec))
        for _ in range(20):
            plant.advance()
        assert plant.step_count == 20 and plant.sim_time_ns == 200_000_000
        assert plant.published['/clock'] == expected == len(stamps)
        period_ns = 10**9 // int(clock_hz or 100)
        assert stamps == [k * period_ns for k in range(expected)]
    finally:
        plant.destroy_node()


def test_clock_rate_must_divide_the_plant_rate(context):
    with pytest.raises(UserError, match=r'^clock_rate_hz = 30.0 is not allowed: must divide'):
        _plant(context, plant_rate_hz=100.0, clock_rate_hz=30.0)
