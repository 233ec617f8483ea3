"""The one place that touches rclpy's private names (underscore attributes, ``rclpy.impl``).

Every other module of ``src/`` reaches rclpy internals through a function here
(``tests/test_library_compat.py`` scans for the names and fails elsewhere), so an rclpy
upgrade is checked in one file: each function says which internal it reads and why no public
API does it, and the tests exercise each one against the installed rclpy and fail when its
major.minor differs from :data:`CHECKED_ON`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

if TYPE_CHECKING:
    from rclpy.lifecycle import LifecycleNode
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.service import Service
    from rclpy.time_source import TimeSource

__all__ = ['CHECKED_ON', 'allows_undeclared_parameters', 'available_transition_ids',
           'change_state_service', 'destroy_lifecycle_state_machine',
           'detach_clock_subscription', 'lifecycle_state_label', 'parameter_overrides',
           'rcl_error_class']

#: the rclpy version (``importlib.metadata.version('rclpy')``, Jazzy) these functions were
#: checked against
CHECKED_ON = '7.1.5'


def rcl_error_class() -> type[Exception]:
    """The exception rcl raises for a failed call (``rclpy.init`` refusing its arguments, ...).

    Touches ``rclpy.impl.implementation_singleton.rclpy_implementation.RCLError`` (the
    ``rclpy._rclpy_pybind11`` extension): rclpy re-exports no name for it (``rclpy.exceptions``
    has none), and ``rclpy.init`` raises it unwrapped.
    """
    error: type[Exception] = _rclpy.RCLError
    return error


def parameter_overrides(node: Node) -> dict[str, Parameter]:
    """The start-up overrides rcl gave ``node`` (``-p``, its ``--params-file`` sections), by
    name; ``{}`` for a node object without them.

    Touches ``Node._parameter_overrides`` and returns that dict itself: a change to it (an
    INTEGER override replaced by the DOUBLE a double parameter means) is what the next
    ``declare_parameter`` of that name takes. rclpy reads the overrides only inside
    ``declare_parameter`` and has no accessor for the ones that name no declared parameter.
    """
    overrides: dict[str, Parameter] = getattr(node, '_parameter_overrides', {})
    return overrides


def allows_undeclared_parameters(node: Node) -> bool:
    """Whether ``node`` was created with ``allow_undeclared_parameters=True``.

    Touches ``Node._allow_undeclared_parameters``: the constructor argument is kept only
    there (no getter; ``set_parameters`` reads it to decide on an undeclared name).
    """
    return bool(node._allow_undeclared_parameters)


def lifecycle_state_label(node: LifecycleNode) -> str:
    """The label of ``node``'s current lifecycle state (``'unconfigured'``, ``'active'``, ...).

    Touches ``LifecycleNode._state_machine.current_state`` (an ``(id, label)`` pair): rclpy
    serves the state only through the node's ``get_state`` service, which a caller in the
    node's own process would have to call and spin for.
    """
    state: Any = node._state_machine.current_state
    return str(state[1])


def available_transition_ids(node: LifecycleNode) -> set[int]:
    """The ids of the transitions ``node``'s current lifecycle state has.

    Touches ``LifecycleNode._state_machine.available_transitions`` (``(id, label, ...)``
    tuples): as for the state, rclpy offers them only through the
    ``get_available_transitions`` service.
    """
    return {t[0] for t in node._state_machine.available_transitions}


def change_state_service(node: LifecycleNode) -> Service:
    """``node``'s ``/<node>/change_state`` service (its ``callback`` may be wrapped).

    Touches ``LifecycleNode._service_change_state``: rclpy creates the five lifecycle services
    in the constructor and keeps no public reference to them.
    """
    service: Service = node._service_change_state
    return service


def destroy_lifecycle_state_machine(node: LifecycleNode) -> None:
    """Destroy ``node``'s lifecycle state machine (after the base ``destroy_node``).

    Touches ``LifecycleNode._state_machine.destroy_when_not_in_use()``: rclpy's (Jazzy)
    ``LifecycleNode.destroy_node`` leaves the state machine, which holds the node's handle and
    its lifecycle services, to the garbage collector, and nothing public destroys it.
    """
    node._state_machine.destroy_when_not_in_use()


def detach_clock_subscription(node: Node) -> TimeSource | None:
    """Destroy the ``/clock`` subscription of ``node``'s time source and return that source;
    ``None`` (nothing changed) when the node has no time source or it has no subscription.

    The source stays attached to the node's clocks: its ``clock_callback`` still sets them.
    Touches ``Node._time_source`` and ``TimeSource._clock_sub``: rclpy has no accessor for a
    node's time source, and its public way to drop the subscription
    (``ros_time_is_active = False``, ``detach_node``) also takes the clocks off sim time.
    """
    source = getattr(node, '_time_source', None)
    sub = getattr(source, '_clock_sub', None)
    if source is None or sub is None:
        return None
    node.destroy_subscription(sub)
    source._clock_sub = None
    found: TimeSource = source
    return found
