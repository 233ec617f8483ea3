"""The arguments of ``auv-servo sweep`` (:mod:`auv_plant_sim.sweep.cli` validates and runs
them).

Light (the standard library only), so ``auv-servo --help`` builds this parser without
importing the sweep engines (numpy, Dask).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from auv_plant_sim.metrics.schema import LATE_WINDOW_S

__all__ = ['VERDICT_EPILOG', 'add_arguments']

#: What ``auv-servo sweep --help`` says about the stability verdict.
VERDICT_EPILOG = (
    'Each run gets a stability verdict from the peak-to-peak position over its last 3 '
    '--window windows, against a floor of max(10 % of the step, 6 sigma of the sonar '
    'noise): stable when the last two windows are within the floor; unstable when it '
    'diverges or oscillates above the floor without decaying (an oscillation above the floor '
    'is never stable); undetermined when the run is too short to tell (still decaying above '
    'the floor, an oscillation slower than the window, or shorter than 3 windows). '
    'Undetermined runs give a warning naming a --duration (and --window) that decides them; '
    'summary.json holds fraction_stable, fraction_unstable and fraction_undetermined.')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-servo sweep`` (and the verdict's epilog of its ``--help``)."""
    parser.epilog = VERDICT_EPILOG
    parser.add_argument('--scenario', default='paper_step', metavar='NAME|FILE.yaml',
                        help='shipped scenario name or a scenario YAML file (default paper_step)')
    parser.add_argument('--grid', action='append', metavar='SECTION.FIELD=V1,V2,...',
                        help='grid values of one scenario field (repeatable), '
                             'e.g. plant.tau=0,0.5,1')
    parser.add_argument('--random', action='append', metavar='SECTION.FIELD=LOW:HIGH',
                        help='uniform random values of a field, --samples draws (repeatable)')
    parser.add_argument('--samples', type=int, default=0, metavar='N',
                        help='random draws of the --random fields (crossed with the grid)')
    parser.add_argument('--seeds', type=int, default=8, metavar='N',
                        help='noise seeds per point: scenario seed + 0 .. N-1 (default 8)')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help="simulated seconds per run (default: the scenario's duration_s)")
    parser.add_argument('--window', type=float, default=LATE_WINDOW_S, metavar='S',
                        help='late window for p2p, propeller std and the stability verdict '
                             f'(default {LATE_WINDOW_S:g} s; the verdict uses the last 3 windows)')
    parser.add_argument('--out', type=Path, required=True, metavar='DIR',
                        help='output directory (runs.parquet, points.parquet, summary.json, PNG)')
    engine = parser.add_mutually_exclusive_group()
    engine.add_argument('--workers', type=int, default=None, metavar='N',
                        help='start a Dask LocalCluster of N worker processes on loopback')
    engine.add_argument('--scheduler', default=None, metavar='tcp://HOST:PORT',
                        help='run on an existing Dask distributed scheduler')
    parser.add_argument('--jobs', type=int, default=None, metavar='N',
                        help='in-process engine: run chunks on N local processes (default and '
                             '0: one per core; 1: all in this process)')
    parser.add_argument('--resume', action='store_true',
                        help='continue an interrupted sweep in DIR (finished chunks are kept)')
    parser.add_argument('--chunk-runs', type=int, default=None, metavar='N',
                        help='runs per vectorised chunk (default: what fits 512 MB of '
                             'histories, see docs/sweeps.md)')
    parser.add_argument('--overlay-analytic', action='store_true',
                        help='draw the linearised stability boundary on the heat maps '
                             '(needs auv_plant_sim.analysis.linear)')
