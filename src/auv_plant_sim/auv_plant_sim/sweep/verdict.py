"""One stability rule for a simulated run: stable, unstable or undetermined (pure numpy core).

:func:`stability_verdict` judges a batch of position histories from the peak-to-peak
position ``A_1 .. A_N`` over the last ``N`` windows of ``window_s`` (the *verdict span*):

* **floor** (what sensor noise alone leaves in a stable loop, peak-to-peak):
  ``max(FLOOR_STEP_FRACTION |step|, FLOOR_NOISE_SIGMAS noise_std)``, i.e. 10 % of the step or
  a +-3 sigma band of the position sensor's noise, whichever is larger (for ``paper_step``,
  sigma = 0.088 m: 0.53 m; a stable loop's late 10 s p2p under that noise reaches about
  5 sigma at ``k = eta/phi = 2 /s``);
* **unstable**: a non-finite position anywhere, or an oscillation above the floor that does
  not decay: ``A_N > floor`` and ``A_N >= SUSTAINED_RATIO A_1`` (the envelope lost less than
  20 % over the span);
* **stable**: the last two windows are within the floor (``A_{N-1}, A_N <= floor``); a
  decaying oscillation is not stable until it is there (no extrapolation);
* **undetermined**: the run is shorter than the span; or ``A_N`` is above the floor and
  either the span holds fewer than ``N`` full cycles of the oscillation (counted as sign
  changes of the position about the span's mean with a hysteresis of a quarter of each
  window's p2p: fewer than ``2 N``), so a window may hold less than one period and its p2p
  depends on the phase, or the envelope decays (``A_N < SUSTAINED_RATIO A_1``) but is still
  above the floor.

Each undetermined run gets a suggested duration (and window) that should decide it: where
only the last window is within the floor, ``N`` more windows; for a steady decay
(``A_1 > ... > A_N``) the duration at which the envelope, extrapolated at its per-window
ratio ``r = (A_N / A_1) ** (1 / (N - 1))``, reaches the floor plus one window, with 50 %
margin (decay slows as a limit cycle nears); otherwise twice the run, or
``2 N`` windows if longer, with a window of 1.25 estimated periods where the period exceeds
the window (twice the span where the span holds less than one cycle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from auv_plant_sim.metrics.step import mask_as_slice

__all__ = ['STABLE', 'UNDETERMINED', 'UNSTABLE', 'VERDICT_NAMES', 'VERDICT_WINDOWS',
           'FLOOR_STEP_FRACTION', 'FLOOR_NOISE_SIGMAS', 'SUSTAINED_RATIO', 'Verdict',
           'amplitude_floor', 'stability_verdict', 'verdict_name', 'describe_rule']

#: Verdict codes (the sign says which way it went).
STABLE, UNDETERMINED, UNSTABLE = 1, 0, -1
#: Verdict code -> name.
VERDICT_NAMES = {STABLE: 'stable', UNDETERMINED: 'undetermined', UNSTABLE: 'unstable'}
#: Number of late windows the verdict compares.
VERDICT_WINDOWS = 3
#: Floor of the late peak-to-peak position as a fraction of the step ...
FLOOR_STEP_FRACTION = 0.1
#: ... or in standard deviations of the position sensor noise (+-3 sigma), whichever is larger.
FLOOR_NOISE_SIGMAS = 6.0
#: Above the floor, ``A_N / A_1`` at or above this is a sustained (or growing) oscillation.
SUSTAINED_RATIO = 0.8
#: Suggested durations are rounded up to a multiple of this [s].
_ROUND_S = 10.0


@dataclass(frozen=True)
class Verdict:
    """Result of :func:`stability_verdict`; arrays of the batch shape ``(...)``.

    Attributes
    ----------
    code : ndarray of int
        :data:`STABLE`, :data:`UNSTABLE` or :data:`UNDETERMINED`.
    amplitudes : ndarray
        Peak-to-peak position [m] over each of the last windows, shape ``(..., N)``, oldest
        first (NaN where the run does not cover a window).
    decay_ratio : ndarray
        ``A_N / A_1`` (0 when both are 0, inf when only ``A_1`` is).
    floor_m : float
        The peak-to-peak floor [m].
    period_s : ndarray
        Oscillation period [s] estimated over the span (NaN: no full cycle).
    suggest_duration_s : ndarray
        For an undetermined run, a duration [s] that should decide it; NaN otherwise.
    suggest_window_s : ndarray
        For an undetermined run, a window [s] holding one period; NaN otherwise.
    """

    code: np.ndarray
    amplitudes: np.ndarray
    decay_ratio: np.ndarray
    floor_m: float
    period_s: np.ndarray
    suggest_duration_s: np.ndarray
    suggest_window_s: np.ndarray


def amplitude_floor(step: float, noise_std: float) -> float:
    """Peak-to-peak floor [m]: ``max(FLOOR_STEP_FRACTION |step|, FLOOR_NOISE_SIGMAS noise_std)``.

    Parameters
    ----------
    step : float
        Step size (setpoint minus initial position) [m].
    noise_std : float
        Standard deviation of the position sensor noise [m] (0: noise-free).
    """
    if not (math.isfinite(noise_std) and noise_std >= 0.0):
        raise ValueError(f'noise_std = {noise_std} is not allowed: must be finite and >= 0 (m)')
    return max(FLOOR_STEP_FRACTION * abs(step), FLOOR_NOISE_SIGMAS * noise_std)


def verdict_name(code: int) -> str:
    """``'stable'``, ``'unstable'`` or ``'undetermined'`` for a verdict code."""
    return VERDICT_NAMES[int(code)]


def describe_rule(window_s: float, n_windows: int = VERDICT_WINDOWS) -> str:
    """One-paragraph statement of the rule (for a summary file)."""
    return (f'p2p position A_1..A_{n_windows} over the last {n_windows} windows of {window_s:g} s;'
            f' floor = max({FLOOR_STEP_FRACTION:.0%} of the step, {FLOOR_NOISE_SIGMAS:g} sigma '
            'of the sonar noise); unstable: non-finite, or A_N > floor and A_N >= '
            f'{SUSTAINED_RATIO:g} A_1; stable: A_N-1 and A_N <= floor; undetermined: the run '
            f'is shorter than {n_windows} windows, or A_N > floor and the span holds fewer than '
            f'{n_windows} oscillation periods or the oscillation still decays')


def _half_cycles(y: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Sign changes of ``y`` (rows) with hysteresis ``+-h`` (same shape as ``y``)."""
    s = np.where(y > h, 1, np.where(y < -h, -1, 0)).astype(np.int8)
    idx = np.where(s != 0, np.arange(s.shape[1]), 0)
    np.maximum.accumulate(idx, axis=1, out=idx)
    filled = np.take_along_axis(s, idx, axis=1)
    return np.count_nonzero((filled[:, 1:] != filled[:, :-1]) & (filled[:, :-1] != 0), axis=1)


