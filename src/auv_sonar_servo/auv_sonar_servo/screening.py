"""Why the range estimator's input screening drops sonar returns, in words a user can act on.

Pure (no rclpy). The estimator node drops a return whose ``frame_id`` or ``radiation_type`` is
not the expected one and a return closer than ``1 / max_rate_hz`` (by stamp) to the last used
one. When a cause persists -- :data:`EXPLAIN_AFTER` returns in a row show it -- it is explained
once: the value seen, the parameter that rejects it and how to change it. It is explained again
only after it went away (:data:`CLEAR_AFTER` returns in a row without it) and came back. A
foreign publisher interleaved with the real sonar therefore stays a count on /diagnostics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from auv_msgs_util.namespaces import prefixed_frame

EXPLAIN_AFTER = 5
"""Returns in a row showing a cause before it is explained (0.25 s of a 20 Hz sonar)."""
CLEAR_AFTER = 5
"""Returns in a row without a cause before it counts as gone."""

RADIATION_TYPES = {0: 'ULTRASOUND', 1: 'INFRARED'}
CAUSES = ('frame_id', 'radiation_type', 'rate')
PARAMETER = {'frame_id': 'expected_frame_id', 'radiation_type': 'expected_radiation_type',
             'rate': 'max_rate_hz'}
"""The estimator parameter that decides each cause."""


def frame_mismatch(seen: str, expected: str, prefix: str = '') -> bool:
    """A return from frame ``seen`` is foreign: not ``prefix + expected`` (the vehicle's frame
    prefix, :mod:`auv_msgs_util.namespaces`; ``expected`` empty = any frame)."""
    return bool(expected) and seen != prefixed_frame(prefix, expected)


def type_mismatch(seen: Any, expected: int) -> Any:
    """A return of radiation type ``seen`` is foreign (``expected`` -1 = any type); ``seen``
    may be an array (the estimator pipeline's batch), the result then is one."""
    if isinstance(seen, (int, np.integer)):
        return expected >= 0 and seen != expected
    return (expected >= 0) & (np.asarray(seen) != expected)


def too_fast(interval_s: Any, max_rate_hz: float) -> Any:
    """Two returns ``interval_s`` [s] apart (by stamp) exceed ``max_rate_hz`` [Hz]
    (elementwise for an array of intervals)."""
    return interval_s < 1.0 / max_rate_hz


def frame_explanation(seen: str, expected: str, prefix: str = '') -> str:
    """Returns from ``seen`` dropped because ``expected_frame_id`` is ``expected`` (after the
    frame ``prefix``)."""
    if prefix:
        if seen.startswith(prefix) and seen != prefix:
            return (f'returns from frame {seen!r} dropped: expected {prefix + expected!r} '
                    f'(frame_prefix {prefix!r} + expected_frame_id {expected!r}); set '
                    f"expected_frame_id:={seen[len(prefix):]}, or '' for any frame")
        return (f'returns from frame {seen!r} dropped: expected {prefix + expected!r} '
                f'(frame_prefix {prefix!r} + expected_frame_id {expected!r}); another '
                "vehicle's sonar? check the namespaces and frame_prefix, or set "
                "expected_frame_id:='' for any frame")
    value = seen if seen else "''"
    return (f'returns from frame {seen!r} dropped: expected_frame_id is {expected!r}; '
            f"set expected_frame_id:={value}, or '' for any frame")


def _radiation(kind: int) -> str:
    return f'{kind} ({RADIATION_TYPES[kind]})' if kind in RADIATION_TYPES else str(kind)


def radiation_explanation(seen: int, expected: int) -> str:
    """Returns of radiation type ``seen`` dropped because ``expected_radiation_type`` differs."""
    return (f'returns of radiation_type {_radiation(seen)} dropped: expected_radiation_type '
            f'is {_radiation(expected)}; set expected_radiation_type:={seen}, or -1 for any '
            'type')


def rate_explanation(rate_hz: float, max_rate_hz: float) -> str:
    """A sonar at ``rate_hz`` [Hz] above ``max_rate_hz`` [Hz] loses returns as a flood."""
    return (f'sonar returns arrive at {rate_hz:.4g} Hz, above max_rate_hz {max_rate_hz:g}: '
            f'returns closer than {1e3 / max_rate_hz:.4g} ms to the last used one are dropped '
            f'as a flood; set max_rate_hz:={rate_hz * 1.25:.3g} (or higher)')


@dataclass
class _Latch:
    """On after ``EXPLAIN_AFTER`` observations with the cause, off after ``CLEAR_AFTER``
    without it."""

    on: bool = False
    run: int = 0       # consecutive observations contradicting the current state

    def update(self, present: bool) -> bool:
        """Feed one observation; True when the latch just turned on."""
        if present == self.on:
            self.run = 0
            return False
        self.run += 1
        if self.run >= (EXPLAIN_AFTER if present else CLEAR_AFTER):
            self.on, self.run = present, 0
            return present
        return False


@dataclass
class ScreeningExplainer:
    """Latches the screening causes of one sonar input and words the active ones.

    Attributes
    ----------
    active : dict of str to str
        Cause (one of :data:`CAUSES`) to its explanation, while the cause persists.
    """

    active: dict[str, str] = field(default_factory=dict)
    _latches: dict[str, _Latch] = field(
        default_factory=lambda: {c: _Latch() for c in CAUSES})
    _intervals: list[float] = field(default_factory=list)

    def _update(self, cause: str, present: bool, sentence: str | None) -> str | None:
        turned_on = self._latches[cause].update(present)
        if self._latches[cause].on:
            if present and sentence is not None:
                self.active[cause] = sentence   # keep naming the newest value seen
        else:
            self.active.pop(cause, None)
        return self.active[cause] if turned_on else None

    def forget(self, cause: str) -> None:
        """Start ``cause`` afresh (its parameter changed): explained again if it persists."""
        self._latches[cause] = _Latch()
        self.active.pop(cause, None)
        if cause == 'rate':
            self._intervals = []

    def observe_identity(self, frame_id: str, radiation_type: int, expected_frame_id: str,
                         expected_radiation_type: int, frame_prefix: str = '') -> list[str]:
        """Feed one received return's identity; return the explanations that just began."""
        bad_frame = frame_mismatch(frame_id, expected_frame_id, frame_prefix)
        bad_type = type_mismatch(radiation_type, expected_radiation_type)
        new = [self._update('frame_id', bad_frame,
                            frame_explanation(frame_id, expected_frame_id, frame_prefix)
                            if bad_frame else None),
               self._update('radiation_type', bad_type,
                            radiation_explanation(radiation_type, expected_radiation_type)
                            if bad_type else None)]
        return [s for s in new if s is not None]

    def observe_interval(self, interval_s: float, max_rate_hz: float) -> list[str]:
        """Feed the stamp interval [s] of an in-order, own-identity return to the previous such
        return; return the explanation if the rate cause just began."""
        fast = too_fast(interval_s, max_rate_hz)
        if fast:
            self._intervals = (self._intervals + [interval_s])[-EXPLAIN_AFTER:]
        else:
            self._intervals = []
        rate = (len(self._intervals) / sum(self._intervals)
                if self._intervals and sum(self._intervals) > 0 else float('inf'))
        new = self._update('rate', fast, rate_explanation(rate, max_rate_hz) if fast else None)
        return [] if new is None else [new]
