"""Step-response and chatter metrics shared by the paper reproduction, ``auv-servo run`` and
bag analysis (pure numpy; time in s, positions in m unless the caller converts)."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from auv_msgs_util.errors import UserError
from auv_plant_sim.metrics.schema import LATE_WINDOW_S


def settling_time(t: ArrayLike, error: ArrayLike, band: float) -> Any:
    """First time after which ``|error| <= band`` holds until the end, or None if never.

    Parameters
    ----------
    t : array_like, shape (T,)
        Sample times [s], increasing.
    error : array_like, shape (T,) or (..., T)
        Tracking error (a batch of runs along the leading axes).
    band : float or array_like, shape (...)
        Half-width of the settling band (same unit as ``error``), > 0; for a batch, one per
        run allowed.

    Returns
    -------
    float or None, or numpy.ndarray
        For a batch, an array of shape ``(...)`` with NaN for never.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(error, dtype=float)
    return _settling_time_abs(t, np.abs(err), band)


def _settling_time_abs(t: np.ndarray, abs_err: np.ndarray, band: Any) -> Any:
    """:func:`settling_time` of the absolute error ``abs_err`` (``t`` a float array)."""
    half = np.asarray(band, dtype=float)
    err = abs_err
    outside = ~(abs_err <= (half[..., None] if half.ndim else band))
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
#: A sample at most this long [s] before a setpoint change already belongs to the new segment
#: (the simulation applies an event at the first plant tick at or after its time,
#: ``sim.tick.event_due``).
SEGMENT_TOLERANCE_S = 1e-9
#: The one rule of the settling band, in words (sweep summaries, help texts).
SETTLING_RULE = (f'inside the settling band until the end: the larger of '
                 f'{100 * BAND_FRACTION:g} % of the step and a noise floor of '
                 f'{NOISE_FLOOR_SIGMAS:g} sigma of the sensor noise')

#: A setpoint history: ``(t_start_s, setpoint)`` per change, the first one in force from the start.
Setpoints = Sequence[tuple[float, float]]


def _band_rule(floor_wins: bool, fraction: float, noise_sigmas: float) -> str:
    if floor_wins:
        return f'noise floor, {noise_sigmas:g} sigma of sensor noise'
    return f'{100 * fraction:g} % of step'


def _check_noise(noise_std: float) -> None:
    if not math.isfinite(noise_std) or noise_std < 0.0:
        raise UserError(f'noise_std = {noise_std} is not allowed: must be a finite number >= 0')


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
    _check_noise(noise_std)
    by_step = fraction * abs(step)
    floor = noise_sigmas * noise_std
    if floor > by_step:
        return floor, _band_rule(True, fraction, noise_sigmas)
    return by_step, _band_rule(False, fraction, noise_sigmas)


def _bands(step: Any, noise_std: float, fraction: float) -> tuple[Any, str]:
    """:func:`settling_band` of a step, or of a step per run (array: bands per run)."""
    if np.ndim(step) == 0:
        return settling_band(float(step), noise_std, fraction=fraction)
    _check_noise(noise_std)
    by_step = fraction * np.abs(step)
    floor = NOISE_FLOOR_SIGMAS * noise_std
    wins = floor > by_step
    band = np.where(wins, floor, by_step)
    if wins.all() or not wins.any():
        return band, _band_rule(bool(wins.all()), fraction, NOISE_FLOOR_SIGMAS)
    return band, (f'per run the larger of {100 * fraction:g} % of step and '
                  f'{NOISE_FLOOR_SIGMAS:g} sigma of sensor noise')


def setpoint_changes(t: ArrayLike, setpoint: ArrayLike) -> list[tuple[float, float]]:
    """The setpoint history of a sampled setpoint, for :func:`segment_metrics`.

    Parameters
    ----------
    t : array_like, shape (T,)
        Sample times [s], increasing.
    setpoint : array_like, shape (T,)
        The setpoint in force at each sample; NaN where it is not known (skipped).

    Returns
    -------
    list of (float, float)
        ``(time of the first sample holding a new value [s], value)`` per change, the first at
        the first known sample; empty when no sample is known.
    """
    ts = np.asarray(t, dtype=float)
    sp = np.asarray(setpoint, dtype=float)
    known = np.isfinite(sp)
    ts, sp = ts[known], sp[known]
    if sp.size == 0:
        return []
    new = np.concatenate(([True], sp[1:] != sp[:-1]))
    return [(float(a), float(b)) for a, b in zip(ts[new], sp[new])]