def _round_up(v: np.ndarray) -> np.ndarray:
    return np.ceil(v / _ROUND_S - 1e-9) * _ROUND_S


def stability_verdict(t: np.ndarray, position: np.ndarray, setpoint: float, initial: float,
                      noise_std: float, window_s: float,
                      n_windows: int = VERDICT_WINDOWS) -> Verdict:
    """Stable / unstable / undetermined verdict of a batch of runs (the rule of this module).

    Parameters
    ----------
    t : ndarray, shape (T,)
        Sample times [s], increasing.
    position : ndarray, shape (..., T)
        Position histories [m] (one run per leading index).
    setpoint, initial : float
        Step target and start [m] (the step sets the floor's step fraction).
    noise_std : float
        Standard deviation of the position sensor noise [m] the loop closes on (0: none).
    window_s : float
        Length of each verdict window [s].
    n_windows : int
        Number of late windows compared (>= 2).

    Returns
    -------
    Verdict
        Codes, window amplitudes, decay ratio, floor, period and, for undetermined runs, a
        duration and window that should decide them. Each run's values do not depend on the
        other runs of the batch.
    """
    if n_windows < 2:
        raise ValueError(f'n_windows = {n_windows} is not allowed: must be >= 2')
    if not (math.isfinite(window_s) and window_s > 0.0):
        raise ValueError(f'window_s = {window_s} is not allowed: must be > 0 (s)')
    t = np.asarray(t, dtype=float)
    x = np.asarray(position, dtype=float)
    shape = x.shape[:-1]
    x = np.ascontiguousarray(x.reshape(-1, x.shape[-1]))
    runs = x.shape[0]
    floor = amplitude_floor(setpoint - initial, noise_std)
    end = float(t[-1])
    duration = end - float(t[0])
    covered = duration >= n_windows * window_s - 1e-9
    amps = np.full((runs, n_windows), math.nan)
    for k, i in enumerate(range(n_windows, 0, -1)):
        sel = (t >= end - i * window_s - 1e-9) & (t < end - (i - 1) * window_s - 1e-9) \
            if i > 1 else (t >= end - window_s - 1e-9)
        if sel.any():    # (a window of increasing times: a view, not a copy of its samples)
            amps[:, k] = np.ptp(x[:, mask_as_slice(sel)], axis=-1)
    finite = np.all(np.isfinite(x), axis=-1)
    first, last = amps[:, 0], amps[:, -1]
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(first > 0, last / np.where(first > 0, first, 1.0),
                         np.where(last == 0, 0.0, math.inf))
    code = np.full(runs, UNDETERMINED, dtype=np.int64)
    period = np.full(runs, math.nan)
    sug_d = np.full(runs, math.nan)
    sug_w = np.full(runs, math.nan)
    if covered:
        span_sel = t >= end - n_windows * window_s - 1e-9
        ok = finite & (last > floor)        # rows that need the oscillation analysis
        if ok.any():
            span = x[ok][:, span_sel]
            # about the span's mean, each window with a hysteresis of a quarter of its own p2p
            # (a growing or decaying envelope keeps its cycles)
            ts = t[span_sel]
            which = np.clip(np.floor((end - ts + 1e-9) / window_s).astype(int), 0,
                            n_windows - 1)
            h = amps[ok][:, n_windows - 1 - which] / 4.0
            changes = _half_cycles(span - np.mean(span, axis=-1)[:, None], h)
            span_s = float(t[span_sel][-1] - t[span_sel][0])
            with np.errstate(divide='ignore'):
                period[ok] = np.where(changes > 0, 2.0 * span_s / np.maximum(changes, 1),
                                      math.nan)
            enough = np.zeros(runs, dtype=bool)
            enough[ok] = changes >= 2 * n_windows
        else:
            enough = np.zeros(runs, dtype=bool)
        low = (amps[:, -1] <= floor) & (amps[:, -2] <= floor)
        sustained = enough & (last > floor) & (ratio >= SUSTAINED_RATIO)
        code = np.where(~finite, UNSTABLE,
                        np.where(low, STABLE, np.where(sustained, UNSTABLE, UNDETERMINED)))
        # what would decide an undetermined run
        und = code == UNDETERMINED
        # the last window is within the floor, the one before not yet: a few more windows
        entering = und & (last <= floor)
        steady = np.all(np.diff(amps, axis=-1) < 0.0, axis=-1)
        slow = und & ~entering & enough & steady   # decays steadily: extrapolate to the floor
        with np.errstate(divide='ignore', invalid='ignore'):
            per_window = np.where(ratio > 0, ratio, 0.0) ** (1.0 / (n_windows - 1))
            m = np.log(floor / last) / np.log(per_window)
        extra = np.where(np.isfinite(m) & (m > 0), 1.5 * (np.ceil(m) + 1.0), n_windows)
        sug_d = np.where(slow, _round_up(duration + extra * window_s), sug_d)
        sug_d = np.where(entering, _round_up(np.full(runs, duration + n_windows * window_s)),
                         sug_d)
        short = und & ~slow & ~entering   # too few periods, or no steady trend: 2x the run
        # a period longer than the window: 1.25 periods (under one cycle in the span: > 2 spans)
        slowest = np.where(np.isfinite(period), period, 2.0 * n_windows * window_s)
        wider = np.where(short & ~enough & (slowest > window_s), 1.25 * slowest, window_s)
        sug_w = np.where(und, np.ceil(wider), sug_w)
        sug_d = np.where(short, _round_up(np.maximum(2.0 * duration,
                                                     2.0 * n_windows * sug_w)), sug_d)
    else:
        code = np.where(finite, UNDETERMINED, UNSTABLE)
        und = code == UNDETERMINED
        sug_w = np.where(und, window_s, sug_w)
        sug_d = np.where(und, _round_up(np.full(runs, 2.0 * n_windows * window_s)), sug_d)
    return Verdict(code=code.reshape(shape), amplitudes=amps.reshape(shape + (n_windows,)),
                   decay_ratio=ratio.reshape(shape), floor_m=floor,
                   period_s=period.reshape(shape),
                   suggest_duration_s=sug_d.reshape(shape),
                   suggest_window_s=sug_w.reshape(shape))
