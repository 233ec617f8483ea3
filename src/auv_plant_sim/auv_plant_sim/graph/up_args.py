"""The arguments of ``auv-servo up`` (:mod:`auv_plant_sim.graph.up` runs it).

Light: the standard library only, so ``auv-servo --help`` builds this parser without importing
rclpy or the nodes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ['RESPAWN_DELAY_S', 'STOP_TIMEOUT_S', 'add_arguments']

#: Wall seconds between a node's exit and its restart with ``--respawn``.
RESPAWN_DELAY_S = 1.0
#: Wall seconds each node has to exit after SIGINT (then SIGTERM, then SIGKILL, each as long).
STOP_TIMEOUT_S = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-servo up``."""
    parser.description = (
        'Start the node graph as separate processes, as ros2 launch auv_plant_sim '
        'sim.launch.py does (the same bringup description), on this shell\'s ROS domain: '
        'per vehicle the plant, the range estimator and the controller (--servo-only: the '
        "last two, for a vehicle's own drivers). Each output line is prefixed with its node's "
        'name; Ctrl-C or SIGTERM stops every node (the bag finished); a node that dies stops '
        'the graph with an error naming it, unless --respawn restarts it.')
    parser.add_argument('--vehicles', type=int, default=1, metavar='N',
                        help='N vehicles in /auv1 ... /auvN on one /clock, vehicle i with '
                             'seed + i - 1 (default 1, no namespace)')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='with one vehicle, its namespace (default: none)')
    parser.add_argument('--params-file', action='extend', nargs='+', default=[],
                        metavar='FILE',
                        help='parameter files applied to every node after its shipped one, in '
                             'order (sections /**/<node>: ...; repeatable)')
    parser.add_argument('--record', type=Path, default=None, metavar='DIR',
                        help='also start the recorder on every graph topic into bag folder DIR')
    parser.add_argument('--overwrite', action='store_true',
                        help='with --record: replace an existing bag in DIR (default: refuse)')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help='stop the graph after S seconds of its clock: sim time (/clock) '
                             'on sim time, else wall time (default: run until Ctrl-C)')
    parser.add_argument('--sim-speed', type=float, default=1.0, metavar='X',
                        help='simulated seconds per wall second of the plant owning /clock '
                             '(default 1.0; 0 = as fast as possible)')
    parser.add_argument('--servo-only', action='store_true',
                        help='only the range estimator and the controller (no plant): the '
                             "vehicle's drivers publish sonar/range and take the command")
    parser.add_argument('--use-sim-time', action='store_true',
                        help='with --servo-only: run on /clock (default: the system clock)')
    parser.add_argument('--respawn', action='store_true',
                        help='restart a node that exits (as launch_ros respawn=True) instead '
                             'of stopping the graph; one that exits 2 (bad arguments or '
                             'parameters) is not restarted')
    parser.add_argument('--respawn-delay', type=float, default=RESPAWN_DELAY_S, metavar='S',
                        help=f'wall seconds before a restart (default {RESPAWN_DELAY_S:g})')
    parser.add_argument('--stop-timeout', type=float, default=STOP_TIMEOUT_S, metavar='S',
                        help='wall seconds each node has to exit after SIGINT before SIGTERM, '
                             f'then SIGKILL (default {STOP_TIMEOUT_S:g})')
