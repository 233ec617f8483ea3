"""The arguments of ``auv-servo analyze`` (:mod:`auv_plant_sim.analysis.cli` runs it).

Light (the standard library only), so ``auv-servo --help`` builds this parser without
importing the bag decoding and the plots.
"""

from __future__ import annotations

import argparse

__all__ = ['add_arguments']


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-servo analyze``."""
    parser.add_argument('bag', metavar='BAG', help='bag folder or .mcap file')
    parser.add_argument('--out', metavar='DIR', default=None,
                        help='output directory for metrics.json and PNG plots '
                             '(default: out/analysis/<bag name>)')
    parser.add_argument('--compare', metavar='BAG2', nargs='+', default=[],
                        help='further bags overlaid on the same plots')
    parser.add_argument('--setpoint', metavar='M', type=float, default=None,
                        help='setpoint in the target frame [m] (default: from the bag)')
    parser.add_argument('--target-position', metavar='M', type=float, default=None,
                        help='sonar target position in odom [m] (default: derived)')
    parser.add_argument('--namespace', metavar='NS', default=None,
                        help='analyse the vehicle in namespace NS (e.g. /auv1); default: '
                             'every vehicle of the bag, one section each')
