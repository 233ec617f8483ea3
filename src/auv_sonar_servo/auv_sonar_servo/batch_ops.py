"""Elementwise ops that take Python scalars or numpy arrays alike (pure, no rclpy).

The cores write each rule once with these names (``where``, ``minimum``, ``sqrt``, ...), so one
text serves a node (batch shape ``()``, Python floats), a batch simulation (numpy arrays) and
the compiled closed loop (numba, which binds the names to compiled :data:`SCALAR_OPS`). The
module-level functions here choose by the argument types at every call; a rule on a hot path
is :func:`specialise`-d instead: the same code objects with the names bound to
:data:`SCALAR_OPS` (builtins and :mod:`math`, no numpy per-call overhead) or :data:`ARRAY_OPS`
(numpy), once.
"""

from __future__ import annotations

import math
import types
from typing import Any, Callable

import numpy as np

_SCALARS = (bool, int, float, np.bool_, np.integer, np.floating)


def _scalar(*values: Any) -> bool:
    return all(isinstance(v, _SCALARS) for v in values)


def where(cond: Any, a: Any, b: Any) -> Any:
    """``a`` where ``cond`` else ``b`` (``a if cond else b`` for a scalar condition)."""
    if isinstance(cond, _SCALARS):
        return a if cond else b
    return np.where(cond, a, b)


def _select_array(cond: Any, a: Any, b: Any) -> Any:
    if isinstance(a, tuple):
        return tuple(_select_array(cond, ai, bi) for ai, bi in zip(a, b))
    return np.where(cond, a, b)


def select(cond: Any, a: Any, b: Any) -> Any:
    """:func:`where` over nested tuples of components (``a``, ``b`` of the same structure,
    e.g. a state and its covariance): ``a if cond else b`` for a scalar condition."""
    if isinstance(cond, _SCALARS):
        return a if cond else b
    return _select_array(cond, a, b)


def logical_not(cond: Any) -> Any:
    """Elementwise not (``not cond`` for a scalar)."""
    return (not cond) if isinstance(cond, _SCALARS) else ~cond


def isfinite(x: Any) -> Any:
    """Elementwise finiteness (``math.isfinite`` for a scalar)."""
    return math.isfinite(x) if isinstance(x, _SCALARS) else np.isfinite(x)


def minimum(a: Any, b: Any) -> Any:
    """Elementwise minimum (builtin ``min`` for scalars, else ``np.minimum``)."""
    return min(a, b) if _scalar(a, b) else np.minimum(a, b)


def maximum(a: Any, b: Any) -> Any:
    """Elementwise maximum (builtin ``max`` for scalars, else ``np.maximum``)."""
    return max(a, b) if _scalar(a, b) else np.maximum(a, b)


def sqrt(a: Any) -> Any:
    """Elementwise square root (``math.sqrt`` for a scalar; both are correctly rounded)."""
    return math.sqrt(a) if isinstance(a, _SCALARS) else np.sqrt(a)


def _tanh_scalar(a: Any) -> float:
    return float(np.tanh(a))        # numpy's tanh, bit-equal to its array tanh (math's is not)


def tanh(a: Any) -> Any:
    """Elementwise hyperbolic tangent, numpy's on scalars too (a float for a scalar)."""
    return _tanh_scalar(a) if isinstance(a, _SCALARS) else np.tanh(a)


def any_(cond: Any) -> bool:
    """Any element true."""
    return bool(cond) if isinstance(cond, _SCALARS) else bool(np.any(cond))


def all_(cond: Any) -> bool:
    """Every element true."""
    return bool(cond) if isinstance(cond, _SCALARS) else bool(np.all(cond))


def amax(a: Any) -> Any:
    """The largest element (a scalar as it is; NaN if any element is NaN)."""
    return a if isinstance(a, _SCALARS) else np.max(a)


def _same(a: Any) -> Any:
    return a


def _pick(cond: Any, a: Any, b: Any) -> Any:
    return a if cond else b


def _not(cond: Any) -> bool:
    return not cond


#: The ops on Python scalars only (a node's per-message path; no type dispatch).
SCALAR_OPS: dict[str, Callable[..., Any]] = dict(
    where=_pick, select=_pick, logical_not=_not, isfinite=math.isfinite, minimum=min,
    maximum=max, sqrt=math.sqrt, tanh=_tanh_scalar, any_=bool, all_=bool, amax=_same)
#: The ops on numpy arrays only (a batch).
ARRAY_OPS: dict[str, Callable[..., Any]] = dict(
    where=np.where, select=_select_array, logical_not=np.logical_not, isfinite=np.isfinite,
    minimum=np.minimum, maximum=np.maximum, sqrt=np.sqrt, tanh=np.tanh,
    any_=np.any, all_=np.all, amax=np.max)


def specialise(ops: dict[str, Callable[..., Any]],
               *rules: Callable[..., Any]) -> types.SimpleNamespace:
    """The ``rules`` (functions of one module) with the op names bound to ``ops``: the same
    code objects, their globals the module's with ``ops`` and each other's specialisations in
    place of the originals (so a rule calling another calls its specialisation too).

    Returns a namespace of the specialised functions by name.
    """
    scope = dict(rules[0].__globals__)
    scope.update(ops)
    out: dict[str, Any] = {}
    for rule in rules:
        clone = types.FunctionType(rule.__code__, scope, rule.__name__, rule.__defaults__,
                                   rule.__closure__)
        clone.__doc__, clone.__qualname__ = rule.__doc__, rule.__qualname__
        scope[rule.__name__] = out[rule.__name__] = clone
    return types.SimpleNamespace(**out)
