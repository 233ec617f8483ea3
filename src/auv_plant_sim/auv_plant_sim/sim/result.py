"""The result of a simulated run: time histories over a batch of vehicles, one type for
every engine."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from auv_plant_sim.scenario.model import Scenario


@dataclass
class SimulationResult:
    """Time histories of a closed-loop run, arrays of shape ``(T, *batch_shape)``.

    Positions are in the target frame [m] (``-range``); ``n`` in rad/s; ``thrust`` the lagged
    thrust per unit mass [m/s^2]. Estimator arrays are NaN for perfect-state runs; ``d_hat``
    is the controller's disturbance estimate [m/s^2], NaN while its observer is off;
    ``tau_estimate`` its online thruster-lag estimate [s], NaN while the lag is not estimated
    online (``SlidingModeController.tau_online``).
    """

    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    n: np.ndarray
    thrust: np.ndarray
    x_est: np.ndarray
    xdot_est: np.ndarray
    x_est_std: np.ndarray
    sigma: np.ndarray
    lambda1_x_err: np.ndarray
    lambda2_z: np.ndarray
    z: np.ndarray
    switching: np.ndarray
    range_measured: np.ndarray
    nis: np.ndarray
    setpoint: np.ndarray
    counts: dict[str, np.ndarray]
    scenario: Scenario
    d_hat: np.ndarray | None = None
    tau_estimate: np.ndarray | None = None
    every: dict[str, int] = field(default_factory=dict)

    def history(self, name: str) -> np.ndarray:
        """The full plant-rate history ``(T, *batch_shape)`` of ``name``: the array itself, or,
        for a variable recorded only at its own update ticks (``every[name] = d``, see
        :func:`simulate`'s ``record``), each held sample repeated ``d`` times (exact)."""
        values = getattr(self, name)
        d = self.every.get(name, 1)
        return values if d == 1 else np.repeat(values, d, axis=0)[:self.t.size]


#: Variables that change only on a sonar tick / on a control tick (and are held in between).
SONAR_RATE = ('x_est', 'xdot_est', 'x_est_std', 'range_measured', 'nis')
CONTROL_RATE = ('n', 'sigma', 'lambda1_x_err', 'lambda2_z', 'z', 'switching', 'd_hat',
                'tau_estimate')
#: Calls of ``simulate``'s ``progress`` per run (a sweep's progress bar within a chunk).
PROGRESS_CALLS = 50


