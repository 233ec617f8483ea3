"""Console scripts ``auv-servo`` and ``plant_sim`` (:func:`auv_msgs_util.entry.run_entry`: an
interrupt while they import or parse ends them with one line, status 130 / 143)."""

from __future__ import annotations

import sys
from typing import Callable, NoReturn

from auv_msgs_util.entry import main_of, run_entry

__all__ = ['auv_servo', 'plant_sim']


def _load_auv_servo() -> Callable[[], int]:
    from auv_plant_sim import cli
    args = cli.parse_args(sys.argv[1:])     # imports the chosen sub-command's module
    return lambda: cli.run_args(args)


def auv_servo() -> NoReturn:
    """Console script ``auv-servo`` (:func:`auv_plant_sim.cli.main`)."""
    run_entry('auv-servo', _load_auv_servo)


def plant_sim() -> NoReturn:
    """Console script ``plant_sim`` (:func:`auv_plant_sim.plant.node.main`)."""
    run_entry('plant_sim', main_of('auv_plant_sim.plant.node'))
