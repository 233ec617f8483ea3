"""Elementwise helpers that take Python scalars or numpy arrays alike (pure, no rclpy).

The pipelines write each rule once with these, so one code path serves a node (batch shape
``()``, Python scalars: no numpy per-call overhead on 0-d arrays) and a batch simulation
(arrays, vectorised).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

_SCALARS = (bool, int, float, np.bool_, np.integer, np.floating)


def where(cond: Any, a: Any, b: Any) -> Any:
    """``a`` where ``cond`` else ``b`` (``a if cond else b`` for a scalar condition)."""
    if isinstance(cond, _SCALARS):
        return a if cond else b
    return np.where(cond, a, b)


def logical_not(cond: Any) -> Any:
    """Elementwise not (``not cond`` for a scalar)."""
    return (not cond) if isinstance(cond, _SCALARS) else ~cond


def isfinite(x: Any) -> Any:
    """Elementwise finiteness (``math.isfinite`` for a scalar)."""
    return math.isfinite(x) if isinstance(x, _SCALARS) else np.isfinite(x)


def any_(cond: Any) -> bool:
    """Any element true."""
    return bool(cond) if isinstance(cond, _SCALARS) else bool(np.any(cond))


def all_(cond: Any) -> bool:
    """Every element true."""
    return bool(cond) if isinstance(cond, _SCALARS) else bool(np.all(cond))
