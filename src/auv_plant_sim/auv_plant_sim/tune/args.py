"""The arguments of ``auv-servo tune`` (:mod:`auv_plant_sim.tune.cli` validates and runs them).

Light (the standard library only), so ``auv-servo --help`` builds this parser without
importing Optuna, numpy or the engines.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from auv_plant_sim.metrics.schema import LATE_WINDOW_S

__all__ = ['DEFAULT_BATCH', 'DEFAULT_DURATION_S', 'DEFAULT_HELD_OUT_SAMPLES',
           'DEFAULT_HELD_OUT_SEEDS', 'INFEASIBLE_VALUE', 'SAMPLERS', 'TUNE_EPILOG',
           'add_arguments']

#: Simulated seconds per run by default [s] (long enough for the verdict's 3 late windows
#: after the transient).
DEFAULT_DURATION_S = 120.0
#: Trials evaluated together in one batch of the compiled engine.
DEFAULT_BATCH = 8
#: Held-out plant samples and noise seeds of the final check (fresh draws, fresh seeds).
DEFAULT_HELD_OUT_SAMPLES = 64
DEFAULT_HELD_OUT_SEEDS = 2

#: What CMA-ES (``--sampler cmaes``, no constraints) is told for an infeasible trial, plus the
#: sum of its constraint violations (above any feasible trial's objective).
INFEASIBLE_VALUE = 1e9

_PENALTY = f'{INFEASIBLE_VALUE:.0e}'.replace('e+0', 'e')    # '1e9'

#: The Optuna samplers of ``--sampler``.
SAMPLERS = ('tpe', 'cmaes')

#: What ``auv-servo tune --help`` says about the search.
TUNE_EPILOG = (
    'Each trial is one candidate of the --tune fields, run on every --uncertain plant sample '
    '(--samples uniform draws) x --seeds noise seeds; its objective is the mean over those '
    'runs. A candidate is feasible when every run is stable (the sweep verdict) and never '
    'comes closer to the target than the controller\'s min_standoff (and, with '
    '--max-propeller-std / --max-saturation, no run\'s late propeller std / time in '
    'saturation is above it). The sampler is TPE with these constraints, or CMA-ES '
    f'(--sampler cmaes), which takes no constraints: it is told {_PENALTY} plus the '
    'sum of its constraint violations in place of an infeasible trial\'s objective. Trial 0 '
    "is the scenario's defaults. The pick is the feasible trial of least objective, re-run "
    'with the defaults on --held-out-samples fresh plant draws x --held-out-seeds fresh '
    'seeds, and once through the node graph. Writes DIR/params/*.yaml (ROS 2 parameter '
    'files), report.json, pareto.png, robustness.png; DIR/study.journal keeps the search for '
    '--resume.')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-servo tune``."""
    parser.epilog = TUNE_EPILOG
    parser.add_argument('--scenario', default='paper_step', metavar='NAME|FILE.yaml',
                        help='shipped scenario name or a scenario YAML file (default paper_step)')
    parser.add_argument('--tune', action='append', metavar='SECTION.FIELD=LOW:HIGH[:log]',
                        help='a decision variable: a controller.* or estimator.* node parameter '
                             'searched over [LOW, HIGH] (":log": log-uniform) (repeatable)')
    parser.add_argument('--uncertain', action='append', metavar='SECTION.FIELD=LOW:HIGH',
                        help='a plant.* or sonar.* field drawn uniformly in [LOW, HIGH], '
                             '--samples draws (repeatable; none: the nominal plant)')
    parser.add_argument('--objective', default='iae', metavar='EXPR',
                        help='iae, settling, chatter or a sum of weighted terms, e.g. '
                             '"iae+0.01*chatter" (means over the runs of a trial: IAE [m s], '
                             'settling time [s] (the duration if never settled), late '
                             'propeller std [rad/s]; default iae)')
    parser.add_argument('--trials', type=int, required=True, metavar='N',
                        help='trials of the search, the defaults included')
    parser.add_argument('--seeds', type=int, default=2, metavar='K',
                        help='noise seeds per plant sample: scenario seed + 0 .. K-1 (default 2)')
    parser.add_argument('--samples', type=int, default=None, metavar='M',
                        help='plant samples drawn over the --uncertain ranges (default 16; '
                             '1 without --uncertain)')
    parser.add_argument('--duration', type=float, default=DEFAULT_DURATION_S, metavar='S',
                        help=f'simulated seconds per run (default {DEFAULT_DURATION_S:g})')
    parser.add_argument('--window', type=float, default=LATE_WINDOW_S, metavar='S',
                        help='late window of the propeller std and the stability verdict '
                             f'(default {LATE_WINDOW_S:g} s; the verdict uses the last 3)')
    parser.add_argument('--max-propeller-std', type=float, default=None, metavar='RAD_S',
                        help='constraint: no run of a feasible trial has a late propeller std '
                             'above this [rad/s]')
    parser.add_argument('--max-saturation', type=float, default=None, metavar='FRACTION',
                        help='constraint: no run of a feasible trial spends more than this '
                             'fraction [0, 1] of its control ticks with the command at the '
                             "controller's max_propeller_speed")
    parser.add_argument('--sampler', default='tpe', metavar='|'.join(SAMPLERS),
                        help="Optuna sampler: tpe (default; TPE with the constraints) or "
                             'cmaes (CMA-ES; infeasible trials penalised, see below)')
    parser.add_argument('--seed', type=int, default=0, metavar='N',
                        help='seed of the sampler and of the plant draws (default 0): the same '
                             'seed gives the same result')
    parser.add_argument('--batch', type=int, default=DEFAULT_BATCH, metavar='N',
                        help='trials simulated together in one compiled batch '
                             f'(default {DEFAULT_BATCH})')
    parser.add_argument('--held-out-samples', type=int, default=DEFAULT_HELD_OUT_SAMPLES,
                        metavar='M', help='fresh plant draws of the held-out check (default '
                                          f'{DEFAULT_HELD_OUT_SAMPLES}; 1 without --uncertain)')
    parser.add_argument('--held-out-seeds', type=int, default=DEFAULT_HELD_OUT_SEEDS,
                        metavar='K', help='fresh noise seeds (after the search\'s) of the '
                                          f'held-out check (default {DEFAULT_HELD_OUT_SEEDS})')
    parser.add_argument('--no-graph-check', action='store_true',
                        help='skip the run of the pick through the node graph')
    parser.add_argument('--out', type=Path, required=True, metavar='DIR',
                        help='output directory (params/, report.json, pareto.png, '
                             'robustness.png, study.journal)')
    engine = parser.add_mutually_exclusive_group()
    engine.add_argument('--workers', type=int, default=None, metavar='N',
                        help='start a Dask LocalCluster of N worker processes on loopback')
    engine.add_argument('--scheduler', default=None, metavar='tcp://HOST:PORT',
                        help='run on an existing Dask distributed scheduler')
    parser.add_argument('--jobs', type=int, default=1, metavar='N',
                        help='in-process engine: run chunks on N local processes '
                             '(default 1; 0 = one per core)')
    parser.add_argument('--resume', action='store_true',
                        help='continue an interrupted tune in DIR (its finished trials are kept)')
