"""The options of ``auv-servo reproduce`` (:mod:`auv_plant_sim.paper.reproduce` runs it).

Light: the standard library only (no numpy, no simulation), so ``auv-servo --help`` builds
this parser without importing the paper's cases; the defaults it shows live here
(:mod:`auv_plant_sim.paper.ensemble` and :mod:`auv_plant_sim.paper.robustness` take theirs
from here, :mod:`auv_plant_sim.paper.reproduce` its :data:`FIGURES`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ['ENSEMBLE_SEEDS', 'ENSEMBLE_WINDOW_S', 'FIGURES', 'PAPER_CASE_NAMES', 'ROBUST_SEEDS',
           'ROBUST_WINDOW_S', 'add_arguments']

#: Seeds per noisy case and window [s] of ``auv-servo reproduce`` (stability claims need >= 300 s).
ENSEMBLE_SEEDS = 32
ENSEMBLE_WINDOW_S = 300.0
#: Seeds per noisy case and window [s] of each robustness variant (36 extra batches: the
#: estimator and rate variants cannot share one, so they run shorter than the claims).
ROBUST_SEEDS = 8
ROBUST_WINDOW_S = 120.0

#: Figure -> the cases it draws (Fig. 4 reuses Fig. 3's, Fig. 7 the tau = 0.2 s case).
FIGURES: dict[str, tuple[str, ...]] = {
    'fig3': ('fig3_integral', 'fig3_no_integral'),
    'fig4': ('fig3_integral', 'fig3_no_integral'),
    'fig3_windup': ('fig3_integral', 'fig3_windup'),
    'fig5': ('fig5_noise_0.2', 'fig5_noise_0.5'),
    'fig6': ('fig6_tau_0.2', 'fig6_tau_0.5', 'fig6_tau_1.0'),
    'fig7': ('fig6_tau_0.2',),
    'fig8': ('fig8_slow_controller',),
    'fig9': ('fig9_fast_kf',),
    'fig10': ('fig10_slow_kf',),
}

#: The cases of :data:`FIGURES` in the paper's order: the keys of
#: :data:`auv_plant_sim.paper.cases.PAPER_CASES`.
PAPER_CASE_NAMES: tuple[str, ...] = tuple(dict.fromkeys(c for cs in FIGURES.values() for c in cs))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``auv-servo reproduce``."""
    parser.add_argument('--out', metavar='DIR', type=Path, default=Path('out/paper'),
                        help='output directory for fig3.png ... fig10.png and summary.json '
                             '(default: out/paper)')
    parser.add_argument('--cases', metavar='NAME', nargs='+', default=None,
                        help='run only these cases (default: all): ' + ', '.join(PAPER_CASE_NAMES))
    parser.add_argument('--no-plots', action='store_true',
                        help='write summary.json only, no PNG figures')
    parser.add_argument('--seeds', metavar='N', type=int, default=ENSEMBLE_SEEDS,
                        help='seeds per noisy case in the claim ensembles (default: '
                             f'{ENSEMBLE_SEEDS})')
    parser.add_argument('--window', metavar='S', type=float,
                        default=ENSEMBLE_WINDOW_S,
                        help='length of each ensemble run [s], >= 30 (default: '
                             f'{ENSEMBLE_WINDOW_S:g})')
    parser.add_argument('--robust-seeds', metavar='N', type=int,
                        default=ROBUST_SEEDS,
                        help='seeds per robustness variant, 0 = no robustness table (default: '
                             f'{ROBUST_SEEDS})')
    parser.add_argument('--robust-window', metavar='S', type=float,
                        default=ROBUST_WINDOW_S,
                        help='length of each robustness run [s], >= 30 (default: '
                             f'{ROBUST_WINDOW_S:g})')
    parser.add_argument('--no-claims', action='store_true',
                        help='only the single-seed cases and figures, no ensembles')
    parser.add_argument('--jobs', metavar='N', type=int, default=0,
                        help='processes for the figure runs, the ensembles and each '
                             'beyond-the-paper run (default and 0: one per core; 1: all in '
                             'this process); the summary is the same whatever N')
    parser.add_argument('--beyond-seeds', metavar='N', type=int, default=32,
                        help='seeds of the "beyond the paper" ensembles run without --cases '
                             '(default 32; 0 skips them)')
