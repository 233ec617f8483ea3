"""Step-response and chatter metrics shared by the paper reproduction, ``auv-servo run`` and
bag analysis (pure numpy; time in s, positions in m unless the caller converts)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike


def settling_time(t: ArrayLike, error: ArrayLike, band: float) -> float | None:
    """First time after which ``|error| <= band`` holds until the end, or None if never.

    Parameters
    ----------
    t : array_like, shape (T,)
        Sample times [s], increasing.
    error : array_like, shape (T,)
        Tracking error.
    band : float
        Half-width of the settling band (same unit as ``error``), > 0.
    """
    t = np.asarray(t, dtype=float)
    outside = ~(np.abs(np.asarray(error, dtype=float)) <= band)
    if t.size == 0 or outside[-1]:
        return None
    if not outside.any():
        return float(t[0])
    last_out = int(np.flatnonzero(outside)[-1])
    return float(t[last_out + 1])


def step_response_metrics(t: ArrayLike, position: ArrayLike, setpoint: float, initial: float,
                          *, command: ArrayLike | None = None, late_window: float = 10.0,
                          band_fraction: float = 0.02) -> dict[str, Any]:
    """Metrics of a step response from ``initial`` to ``setpoint``.

    Returns
    -------
    dict
        ``final_error`` (position minus setpoint at the end), ``overshoot`` (largest excursion
        beyond the setpoint in the step direction, >= 0), ``settling_time_s`` (band of
        ``band_fraction`` of the step, or None), ``late_p2p`` (peak-to-peak position in the last
        ``late_window`` s), ``iae`` (integral of absolute error), ``duration_s``, and, when a
        ``command`` is given, ``late_command_std`` (its standard deviation over the late
        window) and ``command_total_variation``.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(position, dtype=float)
    if t.size == 0:
        raise ValueError('t is empty: a step response needs at least one sample')
    step = setpoint - initial
    err = x - setpoint
    direction = 1.0 if step >= 0 else -1.0
    late = t >= t[-1] - late_window
    out: dict[str, Any] = {
        'final_error': float(err[-1]),
        'overshoot': float(max(0.0, np.nanmax(err * direction))),
        'settling_time_s': settling_time(t, err, band_fraction * abs(step)) if step else None,
        'late_p2p': float(np.ptp(x[late])),
        'iae': float(np.trapezoid(np.abs(err), t)) if t.size > 1 else 0.0,
        'duration_s': float(t[-1] - t[0]),
    }
    if command is not None:
        c = np.asarray(command, dtype=float)
        out['late_command_std'] = float(np.std(c[late]))
        out['command_total_variation'] = float(np.sum(np.abs(np.diff(c))))
    if not all(v is None or math.isfinite(v) for v in out.values()):
        out['diverged'] = True
    return out
