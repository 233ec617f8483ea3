"""Parameter validation shared by the pure cores and the ROS nodes.

Every check raises :class:`~auv_msgs_util.errors.UserError` (a ValueError) with one line naming
the field, the value given and the allowed range, e.g.
``phi = -1.0 is not allowed: must be > 0 (m/s)``.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

from auv_msgs_util.errors import UserError


def _fmt(value: Any) -> str:
    return repr(value) if isinstance(value, str) else f'{value}'


def require_finite(name: str, value: Any, unit: str = '') -> float:
    """Return ``value`` as float, or raise ValueError if it is not a finite real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            value = float(value)  # numpy scalars
        except (TypeError, ValueError):
            raise UserError(
                f'{name} = {_fmt(value)} is not allowed: must be a finite number'
                + (f' ({unit})' if unit else '')) from None
    value = float(value)
    if not math.isfinite(value):
        raise UserError(f'{name} = {value} is not allowed: must be a finite number'
                         + (f' ({unit})' if unit else ''))
    return value


def require_range(name: str, value: Any, *, gt: float | None = None, ge: float | None = None,
                  lt: float | None = None, le: float | None = None, unit: str = '',
                  allow_inf: bool = False) -> float:
    """Check ``value`` against open/closed bounds and return it as float.

    Parameters
    ----------
    name : str
        Field name used in the error message.
    value : number
        Value to check. NaN is always rejected; +inf only when ``allow_inf``.
    gt, ge, lt, le : float, optional
        Strict / inclusive lower and upper bounds.
    unit : str
        Unit shown in the message.
    """
    if allow_inf and isinstance(value, (int, float)) and not isinstance(value, bool) \
            and value == math.inf:
        v = math.inf
    else:
        v = require_finite(name, value, unit)
    parts = []
    if gt is not None:
        parts.append(f'> {gt}')
    if ge is not None:
        parts.append(f'>= {ge}')
    if lt is not None:
        parts.append(f'< {lt}')
    if le is not None:
        parts.append(f'<= {le}')
    ok = ((gt is None or v > gt) and (ge is None or v >= ge)
          and (lt is None or v < lt) and (le is None or v <= le))
    if not ok:
        raise UserError(f'{name} = {v} is not allowed: must be {" and ".join(parts)}'
                         + (f' ({unit})' if unit else ''))
    return v


def require_int(name: str, value: Any, *, ge: int | None = None, le: int | None = None) -> int:
    """Check that ``value`` is an integer within bounds and return it."""
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise UserError(f'{name} = {_fmt(value)} is not allowed: must be an integer')
    bounds = []
    if ge is not None:
        bounds.append(f'>= {ge}')
    if le is not None:
        bounds.append(f'<= {le}')
    if (ge is not None and value < ge) or (le is not None and value > le):
        raise UserError(f'{name} = {value} is not allowed: must be an integer '
                        f'{" and ".join(bounds)}')
    return int(value)


def require_divider(name: str, rate_hz: float, base_name: str, base_hz: float) -> int:
    """Base periods per period of ``rate_hz`` [Hz] (a sonar or control rate against the plant
    rate ``base_hz``): ``base_hz / rate_hz``, which must be a whole number >= 1."""
    ratio = base_hz / rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise UserError(f'{name} = {rate_hz} is not allowed: must divide {base_name} = '
                        f'{base_hz} (Hz)')
    return int(round(ratio))


def require_choice(name: str, value: Any, choices: Iterable[str]) -> str:
    """Check that ``value`` is one of ``choices`` and return it."""
    choices = tuple(choices)
    if value not in choices:
        raise UserError(f'{name} = {_fmt(value)} is not allowed: must be one of '
                         + ', '.join(repr(c) for c in choices))
    return value


def require_range_array(name: str, value: Any, **bounds: Any) -> Any:
    """Like :func:`require_range`, for a scalar or an array of per-scenario values.

    Returns a float for scalar input and a read-only float ndarray otherwise. The first
    offending element is named in the error.
    """
    import numpy as np

    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else value
    if isinstance(arr, str) or arr.ndim == 0:
        return require_range(name, value if isinstance(value, str) else float(arr), **bounds)
    for index, element in np.ndenumerate(arr):
        require_range(f'{name}{list(index)}', float(element), **bounds)
    arr = arr.copy()
    arr.setflags(write=False)
    return arr
