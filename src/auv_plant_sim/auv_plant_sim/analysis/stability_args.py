"""The options of ``auv-servo stability`` (:mod:`auv_plant_sim.analysis.stability` runs it).

Light (the standard library only), so ``auv-servo --help`` builds this parser without
importing the linear analysis (scipy).
"""

from __future__ import annotations

import argparse

__all__ = ['add_arguments']


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auv-servo stability``."""
    parser.add_argument('--scenario', default=None,
                        help="shipped scenario name or YAML file (default: the overlaid sweep's "
                             "scenario from SWEEP_DIR/summary.json, else paper_step)")
    parser.add_argument('--k', metavar='VALUES',
                        help='boundary-layer gains eta/phi [1/s]: V1,V2,... or LO:HI:N[:log]')
    parser.add_argument('--q', metavar='VALUES',
                        help='estimator process noise [m^2/s^5]: V1,V2,... or LO:HI:N[:log]')
    parser.add_argument('--perfect-state', action='store_true',
                        help='analyse the loop on true state instead of the Kalman filter')
    parser.add_argument('--tau-max', type=float, default=20.0,
                        help='upper end of the search [s] (default 20)')
    parser.add_argument('--out', default='out/stability', help='output directory')
    parser.add_argument('--overlay', metavar='SWEEP_DIR',
                        help="draw the analytic boundary over SWEEP_DIR/points.parquet")
