"""The arguments of ``auv-servo reestimate`` (:mod:`auv_plant_sim.analysis.reestimate` runs it).

Light (the standard library only), so ``auv-servo --help`` builds this parser without
importing the bag modules and the estimator pipeline.
"""

from __future__ import annotations

import argparse

__all__ = ['add_arguments']


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-servo reestimate``."""
    parser.add_argument('bag', metavar='BAG', help='recorded bag folder or .mcap file')
    parser.add_argument('--params', metavar='FILE.yaml', default=None,
                        help='ROS parameter file (range_estimator: ros__parameters: {...}), '
                             'e.g. a `ros2 param dump /range_estimator`; applied over the '
                             "node's code defaults (default: the shipped "
                             'config/range_estimator.yaml)')
    parser.add_argument('--set', metavar='NAME=VALUE', action='append', default=[],
                        help='override one estimator parameter (repeatable) over the '
                             '--params file or the shipped YAML, e.g. '
                             '--set process_noise=0.001')
    parser.add_argument('--out', metavar='BAG2', default=None,
                        help='new bag folder (default: <BAG>_reestimated)')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing bag in BAG2 (default: refuse)')
    parser.add_argument('--namespace', metavar='NS', default=None,
                        help='the vehicle of a multi-vehicle bag to re-estimate (e.g. /auv1; '
                             "default: the bag's only vehicle)")
