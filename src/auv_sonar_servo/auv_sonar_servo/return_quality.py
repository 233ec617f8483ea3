"""Signal quality of a sonar return, from the variance its driver reports (pure, no rclpy).

sensor_msgs/Range carries a per-return ``variance`` [m^2] (0 = unknown). Two rules, applied
by :meth:`~auv_sonar_servo.range_estimator.RangeEstimator.update` before the gate:

* a return reporting a variance above ``max_return_variance`` is of low quality: dropped
  before the filter (status ``invalid``) and counted as ``low_quality``;
* with ``use_return_variance`` the Kalman update takes the return's own variance as its
  measurement noise ``R`` (one known, finite and > 0), else the configured
  ``measurement_noise``.

Both are elementwise on Python floats and batch arrays alike.
"""

from __future__ import annotations

from typing import Any

from auv_sonar_servo.batch_ops import isfinite, where

__all__ = ['low_quality', 'measurement_R']


def low_quality(variance: Any, max_return_variance: Any) -> Any:
    """The return's reported ``variance`` [m^2] is above ``max_return_variance`` [m^2]
    (NaN and 0, unknown, never are)."""
    return variance > max_return_variance


def measurement_R(variance: Any, R: Any, use_return_variance: bool) -> Any:
    """Measurement noise [m^2] of the update: the return's ``variance`` [m^2] when
    ``use_return_variance`` and it is known (finite, > 0), else the configured ``R``."""
    if not use_return_variance:
        return R
    return where(isfinite(variance) & (variance > 0.0), variance, R)
