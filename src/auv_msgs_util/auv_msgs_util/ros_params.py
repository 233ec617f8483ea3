"""Declarative ROS 2 parameters for the thin nodes: one table per node, descriptors with units
and ranges, integer-to-double coercion, and validation by the pure cores.

A node lists :class:`ParamSpec` rows, calls :func:`declare_parameters`, and gives
:func:`install_parameter_handlers` a function that applies a batch of changes to its core
(raising ``ValueError`` to refuse them). A refused set keeps the old value and returns the
core's one-line reason, which ``ros2 param set`` prints as ``Setting parameter failed: ...``.

A name that no declared parameter has is never silently ignored: an override at start-up
(``-p``, the node's own or the ``/**`` section of a ``--params-file``) is a WARN naming the
closest declared names, or a ``ValueError`` with ``strict_parameters:=true``; a set from a
parameter client (``ros2 param set/load``, Foxglove) is refused with the same sentence.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from builtin_interfaces.msg import Time
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.node import Node
from rclpy.parameter import Parameter

from auv_msgs_util.errors import UserError
from auv_msgs_util.node_clock import watch_clock
from auv_msgs_util.rclpy_compat import allows_undeclared_parameters, parameter_overrides

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
          list: ParameterType.PARAMETER_DOUBLE_ARRAY}
_TYPE_NAMES = {bool: 'bool', int: 'int', float: 'double', str: 'string', list: 'double[]'}


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    Attributes
    ----------
    name : str
        Parameter name.
    default : bool, int, float or str
        Default value; its Python type fixes the parameter type.
    description : str
        What it is, with its unit.
    low, high : float, optional
        Inclusive range published in the descriptor (both needed for a range).
    read_only : bool
        True where a live change cannot be honoured (rates, seeds, topology).
    choices : tuple of str
        Allowed values of a string parameter (listed in ``additional_constraints``).
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()

    @property
    def type(self) -> type:
        """Python type of the parameter."""
        return type(self.default)

    @property
    def type_name(self) -> str:
        """ROS name of the parameter type (``double``, ``int``, ``bool``, ``string``, ...)."""
        return _TYPE_NAMES[self.type]

    def constraints(self, bound: Callable[[Any], str] = '{:g}'.format) -> list[str]:
        """The range (``bound`` formats its ends), the choices and ``read-only``, as text."""
        parts = []
        if self.low is not None and self.high is not None:
            parts.append(f'[{bound(self.low)}, {bound(self.high)}]')
        if self.choices:
            parts.append('{' + ', '.join(self.choices) + '}')
        if self.read_only:
            parts.append('read-only')
        return parts

    def descriptor(self) -> ParameterDescriptor:
        """The ParameterDescriptor advertised for this parameter."""
        d = ParameterDescriptor(name=self.name, type=_TYPES[self.type],
                                description=self.description, read_only=self.read_only)
        constraints = []
        if self.low is not None and self.high is not None:
            if self.type is float:
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(self.low), to_value=float(self.high), step=0.0)]
            elif self.type is int:
                d.integer_range = [IntegerRange(from_value=int(self.low),
                                                to_value=int(self.high), step=1)]
        if self.choices:
            constraints.append('one of: ' + ', '.join(self.choices))
        d.additional_constraints = '; '.join(constraints)
        return d


STRICT_PARAMETERS = ParamSpec(
    'strict_parameters', False, 'An override at start-up naming no declared parameter is an '
    'error (exit 2) instead of a WARN', read_only=True)
FRAME_PREFIX = ParamSpec(
    'frame_prefix', '', "Prefix of every frame_id (auv1/ gives auv1/sonar, auv1/odom, "
    "auv1/base_link, auv1/sonar_target); empty = from the node's namespace (/auv1 gives auv1/), "
    "/ = none", read_only=True)
"""In the PARAMS of the three vehicle nodes; resolved by ``namespaces.resolve_frame_prefix``."""
COMMON_PARAMS: tuple[ParamSpec, ...] = (STRICT_PARAMETERS,)
"""Declared on every node by :func:`declare_parameters` (and listed by ``--help``)."""


class UnknownParameterError(ParameterNotDeclaredException):
    """A parameter name that the node does not declare; the message names the closest ones.

    A subclass of rclpy's ``ParameterNotDeclaredException``, so rclpy's parameter services
    return its message as the refusal reason.
    """

    def __init__(self, message: str) -> None:
        Exception.__init__(self, message)


def unknown_parameter_message(node_name: str, name: str, declared: Iterable[str]) -> str:
    """``unknown parameter 'lamda2' for /node; did you mean 'lambda2'?`` (one line).

    The suggestions are the closest names by ``difflib.get_close_matches`` (ties within 0.05
    of the best ratio); without a close name it lists every declared name.
    """
    declared = sorted(declared)
    ratio = {d: difflib.SequenceMatcher(None, name, d).ratio() for d in declared}
    close = difflib.get_close_matches(name, declared, n=3, cutoff=0.6)
    close = [c for c in close if ratio[c] >= ratio[close[0]] - 0.05]   # only the closest
    hint = ('did you mean ' + ' or '.join(map(repr, close)) + '?' if close
            else 'declared are: ' + ', '.join(declared))
    return f'unknown parameter {name!r} for {node_name}; {hint}'


def _declared_names(node: Node) -> list[str]:
    # every declared name: no prefix filter, DEPTH_RECURSIVE (0)
    names: list[str] = node.list_parameters([], 0).names
    return names


def check_parameter_overrides(node: Node, strict: bool) -> list[str]:
    """Report start-up overrides of ``node`` that name no declared parameter; return the lines.

    rcl gives a node only its own overrides (``-p``, its own and the ``/**`` sections of a
    parameter file), so other nodes' sections are never seen here. Each unknown name is one
    WARN; with ``strict`` a ``ValueError`` carries them all in one line instead.
    """
    declared = set(_declared_names(node))
    unknown = sorted(set(parameter_overrides(node)) - declared)
    lines = [unknown_parameter_message(node.get_fully_qualified_name(), name, declared)
             for name in unknown]
    if lines and strict:
        raise UserError('; '.join(lines) + ' (strict_parameters is true)')
    for line in lines:
        node.get_logger().warning(line + ' (not applied)')
    return lines


def declare_parameters(node: Node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare every spec and :data:`COMMON_PARAMS` on ``node`` (overrides from YAML / ``-p``
    apply), check the overrides for unknown names (:func:`check_parameter_overrides`), start
    the watch over the publishers of its clock topic (``node_clock.watch_clock``: every
    node that declares its parameters here warns of a second ``/clock`` publisher), and
    return the values.

    A string parameter whose override is not among its ``choices`` raises ``ValueError``.
    """
    values = {}
    overrides = parameter_overrides(node)
    specs = tuple(specs)
    names = {s.name for s in specs}
    for spec in specs + tuple(c for c in COMMON_PARAMS if c.name not in names):
        given = overrides.get(spec.name)
        if given is not None:
            # `-p eta:=2` or a YAML `2` arrives as an INTEGER: take it as the double it means
            if spec.type is float and given.type_ == Parameter.Type.INTEGER:
                overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE,
                                                 float(given.value))
            elif spec.type is list and given.type_ == Parameter.Type.INTEGER_ARRAY:
                overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE_ARRAY,
                                                 [float(v) for v in given.value])
        value = node.declare_parameter(spec.name, spec.default, spec.descriptor()).value
        if spec.type is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if spec.type is list:
            value = [float(v) for v in value]
        if spec.choices and value not in spec.choices:
            raise UserError(f'{spec.name} = {value!r} is not allowed: must be one of '
                             + ', '.join(repr(c) for c in spec.choices))
        values[spec.name] = value
    check_parameter_overrides(node, bool(values[STRICT_PARAMETERS.name]))
    watch_clock(node)
    return values


def install_parameter_handlers(node: Node, specs: Sequence[ParamSpec],
                               apply: Callable[[dict[str, Any]], None]) -> None:
    """Coerce integers given for doubles, validate string choices, and hand changes to ``apply``.

    ``apply(changes)`` receives ``{name: value}`` for the parameters being set; it must apply
    all of them or raise ``ValueError`` (its message becomes the rejection reason).
    """
    by_name = {s.name: s for s in specs}

    def pre_set(parameters: list[Parameter]) -> list[Parameter]:
        out = []
        for param in parameters:
            if not node.has_parameter(param.name) and not allows_undeclared_parameters(node):
                message = unknown_parameter_message(node.get_fully_qualified_name(),
                                                    param.name, _declared_names(node))
                node.get_logger().warning(message + ' (set refused)')
                raise UnknownParameterError(message)
            spec = by_name.get(param.name)
            if (spec is not None and spec.type is float
                    and param.type_ == Parameter.Type.INTEGER):
                param = Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
            elif (spec is not None and spec.type is list
                    and param.type_ == Parameter.Type.INTEGER_ARRAY):
                param = Parameter(param.name, Parameter.Type.DOUBLE_ARRAY,
                                  [float(v) for v in param.value])
            out.append(param)
        return out

    def on_set(parameters: list[Parameter]) -> SetParametersResult:
        changes = {}
        for param in parameters:
            spec = by_name.get(param.name)
            if spec is None:
                continue  # e.g. use_sim_time, handled by rclpy
            value = param.value
            if spec.type is float and isinstance(value, float) and math.isnan(value):
                return SetParametersResult(
                    successful=False, reason=f'{param.name} = nan is not allowed: must be a '
                                             'finite number')
            if spec.choices and value not in spec.choices:
                return SetParametersResult(
                    successful=False, reason=f'{param.name} = {value!r} is not allowed: must '
                                             'be one of ' + ', '.join(map(repr, spec.choices)))
            changes[param.name] = value
        if changes:
            try:
                apply(changes)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc).splitlines()[0])
        return SetParametersResult(successful=True)

    node.add_pre_set_parameters_callback(pre_set)
    node.add_on_set_parameters_callback(on_set)


def format_parameter_help(specs: Sequence[ParamSpec]) -> str:
    """A ``--help`` table of the declared parameters: name, type, default, range, meaning."""
    lines = []
    for spec in specs:
        kind = spec.type_name
        extra = spec.constraints()
        default = f'{spec.default:g}' if isinstance(spec.default, float) else repr(spec.default)
        lines.append(f'  {spec.name} ({kind}, default {default}'
                     + (', ' + ', '.join(extra) if extra else '') + ')')
        lines.append(f'      {spec.description}')
    return '\n'.join(lines)


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Any:
    """Integer nanoseconds to builtin_interfaces/Time."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def clock_ns_function(clock: Any) -> Callable[[], int]:
    """A function returning ``clock``'s now in ns without building an rclpy ``Time`` (about
    2 us instead of 4.6 us a call: the recorder calls it once per message, the estimator and
    the controller once per return and cycle); the same reading as
    ``clock.now().nanoseconds``."""
    handle = clock.handle

    def now_ns() -> int:
        with handle:
            return handle.get_now().nanoseconds
    return now_ns
