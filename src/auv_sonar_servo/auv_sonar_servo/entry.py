"""Console scripts of the two nodes (:func:`auv_msgs_util.entry.run_entry`: an interrupt while
they import ends them with one line, status 130 / 143; once spinning, a node stops cleanly)."""

from __future__ import annotations

from typing import NoReturn

from auv_msgs_util.entry import main_of, run_entry

__all__ = ['range_estimator', 'sliding_mode_controller']


def range_estimator() -> NoReturn:
    """Console script ``range_estimator``."""
    run_entry('range_estimator', main_of('auv_sonar_servo.range_estimator_node'))


def sliding_mode_controller() -> NoReturn:
    """Console script ``sliding_mode_controller``."""
    run_entry('sliding_mode_controller', main_of('auv_sonar_servo.sliding_mode_controller_node'))
