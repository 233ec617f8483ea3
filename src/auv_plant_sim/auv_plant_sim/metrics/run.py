"""Step metrics of a scenario's run: the one call of the step-response rules that ``auv-servo run``,
sweeps and the paper tools share."""

from __future__ import annotations

from typing import Any

import numpy as np

from auv_plant_sim.metrics.schema import LATE_WINDOW_S
from auv_plant_sim.metrics.step import Setpoints, step_response_metrics
from auv_plant_sim.scenario.model import Scenario


def scenario_metrics(sc: Scenario, t: np.ndarray, x: np.ndarray, *,
                     setpoints: Setpoints | None = None, command: np.ndarray | None = None,
                     late_window: float = LATE_WINDOW_S) -> dict[str, Any]:
    """Step metrics of a run of ``sc``: the one call of
    :func:`~auv_plant_sim.metrics.step.step_response_metrics` that ``auv-servo run``, sweeps and
    the paper tools share, per setpoint segment, with the noise-floor settling band (SI; the
    tools name them by :func:`~auv_plant_sim.metrics.schema.schema_metrics`).

    Parameters
    ----------
    sc : Scenario
        The scenario run: its initial target-frame position, its position noise (the band's
        floor, :attr:`Scenario.position_noise_std`) and, unless ``setpoints`` is given, its
        setpoint history (:attr:`Scenario.setpoint_history`).
    t : numpy.ndarray, shape (T,)
        Sample times [s] from 0.
    x : numpy.ndarray, shape (T,) or (..., T)
        Target-frame position [m] (a batch of runs along the leading axes).
    setpoints : sequence of (float, float), optional
        ``(t_start_s, setpoint_m)`` per change, e.g. what the controller held in a graph run.
    command : numpy.ndarray, optional
        Propeller command [rad/s] (``late_command_std``, ``command_total_variation``).
    late_window : float
        Late window [s] of ``late_p2p`` and ``late_command_std``.
    """
    history = sc.setpoint_history if setpoints is None else setpoints
    initial = sc.initial_position_m - sc.sonar.target_position
    return step_response_metrics(t, x, history[-1][1], initial, setpoints=history,
                                 command=command, late_window=late_window,
                                 noise_std=sc.position_noise_std)
