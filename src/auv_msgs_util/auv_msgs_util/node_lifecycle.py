"""What the managed (lifecycle) nodes share: autostart, shutdown, the time-source phrase and
the watch over the publishers of their clock topic.

The estimator and the controller are ``rclpy.lifecycle.LifecycleNode`` s (configure, activate,
deactivate, cleanup, shutdown through ``/<node>/change_state``, as ``ros2 lifecycle set``
uses). Their ``autostart`` parameter (default true) takes them to active in the constructor,
so ``ros2 run`` alone closes the loop; with ``autostart:=false`` they wait in unconfigured.

On sim time each of them, and the plant, says when more than one node publishes its
``/clock``, in its log and on its ``/diagnostics`` (:mod:`auv_msgs_util.node_clock`).
"""

from __future__ import annotations

from typing import Any

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.node import Node

from auv_msgs_util.rclpy_compat import (available_transition_ids, change_state_service,
                                        destroy_lifecycle_state_machine, lifecycle_state_label)
from auv_msgs_util.ros_params import ParamSpec

AUTOSTART = ParamSpec('autostart', True, 'Configure and activate at start-up; false waits in '
                      'unconfigured for /<node>/change_state (ros2 lifecycle set)',
                      read_only=True)


def start(node: LifecycleNode, autostart_on: bool) -> None:
    """Finish a lifecycle node's construction: guard its change_state service against
    transitions its state does not have and, with ``autostart_on``, make it active."""
    _guard_change_state(node)
    if autostart_on:
        autostart(node)


def autostart(node: LifecycleNode) -> None:
    """Take ``node`` from unconfigured to active (configure, then activate)."""
    for name, trigger in (('configure', node.trigger_configure),
                          ('activate', node.trigger_activate)):
        result = trigger()
        if result != TransitionCallbackReturn.SUCCESS:
            raise RuntimeError(f'{node.get_name()}: autostart {name} returned {result}')


def destroy_state_machine(node: LifecycleNode) -> None:
    """Destroy a lifecycle node's state machine; call it after the base ``destroy_node``.

    rclpy's (Jazzy) ``LifecycleNode.destroy_node`` leaves the state machine alive, and the state
    machine holds the node's handle and its five lifecycle services, so the node stayed in the
    ROS graph, its services discoverable and never answered, until the garbage collector broke
    the node object's reference cycles. A second node of the same name on the domain (the next
    graph in one process, ``ros2 lifecycle set``) then met a dead ``change_state`` server.
    """
    destroy_lifecycle_state_machine(node)


def time_source(node: Node) -> str:
    """``'sim time (/clock)'`` or ``'system time'``, as the node's clock runs."""
    return 'sim time (/clock)' if node.get_parameter('use_sim_time').value else 'system time'


def shutdown(node: Node, reason: str) -> None:
    """Log the shutdown once and, for a lifecycle node not yet finalized, run its shutdown
    transition (the controller sends its last zero command there)."""
    node.get_logger().info(f'shutting down: {reason}')
    if isinstance(node, LifecycleNode) and node.context.ok():
        label = lifecycle_state_label(node)
        if label in ('unconfigured', 'inactive', 'active'):
            node.trigger_shutdown()


def _guard_change_state(node: LifecycleNode) -> None:
    # rclpy's change_state service raises RCLError inside the executor (ending the node's
    # spin) for a transition id the current state does not have; answer success=false.
    service = change_state_service(node)
    handle = service.callback

    def checked(request: Any, response: Any) -> Any:
        if not request.transition.label:
            available = available_transition_ids(node)
            if request.transition.id not in available:
                node.get_logger().warn(
                    f'refused transition id {request.transition.id} in state '
                    f'{lifecycle_state_label(node)}: available {sorted(available)}')
                response.success = False
                return response
        return handle(request, response)

    service.callback = checked
