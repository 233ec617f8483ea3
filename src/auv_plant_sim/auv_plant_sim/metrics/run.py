"""Step metrics of a scenario's run: the one call of the step-response rules that ``auv-servo run``,
sweeps and the paper tools share."""

from __future__ import annotations

from typing import Any

import numpy as np

from auv_plant_sim.metrics.schema import LATE_WINDOW_S
from auv_plant_sim.metrics.step import (Setpoints, estimate_errors, min_range,
                                        saturation_fraction, step_response_metrics)
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim.tick import control_ticks


def scenario_metrics(sc: Scenario, t: np.ndarray, x: np.ndarray, *,
                     setpoints: Setpoints | None = None, command: np.ndarray | None = None,
                     late_window: float = LATE_WINDOW_S,
                     estimate: np.ndarray | None = None,
                     sample_delay: int = 0) -> dict[str, Any]:
    """Step metrics of a run of ``sc``: the one call of
    :func:`~auv_plant_sim.metrics.step.step_response_metrics` that ``auv-servo run``, sweeps and
    the paper tools share, per setpoint segment, with the noise-floor settling band (SI; the
    tools name them by :func:`~auv_plant_sim.metrics.schema.schema_metrics`).

    Also, by the schema's names: ``min_range_m`` (:func:`~auv_plant_sim.metrics.step.
    min_range`), with ``command`` ``saturation_fraction`` (the control ticks of the samples at
    the controller's ``max_propeller_speed``, :func:`~auv_plant_sim.metrics.step.
    saturation_fraction`) and with ``estimate`` ``estimate_rmse_m`` and
    ``estimate_max_abs_error_m`` (:func:`~auv_plant_sim.metrics.step.estimate_errors`).

    Parameters
    ----------
    sc : Scenario
        The scenario run: its initial target-frame position, its position noise (the band's
        floor, :attr:`Scenario.position_noise_std`), its controller's command limit and
        control period and, unless ``setpoints`` is given, its setpoint history
        (:attr:`Scenario.setpoint_history`).
    t : numpy.ndarray, shape (T,)
        Sample times [s] from 0, one per plant tick.
    x : numpy.ndarray, shape (T,) or (..., T)
        True target-frame position [m] (a batch of runs along the leading axes).
    setpoints : sequence of (float, float), optional
        ``(t_start_s, setpoint_m)`` per change, e.g. what the controller held in a graph run.
    command : numpy.ndarray, optional
        Propeller command [rad/s] at the same samples (``late_command_std``,
        ``command_total_variation``, ``saturation_fraction``).
    late_window : float
        Late window [s] of ``late_p2p`` and ``late_command_std``.
    estimate : numpy.ndarray, optional
        The estimator's target-frame position [m] at the same samples, NaN before its first
        estimate.
    sample_delay : int
        Samples by which ``command`` and ``estimate`` lag the plant tick they belong to: 0 for
        the engine's histories (:func:`~auv_plant_sim.sim.engine.simulate`), 1 for values
        sampled before the plant step that applies them (a graph run); the estimate of tick
        ``k`` is then compared with the position at ``k``.
    """
    history = sc.setpoint_history if setpoints is None else setpoints
    initial = sc.initial_position_m - sc.sonar.target_position
    m = step_response_metrics(t, x, history[-1][1], initial, setpoints=history,
                              command=command, late_window=late_window,
                              noise_std=sc.position_noise_std)
    m['min_range_m'] = min_range(x)
    if command is not None:
        ticks = control_ticks(np.shape(t)[-1], sc.control_div, sample_delay)
        m['saturation_fraction'] = saturation_fraction(np.asarray(command)[..., ticks],
                                                       sc.controller.max_propeller_speed)
    if estimate is not None:
        size = np.shape(x)[-1] - sample_delay
        m['estimate_rmse_m'], m['estimate_max_abs_error_m'] = estimate_errors(
            np.asarray(x)[..., :size], np.asarray(estimate)[..., sample_delay:])
    return m
