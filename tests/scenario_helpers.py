"""Scenarios the tests share (not shipped in any package), one copy each."""

from __future__ import annotations

from typing import Any

from auv_plant_sim.closed_loop import Scenario, load_scenario


def quiet_scenario(**changes: Any) -> Scenario:
    """The paper step (``paper_step``) without sonar noise (deterministic analytic steady
    states), with the fields in ``changes`` replaced."""
    sc = load_scenario('paper_step')
    return sc.replace(sonar=sc.sonar.replace(noise_model='none', noise_amplitude=0.0), **changes)
