"""Late-window peak-to-peak of the lag target over 64 seeds x 120 s: the uncompensated paper's
law at plant tau = 0.2 s and 0 s (the reference level) beside the adaptive lag compensation
(prior tau_hat = 1 s) at plant tau 0.5-3 s, as mean +- sd, median, 90th percentile, worst and
the fraction of seeds at or below 0.25 ft (docs/beyond_the_paper.md). About 2 min.

    .venv/bin/python tools/late_p2p_fractions.py [SEEDS]
"""

from __future__ import annotations

import sys

import numpy as np

from auv_plant_sim.paper.beyond import LAG_CONTROLLER, ensemble_stats, noisy_case
from auv_plant_sim.sim.engine import simulate

LIMIT_FT = 0.25


def main(seeds: int = 64) -> None:
    cases = [('paper_tau_0.2', noisy_case(0.2)), ('paper_tau_0', noisy_case(0.0))]
    cases += [(f'compensated_tau_{t}', noisy_case(t, **LAG_CONTROLLER))
              for t in (0.5, 1.0, 2.0, 3.0)]
    print('| case | late p2p mean +- sd [ft] | median | p90 | worst | seeds <= 0.25 ft '
          '| settled | worst settling [s] |')
    print('|---|---|---|---|---|---|---|---|')
    for key, sc in cases:
        st = ensemble_stats(simulate(sc, (seeds,), record=True))
        p = np.asarray(st['late_p2p_ft']).ravel()
        settle = np.asarray(st['settling_s']).ravel()
        print(f'| {key} | {p.mean():.3f} +- {p.std(ddof=1):.3f} | {np.median(p):.3f} | '
              f'{np.quantile(p, 0.9):.3f} | {p.max():.3f} | {np.mean(p <= LIMIT_FT):.2f} | '
              f'{np.mean(np.isfinite(settle)):.2f} | {settle.max():.2f} |')


if __name__ == '__main__':
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 64)
