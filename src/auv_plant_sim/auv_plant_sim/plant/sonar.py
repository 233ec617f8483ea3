"""Forward-looking sonar model: range to a fixed target with noise and faults (pure numpy core).

The vehicle moves along the surge axis toward a target fixed at ``target_position`` [m]; the
true range is ``target_position - x``. Each return adds noise (uniform +-A, the paper's model,
or Gaussian with standard deviation A) and may suffer a fault:

* spike: a transient outlier, the range plus a uniform offset in ``[spike_min, spike_max]``;
* dropout: no return, reported as ``+inf`` (REP-117), lasting ``dropout_duration`` seconds;
* out of range: ``+inf`` above ``max_range`` (no return), ``-inf`` below ``min_range``;
* bad value: with ``bad_value_probability`` the return is replaced by one of NaN, +inf, -inf,
  a negative range, a finite value below ``min_range`` or above ``max_range`` (what a faulty
  driver sends, to exercise the receivers' validity checks);
* frozen: inside ``frozen_windows`` the sonar repeats its last return bit for bit;
* multipath (:func:`multipath_range`): inside ``multipath_windows`` the sonar locks on to a
  false echo, a second bounce at twice the range or a reflector at the fixed range
  ``multipath_range``, with the usual noise.

Signal quality (:func:`return_variance`, off with ``quality_model='none'``): each return
reports a variance [m^2] (sensor_msgs/Range ``variance``) growing with range, and with
``low_quality_probability`` a return is of low quality, its range given extra Gaussian noise
of standard deviation ``low_quality_noise`` and its variance that much larger.

Scheduled dropout windows ``[(t_start, t_end), ...]`` model a planned loss of signal.
All random draws come from one seeded :class:`numpy.random.Generator`; the quality model's
draws from a second one seeded from the same seed (:func:`quality_seed`), so that the others
are the same with the model on or off.

Latency (``latency``, ``latency_jitter``): a return acquired at ``t`` is stamped ``t`` and
delivered ``latency`` plus a jitter uniform in ``[0, latency_jitter]`` later, in the order of
acquisition (:mod:`auv_plant_sim.plant.sonar_latency`; its jitter has a generator of its own).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Sequence, cast

import numpy as np
from numpy.typing import ArrayLike

from auv_msgs_util.errors import UserError
from auv_msgs_util.validation import require_choice, require_int, require_range
from auv_sonar_servo.batch_ops import where

NOISE_MODELS = ('none', 'uniform', 'gaussian')
QUALITY_MODELS = ('none', 'range')
MULTIPATH_MODES = ('double', 'reflector')


@dataclass(frozen=True)
class SonarParams:
    """Sonar model parameters (SI units), validated on construction.

    Attributes
    ----------
    target_position : float
        Target position on the surge axis [m].
    noise_model : {'none', 'uniform', 'gaussian'}
        Range noise distribution.
    noise_amplitude : float
        Uniform half-width or Gaussian standard deviation [m], >= 0.
    spike_probability : float
        Probability that a return is a spike, in [0, 1].
    spike_min, spike_max : float
        Range of the spike offset added to the true range [m], spike_min <= spike_max.
    dropout_probability : float
        Probability per return that a dropout starts, in [0, 1].
    dropout_duration : float
        Length of a random dropout [s], >= 0.
    dropout_windows : tuple of (float, float)
        Scheduled dropouts ``(t_start, t_end)`` [s].
    bad_value_probability : float
        Probability that a return is replaced by an invalid value, in [0, 1].
    stamp_disorder_probability : float
        Probability that a return's stamp repeats or steps back (applied by the ROS node to
        message stamps; the pure core has no stamps), in [0, 1].
    frozen_windows : tuple of (float, float)
        Intervals ``(t_start, t_end)`` [s] during which the last return is repeated.
    min_range, max_range : float
        Measurable range [m], 0 <= min_range < max_range.
    field_of_view : float
        Beam width [rad], in (0, pi].
    quality_model : {'none', 'range'}
        'none': every return reports the noise variance (as before); 'range': the variance
        grows with range, ``noise_variance + variance_per_m * r``, and low-quality returns.
    variance_per_m : float
        Growth of the reported variance with range [m^2/m], >= 0.
    low_quality_probability : float
        Probability that a return is of low quality, in [0, 1] ('range' model).
    low_quality_noise : float
        Standard deviation of a low-quality return's extra noise [m], >= 0.
    multipath_windows : tuple of (float, float)
        Intervals ``(t_start, t_end)`` [s] in which the sonar returns a false echo.
    multipath_mode : {'double', 'reflector'}
        The false echo: a second bounce at twice the true range, or a reflector at the
        fixed range ``multipath_range``.
    multipath_range : float
        Range of the reflector [m], > 0 ('reflector' mode).
    latency : float
        Acquisition-to-publish delay of every return [s], >= 0 (the stamp stays the
        acquisition time).
    latency_jitter : float
        Width of the uniform extra delay [s], >= 0, drawn per return from a stream of its own
        (only when > 0).
    """

    target_position: float = 5.048
    noise_model: str = 'none'
    noise_amplitude: float = 0.0
    spike_probability: float = 0.0
    spike_min: float = 1.0
    spike_max: float = 3.0
    dropout_probability: float = 0.0
    dropout_duration: float = 0.5
    dropout_windows: tuple[tuple[float, float], ...] = field(default_factory=tuple)
    bad_value_probability: float = 0.0
    stamp_disorder_probability: float = 0.0
    frozen_windows: tuple[tuple[float, float], ...] = field(default_factory=tuple)
    min_range: float = 0.1
    max_range: float = 50.0
    field_of_view: float = 0.2
    quality_model: str = 'none'
    variance_per_m: float = 0.0
    low_quality_probability: float = 0.0
    low_quality_noise: float = 0.5
    multipath_windows: tuple[tuple[float, float], ...] = field(default_factory=tuple)
    multipath_mode: str = 'double'
    multipath_range: float = 4.0
    # -- latency (auv_plant_sim.plant.sonar_latency) --
    latency: float = 0.0
    latency_jitter: float = 0.0

    def __post_init__(self) -> None:
        require_range('target_position', self.target_position, unit='m')
        require_choice('noise_model', self.noise_model, NOISE_MODELS)
        require_range('noise_amplitude', self.noise_amplitude, ge=0.0, unit='m')
        require_range('spike_probability', self.spike_probability, ge=0.0, le=1.0)
        require_range('spike_min', self.spike_min, unit='m')
        require_range('spike_max', self.spike_max, ge=float(self.spike_min), unit='m')
        require_range('dropout_probability', self.dropout_probability, ge=0.0, le=1.0)
        require_range('dropout_duration', self.dropout_duration, ge=0.0, unit='s')
        require_range('bad_value_probability', self.bad_value_probability, ge=0.0, le=1.0)
        require_range('stamp_disorder_probability', self.stamp_disorder_probability, ge=0.0,
                      le=1.0)
        require_range('min_range', self.min_range, ge=0.0, unit='m')
        require_range('max_range', self.max_range, gt=float(self.min_range), unit='m')
        require_range('field_of_view', self.field_of_view, gt=0.0, le=math.pi, unit='rad')
        require_choice('quality_model', self.quality_model, QUALITY_MODELS)
        require_range('variance_per_m', self.variance_per_m, ge=0.0, unit='m^2/m')
        require_range('low_quality_probability', self.low_quality_probability, ge=0.0,
                      le=1.0)
        require_range('low_quality_noise', self.low_quality_noise, ge=0.0, unit='m')
        require_choice('multipath_mode', self.multipath_mode, MULTIPATH_MODES)
        require_range('multipath_range', self.multipath_range, gt=0.0, unit='m')
        require_range('latency', self.latency, ge=0.0, le=60.0, unit='s')
        require_range('latency_jitter', self.latency_jitter, ge=0.0, le=60.0, unit='s')
        for name in ('dropout_windows', 'frozen_windows', 'multipath_windows'):
            windows = []
            for i, window in enumerate(getattr(self, name)):
                if len(window) != 2:
                    raise UserError(f'{name}[{i}] = {window!r} is not allowed: '
                                     'must be a pair (t_start, t_end) in s')
                t0 = require_range(f'{name}[{i}][0]', window[0], ge=0.0, unit='s')
                t1 = require_range(f'{name}[{i}][1]', window[1], ge=t0, unit='s')
                windows.append((t0, t1))
            object.__setattr__(self, name, tuple(windows))

    @property
    def noise_variance(self) -> float:
        """Variance of the range noise [m^2] implied by the model and amplitude."""
        if self.noise_model == 'uniform':
            return self.noise_amplitude ** 2 / 3.0
        if self.noise_model == 'gaussian':
            return self.noise_amplitude ** 2
        return 0.0

    def replace(self, **changes: Any) -> 'SonarParams':
        """Return a copy with some fields changed (validated again)."""
        return replace(self, **changes)


class SonarModel:
    """A batch of sonars sharing one seeded random generator.

    Parameters
    ----------
    params : SonarParams
        Model parameters.
    seed : int or sequence of int
        Seed of the random generator (>= 0). The same seed gives the same returns. A sequence
        of ``batch_shape[0]`` seeds gives row ``i`` of the batch its own generator seeded
        ``seed[i]``, drawn exactly like a single sonar (``batch_shape = ()``) with that seed and
        shared by the row's other axes (common random numbers): one seed per run in a sweep.
    batch_shape : tuple of int
        Number of independent sonars (one per scenario).
    """

    def __init__(self, params: SonarParams, seed: int | Sequence[int] = 0,
                 batch_shape: tuple[int, ...] = ()) -> None:
        self.params = params
        self.batch_shape = tuple(batch_shape)
        self.seed: int | tuple[int, ...]
        self.rng: np.random.Generator | RowStreams
        if np.ndim(seed) == 0:
            self.seed = require_int('seed', seed, ge=0)
            self.rng = np.random.default_rng(self.seed)
        else:
            seeds = [require_int(f'seed[{i}]', s, ge=0)
                     for i, s in enumerate(cast(Sequence[int], seed))]
            if not self.batch_shape or len(seeds) != self.batch_shape[0]:
                raise ValueError(f'seed has {len(seeds)} values, not allowed: one per row of '
                                 f'batch_shape {self.batch_shape} is needed')
            self.seed = tuple(seeds)
            self.rng = RowStreams(seeds)
        self._dropout_until = np.full(self.batch_shape, -math.inf)
        self._last_return: np.ndarray | None = None
        self._quality_rng: np.random.Generator | RowStreams | None = None
        self.variance: Any = params.noise_variance
        """Variance [m^2] the last return reports (sensor_msgs/Range ``variance``)."""
        self._last_stamp_ns: np.ndarray | None = None

    def stamp_ns(self, t_ns: int, period_ns: int) -> Any:
        """Header stamp [ns] of the return taken at ``t_ns`` [ns], drawn before :meth:`measure`.

        A faulty driver (``stamp_disorder_probability``) repeats the previous good stamp or
        steps one ping period ``period_ns`` [ns] behind it; otherwise the stamp is ``t_ns``.
        The plant node and the closed-loop simulation both stamp their returns here (an int
        for batch shape ``()``, else an int64 array).
        """
        shape = self.batch_shape
        p = self.params.stamp_disorder_probability
        stamp = np.full(shape, t_ns, dtype=np.int64)
        last = self._last_stamp_ns
        if last is not None and p > 0.0:
            hit = self.rng.random(shape) < p
            if np.any(hit):
                behind = self.rng.random(shape) >= 0.5
                stamp = np.where(hit, np.where(behind, last - period_ns, last), stamp)
                self._last_stamp_ns = np.where(hit, last, stamp)
            else:
                self._last_stamp_ns = stamp
        else:
            self._last_stamp_ns = stamp
        return stamp if shape else int(stamp)

    def true_range(self, x: ArrayLike) -> np.ndarray:
        """Geometric range [m] from vehicle position ``x`` [m] to the target."""
        return self.params.target_position - np.asarray(x, dtype=float)

    def measure(self, x: ArrayLike, t: float) -> np.ndarray:
        """Return one sonar return per vehicle at time ``t`` [s].

        Parameters
        ----------
        x : array_like, shape batch_shape
            Vehicle positions [m].
        t : float
            Time of the return [s] (for dropout durations and windows).

        Returns
        -------
        numpy.ndarray
            Measured ranges [m]; ``+inf`` for no return, ``-inf`` below ``min_range``.
        """
        p = self.params
        shape = self.batch_shape
        # batch shape (): the same draws (size ()) and the same IEEE operations on Python
        # scalars, decided by batch_ops.where without numpy's per-call cost on 0-d arrays
        one: Any = float if not shape else (lambda a: a)
        r_true = (float(self.true_range(x)) if not shape else
                  np.broadcast_to(self.true_range(x), shape).astype(float))
        if p.noise_model == 'uniform':
            noise = one(self.rng.uniform(-p.noise_amplitude, p.noise_amplitude, shape))
        elif p.noise_model == 'gaussian':
            noise = one(self.rng.normal(0.0, p.noise_amplitude, shape))
        else:
            noise = one(np.zeros(shape))
        if p.multipath_windows:
            r_true = multipath_range(r_true, t, p)
        r = r_true + noise
        if p.spike_probability > 0.0:
            spike = one(self.rng.random(shape)) < p.spike_probability
            offset = one(self.rng.uniform(p.spike_min, p.spike_max, shape))
            r = where(spike, r + offset, r)
        if p.dropout_probability > 0.0:
            start = (one(self.rng.random(shape)) < p.dropout_probability) \
                & (self._dropout_until < t)
            self._dropout_until = where(start, t + p.dropout_duration, self._dropout_until)
        dropped: Any = self._dropout_until > t
        if any(t0 <= t < t1 for t0, t1 in p.dropout_windows):
            dropped = np.ones(shape, dtype=bool) if shape else True
        r = no_return_codes(r, p.min_range, p.max_range, dropped)
        if p.bad_value_probability > 0.0:
            bad = one(self.rng.random(shape)) < p.bad_value_probability
            kind = self.rng.integers(0, 6, shape)
            values = np.array([math.nan, math.inf, -math.inf, -1.0, 0.5 * p.min_range,
                               2.0 * p.max_range])
            r = where(bad, one(values[kind]), r)
        if self._last_return is not None and any(t0 <= t < t1 for t0, t1 in p.frozen_windows):
            r = self._last_return.copy()
        if p.quality_model != 'none':
            r = self._quality(r, shape)
        else:
            self.variance = p.noise_variance
        self._last_return = np.array(r, dtype=float)
        return r if shape else np.asarray(float(r))

    # -- signal quality and multipath ----------------------------------------------------
    def _quality(self, r: Any, shape: tuple[int, ...]) -> Any:
        # the quality model's draws, from their own stream (the others stay as without it)
        p = self.params
        if self._quality_rng is None:
            self._quality_rng = (RowStreams([quality_seed(s) for s in self.seed])
                                 if isinstance(self.seed, tuple)
                                 else np.random.default_rng(quality_seed(self.seed)))
        rng = self._quality_rng
        low = np.asarray(rng.random(shape)) < p.low_quality_probability
        extra = np.asarray(rng.normal(0.0, 1.0, shape)) * p.low_quality_noise
        r_out, var = return_variance(r, low, extra, p.noise_variance, p.variance_per_m,
                                     p.low_quality_noise)
        self.variance = var if shape else float(var)
        return r_out if shape else float(r_out)


def quality_seed(seed: int) -> int:
    """Seed [-] of the quality model's own generator, derived from the sonar's ``seed``."""
    return int(seed) + (0x5155414C << 20)


def multipath_range(r_true: Any, t: float, p: SonarParams) -> Any:
    """The range [m] the sonar sees at ``t`` [s]: inside a ``multipath_windows`` interval the
    false echo (``2 r_true``, or ``multipath_range``), else the true range ``r_true``."""
    if not any(t0 <= t < t1 for t0, t1 in p.multipath_windows):
        return r_true
    if p.multipath_mode == 'double':
        return 2.0 * r_true
    return r_true * 0.0 + p.multipath_range


def return_variance(r: Any, low: Any, extra: Any, noise_variance: float,
                    variance_per_m: float, low_quality_noise: float) -> tuple[Any, Any]:
    """A return ``r`` [m] and the variance it reports [m^2], ``noise_variance +
    variance_per_m * |r|``; a ``low`` quality one gets the ``extra`` noise [m] and reports
    ``low_quality_noise^2`` more (elementwise; a no-return code keeps its variance floor)."""
    finite = np.isfinite(r)
    var = noise_variance + variance_per_m * np.where(finite, np.abs(r), 0.0)
    r = np.where(low & finite, r + extra, r)
    var = np.where(low, var + low_quality_noise ** 2, var)
    return r, var


def no_return_codes(r: Any, min_range: Any, max_range: Any, dropped: Any) -> Any:
    """REP-117 codes of a return ``r`` [m] (scalars or arrays alike): ``+inf`` beyond
    ``max_range`` or when ``dropped``, ``-inf`` below ``min_range``; what
    :meth:`SonarModel.measure` and each vehicle of :mod:`auv_plant_sim.sim.compiled` apply."""
    r = where(r > max_range, math.inf, r)
    r = where(r < min_range, -math.inf, r)
    return where(dropped, math.inf, r)


class RowStreams:
    """Independent generators, one per batch row, with the ``numpy.random.Generator`` draws
    :meth:`SonarModel.measure` uses: each row draws one scalar as a single sonar with its seed
    would (``size=()``) and broadcasts it over the row's other axes.

    A draw that repeats (the same ``uniform`` or ``random`` call every ping, as the paper's
    noise) is served from blocks drawn ahead per row, doubling up to :attr:`MAX_BLOCK`; any
    other draw first rewinds every generator past the unused values (these draws take one
    64-bit word each, and ``PCG64.advance`` steps back), so each row's stream is exactly the
    scalar one whatever the draw pattern.
    """

    MAX_BLOCK = 1024
    _BLOCKABLE = ('uniform', 'random')

    def __init__(self, seeds: Sequence[int]) -> None:
        self.rows = [np.random.default_rng(int(s)) for s in seeds]
        self._key: tuple[Any, ...] | None = None   # the draw the block holds
        self._block = np.empty((len(self.rows), 0))
        self._pos = 0
        self._size = 1

    def _rewind(self) -> None:
        unused = self._block.shape[1] - self._pos
        if unused:
            for g in self.rows:
                bits = cast(np.random.PCG64, g.bit_generator)   # default_rng's generator
                state = bits.state
                bits.advance(-unused)           # also clears the buffered 32-bit half ...
                rewound: dict[str, Any] = dict(bits.state)
                rewound['has_uint32'] = state['has_uint32']   # ... which word draws keep
                rewound['uinteger'] = state['uinteger']
                bits.state = cast(Any, rewound)
        self._key, self._block, self._pos = None, self._block[:, :0], 0

    def _draw(self, method: str, args: tuple[Any, ...], shape: tuple[int, ...]) -> np.ndarray:
        key = (method, *args)
        if method in self._BLOCKABLE:
            if key != self._key:
                self._rewind()
                self._key, self._size = key, 1
            if self._pos >= self._block.shape[1]:
                self._block = np.array([getattr(g, method)(*args, self._size)
                                        for g in self.rows])
                self._pos, self._size = 0, min(2 * self._size, self.MAX_BLOCK)
            values = self._block[:, self._pos]
            self._pos += 1
        else:
            self._rewind()
            values = np.array([getattr(g, method)(*args, ()) for g in self.rows])
        return np.broadcast_to(values.reshape((-1,) + (1,) * (len(shape) - 1)), shape).copy()

    def uniform(self, low: float, high: float, shape: tuple[int, ...]) -> np.ndarray:
        """Uniform draws in ``[low, high)``, one per row."""
        return self._draw('uniform', (low, high), shape)

    def normal(self, loc: float, scale: float, shape: tuple[int, ...]) -> np.ndarray:
        """Gaussian draws, one per row."""
        return self._draw('normal', (loc, scale), shape)

    def random(self, shape: tuple[int, ...]) -> np.ndarray:
        """Uniform draws in ``[0, 1)``, one per row."""
        return self._draw('random', (), shape)

    def integers(self, low: int, high: int, shape: tuple[int, ...]) -> np.ndarray:
        """Integer draws in ``[low, high)``, one per row."""
        return self._draw('integers', (low, high), shape)


def uniform_noise_amplitude_for_variance(variance: float) -> float:
    """Half-width [m] of the uniform distribution with the given variance [m^2]."""
    return math.sqrt(3.0 * require_range('variance', variance, ge=0.0, unit='m^2'))


def window_list(pairs: Sequence[Sequence[float]]) -> tuple[tuple[float, float], ...]:
    """Convert a YAML list of ``[t_start, t_end]`` pairs to the tuple form SonarParams wants."""
    return tuple((float(a), float(b)) for a, b in pairs)
