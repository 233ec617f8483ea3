"""Unit conversions between SI (used on every ROS interface, REP-103) and the paper's units.

The paper (Healey et al., NPS AUV II) reports positions in feet and propeller speeds in rpm;
these factors are only used where we compare with its figures.
"""

from __future__ import annotations

import math

FT_TO_M: float = 0.3048
"""Metres per foot."""

RPM_TO_RAD_S: float = 2.0 * math.pi / 60.0
"""Radians per second per revolution per minute."""
