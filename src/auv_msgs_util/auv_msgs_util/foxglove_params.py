"""What the Foxglove bridge (:mod:`auv_msgs_util.foxglove_bridge`) checks and converts: its
address and port, Foxglove parameter names ``/NODE.PARAM``, and parameter values between
Foxglove and ROS."""

from __future__ import annotations

import ipaddress
from typing import Any

import foxglove
from rcl_interfaces.msg import ParameterType as RosParameterType
from rclpy.parameter import Parameter as RosParameter

__all__ = ['check_port', 'is_loopback', 'split_parameter_name', 'to_foxglove_parameter',
           'to_ros_parameter']


def is_loopback(host: str) -> bool:
    """Whether ``host`` names only this machine (``127.0.0.0/8``, ``::1``, ``localhost``)."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def split_parameter_name(name: str) -> tuple[str, str]:
    """``'/ns/node.param.sub'`` -> ``('/ns/node', 'param.sub')`` (Foxglove parameter names).

    Raises
    ------
    ValueError
        If ``name`` is not ``/NODE.PARAM``.
    """
    node, dot, param = name.partition('.')
    if not name.startswith('/') or not dot or not param or node == '/':
        raise ValueError(f"parameter name {name!r} is not allowed: must be '/NODE.PARAM' "
                         "(e.g. '/sliding_mode_controller.lambda2')")
    return node, param


def to_foxglove_parameter(name: str, value: Any) -> Any:
    """A foxglove ``Parameter`` for a ROS parameter value (floats keep their type)."""
    if value is None:
        return foxglove.Parameter(name)
    if isinstance(value, float):
        return foxglove.Parameter(name, value=value, type=foxglove.ParameterType.Float64)
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        value = list(value.tolist() if hasattr(value, 'tolist') else value)
        if value and all(isinstance(v, float) for v in value):
            return foxglove.Parameter(name, value=value,
                                      type=foxglove.ParameterType.Float64Array)
        return foxglove.Parameter(name, value=value)
    return foxglove.Parameter(name, value=value)


def to_ros_parameter(param: str, value: Any, ros_type: int | None) -> RosParameter:
    """A ROS parameter for a value from the client, in the parameter's declared type where
    the value converts losslessly (the app sends 2 for 2.0); otherwise as sent, so the node's
    own validation gives the reason."""
    if ros_type == RosParameterType.PARAMETER_DOUBLE and isinstance(value, int) \
            and not isinstance(value, bool):
        value = float(value)
    elif ros_type == RosParameterType.PARAMETER_INTEGER and isinstance(value, float) \
            and value.is_integer():
        value = int(value)
    elif ros_type == RosParameterType.PARAMETER_DOUBLE_ARRAY and isinstance(value, list) \
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        value = [float(v) for v in value]
    return RosParameter(param, value=value)


def check_port(port: int) -> str | None:
    """Why ``port`` is not a usable TCP port (one line), or None."""
    if not 0 <= port <= 65535:
        return f'--port = {port} is not allowed: must be in [0, 65535] (0 = any free port)'
    return None