def _segment_starts(t: np.ndarray, setpoints: Setpoints) -> list[tuple[int, float]]:
    """(index of the first sample, setpoint) of each segment: the first from sample 0, changes
    after the last sample dropped, several at one sample the last of them, a change to the value
    already in force none."""
    if len(setpoints) == 0:
        raise UserError('setpoints is empty: give at least one (t_start_s, setpoint) pair')
    starts: list[tuple[int, float]] = []
    for t0, value in sorted(setpoints, key=lambda p: float(p[0])):
        t0, value = float(t0), float(value)
        if not (math.isfinite(t0) and math.isfinite(value)):
            raise UserError(f'setpoints: ({t0}, {value}) is not allowed: the time [s] and the '
                            'setpoint must be finite numbers')
        a = 0 if not starts else int(np.searchsorted(t, t0 - SEGMENT_TOLERANCE_S, side='left'))
        if a >= t.size:
            continue
        if starts and a <= starts[-1][0]:
            starts[-1] = (starts[-1][0], value)
        else:
            starts.append((a, value))
    merged = starts[:1]
    for a, value in starts[1:]:
        if value != merged[-1][1]:
            merged.append((a, value))
    return merged


def _trapezoid_rows(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``np.trapezoid(y, t, axis=-1)`` of rows ``y`` (..., T), the same values bit for bit
    (the same operations in the same order, on one temporary instead of four)."""
    s = y[..., 1:] + y[..., :-1]
    s *= np.diff(t)
    s /= 2.0
    return np.asarray(s.sum(axis=-1))


def mask_as_slice(mask: np.ndarray) -> slice | np.ndarray:
    """The samples of the 1-D boolean ``mask`` as a slice when they are consecutive (a window
    of increasing times: indexing gives a view instead of a copy, the same values), else the
    mask itself (none selected included)."""
    where = np.flatnonzero(mask)
    if where.size and where[-1] - where[0] + 1 == where.size:
        return slice(int(where[0]), int(where[-1]) + 1)
    return mask


def _runs(t: ArrayLike, position: ArrayLike) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(t, position, batch)`` as float arrays, a batch C-contiguous (runs along the leading
    axes, time along the last: numpy then sums each run pairwise, bit for bit as one run
    alone); an empty ``t`` is a UserError."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(position, dtype=float)
    if t.size == 0:
        raise UserError('t is empty: a step response needs at least one sample')
    batch = x.ndim > 1
    return t, (np.ascontiguousarray(x) if batch else x), batch


def segment_metrics(t: ArrayLike, position: ArrayLike, setpoints: Setpoints, initial: Any,
                    *, noise_std: float = 0.0,
                    band_fraction: float = BAND_FRACTION) -> list[dict[str, Any]]:
    """Step metrics of each setpoint segment of a run: the one rule of overshoot, settling and
    IAE (:func:`step_response_metrics` summarises them).

    Segment ``i`` holds the samples from the first one at or after its ``t_start_s`` (a sample
    :data:`SEGMENT_TOLERANCE_S` before counts) to the next segment's first; its step runs from
    the position at its first sample (``initial`` for the first segment) to its setpoint.

    Parameters
    ----------
    t : array_like, shape (T,)
        Sample times [s], increasing.
    position : array_like, shape (T,) or (..., T)
        Position (a batch of runs along the leading axes), in the unit of the setpoints.
    setpoints : sequence of (float, float)
        ``(t_start_s, setpoint)`` per setpoint change (e.g. scenario events, or
        :func:`setpoint_changes`); the earliest is in force from the first sample.
    initial : float
        Position at the start of the run (the first segment's step starts there).
    noise_std : float
        Standard deviation of the position sensor noise (the band's floor, :func:`settling_band`).
    band_fraction : float
        The band as a fraction of the segment's step.

    Returns
    -------
    list of dict
        Per segment, in time order: ``t_start_s`` (time of its first sample), ``setpoint_m``,
        ``initial_m`` (position at its start), ``overshoot_m`` (largest excursion beyond its
        setpoint in its step direction, >= 0), ``settling_time_s`` (from ``t_start_s``: first
        time after which the error stays within the band until the segment ends; None, NaN in
        a batch, if never or for a zero step), ``iae_m_s`` (integral of ``|position - setpoint|``
        from its start to the next segment's), ``settling_band_m`` and ``settling_band_rule``.
        Values carry the unit of ``position`` (``_m`` for this package's convention); in a batch
        they are arrays of shape ``(...)``, equal bit for bit to the runs one at a time.
    """
    t, x, batch = _runs(t, position)
    starts = _segment_starts(t, setpoints)
    out = []
    for i, (a, setpoint) in enumerate(starts):
        b = starts[i + 1][0] if i + 1 < len(starts) else t.size
        ts, err = (t, x - setpoint) if (a, b) == (0, t.size) else (t[a:b], x[..., a:b] - setpoint)
        start = initial if i == 0 else (x[..., a].copy() if batch else float(x[a]))
        step = setpoint - start
        band, rule = _bands(step, noise_std, band_fraction)
        last = min(b + 1, t.size)             # the IAE runs on to the next segment's start
        t_iae, e_iae = (ts, err) if last == b else (t[a:last], x[..., a:last] - setpoint)
        if batch:
            # the error's magnitude once for the band and, over the same samples, the IAE
            abs_err = np.abs(err)
            if np.ndim(step):
                sign = np.where(np.asarray(step) >= 0, 1.0, -1.0)
                worst = np.fmax.reduce(err * sign[..., None], axis=-1)
            else:   # one direction: +-err exactly, without the product
                worst = (np.fmax.reduce(err, axis=-1) if step >= 0 else
                         -np.fmin.reduce(err, axis=-1))
            overshoot: Any = np.where(worst > 0.0, worst, 0.0)
            shape = x.shape[:-1]
            settle: Any = (np.where(step != 0, _settling_time_abs(ts, abs_err, band), math.nan)
                           if np.ndim(step) else _settling_time_abs(ts, abs_err, band) if step
                           else np.full(shape, math.nan)) - t[a]
            iae: Any = (_trapezoid_rows(abs_err if e_iae is err else np.abs(e_iae), t_iae)
                        if t_iae.size > 1 else np.zeros(shape))
        else:
            direction = 1.0 if step >= 0 else -1.0
            overshoot = float(max(0.0, np.nanmax(err * direction)))
            settle = settling_time(ts, err, band) if step else None
            settle = None if settle is None else settle - float(t[a])
            iae = float(np.trapezoid(np.abs(e_iae), t_iae)) if t_iae.size > 1 else 0.0
        out.append({'t_start_s': float(t[a]), 'setpoint_m': setpoint, 'initial_m': start,
                    'overshoot_m': overshoot, 'settling_time_s': settle, 'iae_m_s': iae,
                    'settling_band_m': band if np.ndim(band) else float(band),
                    'settling_band_rule': rule})
    return out


def step_response_metrics(t: ArrayLike, position: ArrayLike, setpoint: float, initial: float,
                          *, setpoints: Setpoints | None = None,
                          command: ArrayLike | None = None,
                          late_window: float = LATE_WINDOW_S,
                          band_fraction: float = BAND_FRACTION,
                          noise_std: float = 0.0) -> dict[str, Any]:
    """Metrics of a step response from ``initial`` to ``setpoint``, per setpoint segment.

    ``setpoints`` (``(t_start_s, setpoint)`` per change, :func:`segment_metrics`) is the
    setpoint history; without it ``setpoint`` holds throughout (one segment).

    Returns
    -------
    dict
        ``segments`` (:func:`segment_metrics`), and summarising them: ``overshoot`` (the
        largest segment overshoot, >= 0), ``iae`` (the sum of the segments' IAE, the integral
        of the absolute error against the setpoint in force), ``settling_time_s`` (the last
        segment's, measured from that segment's start; None if it never settles),
        ``settling_band`` and ``settling_band_rule`` (the last segment's band, same unit as the
        position, and which rule of :func:`settling_band` set it); also ``final_error``
        (position minus the setpoint in force at the end), ``late_p2p`` (peak-to-peak position in
        the last ``late_window`` s), ``duration_s``, and, when a ``command`` is given,
        ``late_command_std`` (its standard deviation over the late window) and
        ``command_total_variation``. With ``position`` (and ``command``) of shape ``(..., T)``
        (a batch of runs) the per-run values are arrays of shape ``(...)``
        (``settling_time_s`` NaN for not settled, ``diverged`` a bool array), equal bit for bit
        to the runs one at a time.
    """
    t, x, batch = _runs(t, position)
    history = [(float(t[0]), setpoint)] if setpoints is None else setpoints
    segments = segment_metrics(t, x, history, initial, noise_std=noise_std,
                               band_fraction=band_fraction)
    late = mask_as_slice(t >= t[-1] - late_window)
    overshoot, iae = segments[0]['overshoot_m'], segments[0]['iae_m_s']
    for seg in segments[1:]:        # in time order, so a run alone sums as in a batch
        overshoot = np.maximum(overshoot, seg['overshoot_m'])
        iae = iae + seg['iae_m_s']
    out: dict[str, Any]
    if batch:
        out = {
            'final_error': x[..., -1] - segments[-1]['setpoint_m'],
            'overshoot': overshoot,
            'settling_time_s': segments[-1]['settling_time_s'],
            'late_p2p': np.ptp(x[..., late], axis=-1),
            'iae': iae,
            'duration_s': float(t[-1] - t[0]),
        }
    else:
        out = {
            'final_error': float(x[-1] - segments[-1]['setpoint_m']),
            'overshoot': float(overshoot),
            'settling_time_s': segments[-1]['settling_time_s'],
            'late_p2p': float(np.ptp(x[late])),
            'iae': float(iae),
            'duration_s': float(t[-1] - t[0]),
        }
    if command is not None:
        c = np.ascontiguousarray(command, dtype=float)
        out['late_command_std'] = np.std(np.ascontiguousarray(c[..., late]), axis=-1)
        steps = np.diff(c, axis=-1)
        out['command_total_variation'] = np.sum(np.abs(steps, out=steps), axis=-1)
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
    out['settling_band'] = segments[-1]['settling_band_m']
    out['settling_band_rule'] = segments[-1]['settling_band_rule']
    out['segments'] = segments
    return out


def saturation_fraction(command: ArrayLike, limit: ArrayLike) -> Any:
    """Fraction [1] of the command samples at the command limit: ``|command| >= limit``.

    The rule of the run metric ``saturation_fraction`` (:mod:`auv_plant_sim.metrics.schema`):
    the controller clips its command to exactly ``+-limit``, so a command at the limit is
    counted; a NaN command is not.

    Parameters
    ----------
    command : array_like, shape (C,) or (..., C)
        The command at each control tick [rad/s] (a batch of runs along the leading axes).
    limit : float or array_like, shape (...)
        The controller's command limit ``max_propeller_speed`` [rad/s] (inf: never at it); for
        a batch, one per run allowed.

    Returns
    -------
    float or numpy.ndarray
        The count over ``C``, in [0, 1]; NaN when ``C`` is 0. For a batch an array of shape
        ``(...)``, equal bit for bit to the runs one at a time (an integer count over ``C``).
    """
    c = np.asarray(command, dtype=float)
    lim = np.asarray(limit, dtype=float)
    size = c.shape[-1]
    if c.ndim == 1:
        at = int(np.count_nonzero(np.abs(c) >= float(lim)))
        return at / size if size else math.nan
    at_limit = np.abs(c) >= (lim[..., None] if lim.ndim else lim)
    counts = np.count_nonzero(at_limit, axis=-1)
    return counts / size if size else np.full(c.shape[:-1], math.nan)


def min_range(position: ArrayLike) -> Any:
    """Closest true approach to the target [m]: the smallest true range over the run.

    The rule of the run metric ``min_range_m`` (:mod:`auv_plant_sim.metrics.schema`):
    positions are in the target frame (the target at 0, the vehicle in front of it at
    negative ``x``, setpoints negative stand-offs), so the true range is ``-x``, as the sonar
    model has it, and its smallest value ``-max(x)``; negative when the vehicle passed the
    target, NaN when a position is NaN (a diverged run).

    Parameters
    ----------
    position : array_like, shape (T,) or (..., T)
        True target-frame position [m] (a batch of runs along the leading axes).

    Returns
    -------
    float or numpy.ndarray
        NaN when ``T`` is 0. For a batch an array of shape ``(...)``, equal bit for bit to the
        runs one at a time (a maximum is exact).
    """
    x = np.asarray(position, dtype=float)
    if x.shape[-1] == 0:
        return math.nan if x.ndim == 1 else np.full(x.shape[:-1], math.nan)
    if x.ndim == 1:
        return -float(np.max(x))
    return -np.max(x, axis=-1)


def estimate_errors(position: ArrayLike, estimate: ArrayLike) -> tuple[Any, Any]:
    """RMS and largest magnitude [m] of the estimate's error over the samples it exists.

    The rules of the run metrics ``estimate_rmse_m`` and ``estimate_max_abs_error_m``
    (:mod:`auv_plant_sim.metrics.schema`): the error ``estimate - position`` at the samples
    where the estimate is finite (it is NaN before the estimator's first estimate), its root
    mean square and its largest ``|error|``; NaN both when no sample has an estimate, and NaN
    when a true position at an estimated sample is NaN.

    Parameters
    ----------
    position : array_like, shape (T,) or (..., T)
        True target-frame position [m] (a batch of runs along the leading axes).
    estimate : array_like, same shape
        The estimate of the position at the same samples [m], NaN where there is none.

    Returns
    -------
    rmse, max_abs_error : float, or numpy.ndarray of shape (...)
        For a batch, equal bit for bit to the runs one at a time: rows estimated throughout
        in one row-wise reduction per metric, rows estimated from some sample on per group
        of rows with that first sample (the same contiguous values as the row alone), any
        other row alone.
    """
    x = np.asarray(position, dtype=float)
    e = np.asarray(estimate, dtype=float)
    if x.ndim == 1:
        ok = np.isfinite(e)
        if not ok.any():
            return math.nan, math.nan
        d = e[ok] - x[ok]
        return float(np.sqrt(np.mean(d ** 2))), float(np.max(np.abs(d)))
    x, e = np.ascontiguousarray(x), np.ascontiguousarray(e)
    shape, size = x.shape[:-1], x.shape[-1]
    rmse, worst = np.full(shape, math.nan), np.full(shape, math.nan)

    def rows(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # |d| in place, its row maxima, then its square in place (|d|^2 == d^2 exactly)
        np.abs(d, out=d)
        top = np.max(d, axis=-1)
        return np.sqrt(np.mean(np.square(d, out=d), axis=-1)), top

    ok = np.isfinite(e)
    every = ok.all(axis=-1)
    if every.all():       # the usual case: no row copied out
        rmse[...], worst[...] = rows(e - x)
        return rmse, worst
    if every.any():
        rmse[every], worst[every] = rows(np.ascontiguousarray(e[every] - x[every]))
    partly = ~every & ok.any(axis=-1)
    if partly.any():
        # rows estimated from some sample k0 on: per group of rows with one k0
        first = np.argmax(ok, axis=-1)
        suffix = partly & (np.count_nonzero(ok, axis=-1) == size - first)
        for k0 in np.unique(first[suffix]):
            sel = suffix & (first == k0)
            if sel.all():    # every row from k0 on (a batch's usual case): no row copied out
                rmse[...], worst[...] = rows(e[..., k0:] - x[..., k0:])
                continue
            rmse[sel], worst[sel] = rows(np.ascontiguousarray(e[sel][..., k0:]
                                                              - x[sel][..., k0:]))
        for i in zip(*np.nonzero(partly & ~suffix)):
            rmse[i], worst[i] = estimate_errors(x[i], e[i])
    return rmse, worst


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


def segment_table(segments: Sequence[dict[str, Any]], unit: str = 'm') -> str:
    """The per-segment rows of a metrics table (one run's :func:`segment_metrics`), as text."""
    lines = [f"{'segment':<8} {'from':>8} {'setpoint':>10} {'overshoot':>10} "
             f"{'settling':>12} {'IAE':>10}"]
    for i, seg in enumerate(segments, 1):
        settle = seg.get('settling_time_s')
        settle = ('not settled' if settle is None or not math.isfinite(settle)
                  else f'{settle:.2f} s')
        lines.append(f"{i:<8} {seg['t_start_s']:>6.2f} s {seg['setpoint_m']:>+8.3f} {unit} "
                     f"{seg['overshoot_m']:>8.4f} {unit} {settle:>12} "
                     f"{seg['iae_m_s']:>6.3f} {unit} s")
    return '\n'.join(lines)
