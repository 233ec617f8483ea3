"""Unit conversions between SI (used on every ROS interface, REP-103) and the paper's units.

The paper (Healey et al., NPS AUV II) reports positions in feet and propeller speeds in rpm;
these helpers are only used where we compare with its figures.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

FT_TO_M: float = 0.3048
"""Metres per foot."""

RPM_TO_RAD_S: float = 2.0 * math.pi / 60.0
"""Radians per second per revolution per minute."""


def ft_to_m(value: ArrayLike) -> np.ndarray | float:
    """Convert feet to metres."""
    return np.multiply(value, FT_TO_M)


def m_to_ft(value: ArrayLike) -> np.ndarray | float:
    """Convert metres to feet."""
    return np.divide(value, FT_TO_M)


def rpm_to_rad_s(value: ArrayLike) -> np.ndarray | float:
    """Convert revolutions per minute to rad/s."""
    return np.multiply(value, RPM_TO_RAD_S)


def rad_s_to_rpm(value: ArrayLike) -> np.ndarray | float:
    """Convert rad/s to revolutions per minute."""
    return np.divide(value, RPM_TO_RAD_S)
