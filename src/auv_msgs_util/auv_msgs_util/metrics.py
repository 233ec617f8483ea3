"""Step-response and chatter metrics shared by the paper reproduction, ``auv-servo run`` and
bag analysis (pure numpy; time in s, positions in m unless the caller converts)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from auv_msgs_util.errors import UserError


def settling_time(t: ArrayLike, error: ArrayLike, band: float) -> Any:
    """First time after which ``|error| <= band`` holds until the end, or None if never.

    Parameters
    ----------
    t : array_like, shape (T,)
        Sample times [s], increasing.
    error : array_like, shape (T,) or (..., T)
        Tracking error (a batch of runs along the leading axes).
    band : float
        Half-width of the settling band (same unit as ``error``), > 0.

    Returns
    -------
    float or None, or numpy.ndarray
        For a batch, an array of shape ``(...)`` with NaN for never.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(error, dtype=float)
    outside = ~(np.abs(err) <= band)
    if err.ndim > 1:
        if t.size == 0:
            return np.full(err.shape[:-1], math.nan)
        last_out = t.size - 1 - np.argmax(outside[..., ::-1], axis=-1)
        after = t[np.minimum(last_out + 1, t.size - 1)]
        return np.where(outside[..., -1], math.nan,
                        np.where(outside.any(axis=-1), after, t[0]))
    if t.size == 0 or outside[-1]:
        return None
    if not outside.any():
        return float(t[0])
    last_out = int(np.flatnonzero(outside)[-1])
    return float(t[last_out + 1])


#: Fraction of the step that defines the classical settling band.
BAND_FRACTION = 0.02
#: The noise floor of the settling band, in standard deviations of the position sensor noise.
NOISE_FLOOR_SIGMAS = 2.0


def settling_band(step: float, noise_std: float = 0.0, *, fraction: float = BAND_FRACTION,
                  noise_sigmas: float = NOISE_FLOOR_SIGMAS) -> tuple[float, str]:
    """Half-width of the settling band and a label saying which rule set it.

    The band is the larger of ``fraction`` of the step and ``noise_sigmas`` standard deviations
    of the position sensor's noise: a loop that closes on a sonar with noise sigma cannot hold
    the vehicle tighter than the noise it sees, so a 2 % band inside the noise band would only
    measure when the noise last made an excursion.

    Parameters
    ----------
    step : float
        Step size (setpoint minus initial position), in the unit of the error.
    noise_std : float
        Standard deviation of the position measurement noise, same unit; 0 = noise-free.
    fraction, noise_sigmas : float
        Band as a fraction of ``|step|`` and the noise floor in standard deviations.

    Returns
    -------
    band : float
        Half-width of the band, same unit as ``step``.
    label : str
        ``'2 % of step'`` or ``'noise floor, 2 sigma of sensor noise'``.
    """
    if not math.isfinite(noise_std) or noise_std < 0.0:
        raise UserError(f'noise_std = {noise_std} is not allowed: must be a finite number >= 0')
    by_step = fraction * abs(step)
    floor = noise_sigmas * noise_std
    if floor > by_step:
        return floor, f'noise floor, {noise_sigmas:g} sigma of sensor noise'
    return by_step, f'{100 * fraction:g} % of step'


def step_response_metrics(t: ArrayLike, position: ArrayLike, setpoint: float, initial: float,
                          *, command: ArrayLike | None = None, late_window: float = 10.0,
                          band_fraction: float = BAND_FRACTION,
                          noise_std: float = 0.0) -> dict[str, Any]:
    """Metrics of a step response from ``initial`` to ``setpoint``.

    Returns
    -------
    dict
        ``final_error`` (position minus setpoint at the end), ``overshoot`` (largest excursion
        beyond the setpoint in the step direction, >= 0), ``settling_time_s`` (first time after
        which the error stays within :func:`settling_band` of the step and ``noise_std``, or
        None), ``settling_band`` and ``settling_band_rule`` (its half-width, same unit as the
        position, and which rule set it), ``late_p2p`` (peak-to-peak position in the last
        ``late_window`` s), ``iae`` (integral of absolute error), ``duration_s``, and, when a
        ``command`` is given, ``late_command_std`` (its standard deviation over the late
        window) and ``command_total_variation``. With ``position`` (and ``command``) of shape
        ``(..., T)`` (a batch of runs) the per-run values are arrays of shape ``(...)``
        (``settling_time_s`` NaN for not settled, ``diverged`` a bool array), equal bit for bit
        to the runs one at a time.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(position, dtype=float)
    if t.size == 0:
        raise UserError('t is empty: a step response needs at least one sample')
    batch = x.ndim > 1
    if batch:   # runs along the leading axes, time along the last, C-contiguous: numpy then
        x = np.ascontiguousarray(x)   # sums each run pairwise, bit for bit as one run alone
    step = setpoint - initial
    err = x - setpoint
    direction = 1.0 if step >= 0 else -1.0
    late = t >= t[-1] - late_window
    band, rule = settling_band(step, noise_std, fraction=band_fraction)
    out: dict[str, Any]
    if batch:
        worst = np.fmax.reduce(err * direction, axis=-1)
        out = {
            'final_error': err[..., -1].copy(),
            'overshoot': np.where(worst > 0.0, worst, 0.0),
            'settling_time_s': (settling_time(t, err, band) if step
                                else np.full(x.shape[:-1], math.nan)),
            'late_p2p': np.ptp(x[..., late], axis=-1),
            'iae': (np.trapezoid(np.abs(err), t, axis=-1) if t.size > 1
                    else np.zeros(x.shape[:-1])),
            'duration_s': float(t[-1] - t[0]),
        }
    else:
        out = {
            'final_error': float(err[-1]),
            'overshoot': float(max(0.0, np.nanmax(err * direction))),
            'settling_time_s': settling_time(t, err, band) if step else None,
            'late_p2p': float(np.ptp(x[late])),
            'iae': float(np.trapezoid(np.abs(err), t)) if t.size > 1 else 0.0,
            'duration_s': float(t[-1] - t[0]),
        }
    if command is not None:
        c = np.ascontiguousarray(command, dtype=float)
        out['late_command_std'] = np.std(np.ascontiguousarray(c[..., late]), axis=-1)
        out['command_total_variation'] = np.sum(np.abs(np.diff(c, axis=-1)), axis=-1)
        if not batch:
            out['late_command_std'] = float(out['late_command_std'])
            out['command_total_variation'] = float(out['command_total_variation'])
    if batch:
        bad = np.zeros(x.shape[:-1], dtype=bool)
        for key, v in out.items():
            if key != 'settling_time_s':
                bad |= ~np.isfinite(v)
        if bad.any():
            out['diverged'] = bad
    elif not all(v is None or math.isfinite(v) for v in out.values()):
        out['diverged'] = True
    out['settling_band'] = float(band)
    out['settling_band_rule'] = rule
    return out


def format_settling(metrics: dict[str, Any], unit: str = 'm') -> str:
    """``'8.05 s (band +-0.176 m: noise floor, 2 sigma of sensor noise)'`` for a metrics table.

    ``metrics`` holds ``settling_time_s`` (None = not settled), ``settling_band`` and
    ``settling_band_rule`` as :func:`step_response_metrics` returns them (or the same keys with
    an ``_m`` suffix on the band).
    """
    t = metrics.get('settling_time_s')
    band = metrics.get('settling_band', metrics.get('settling_band_m'))
    head = 'not settled' if t is None else f'{t:.2f} s'
    if band is None:
        return head
    return f"{head} (band +-{band:.3g} {unit}: {metrics.get('settling_band_rule')})"
