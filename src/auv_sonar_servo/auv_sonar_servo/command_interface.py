"""How the controller hands its command to the thrusters (pure, no rclpy).

``propeller_speed``: the propeller speed ``n`` [rad/s] as ``sensor_msgs/JointState`` on
``thruster/command`` (joint ``propeller``), for a vehicle whose thruster driver takes a speed.
``wrench``: the surge force ``F = mass_hat beta_hat n|n|`` [N] as ``geometry_msgs/WrenchStamped``
(``wrench.force.x``, body frame) on ``thruster/wrench``, the input of thruster-allocation stacks
(e.g. auv_controllers' and UUV Simulator's thruster managers), which turn a body wrench into
per-thruster commands with their own thrust maps.
"""

from __future__ import annotations

__all__ = ['COMMAND_INTERFACES', 'PROPELLER_SPEED', 'WRENCH', 'COMMAND_TOPICS', 'surge_force']

PROPELLER_SPEED = 'propeller_speed'
WRENCH = 'wrench'
COMMAND_INTERFACES = (PROPELLER_SPEED, WRENCH)
"""The values of the controller parameter ``command_interface``."""
COMMAND_TOPICS = {PROPELLER_SPEED: 'thruster/command', WRENCH: 'thruster/wrench'}
"""The relative topic each interface publishes on."""


def surge_force(n: float, beta_hat: float, mass_hat: float) -> float:
    """The surge force [N] of propeller speed ``n`` [rad/s]: the law's thrust map
    ``beta_hat n|n|`` [m/s^2] (thrust coefficient ``beta_hat`` [m/(s^2 (rad/s)^2)]) times the
    vehicle mass estimate ``mass_hat`` [kg]."""
    return float(mass_hat) * float(beta_hat) * n * abs(n)
