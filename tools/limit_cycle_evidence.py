"""The adaptive lag controller at plant tau 0.5-3 s (prior tau_hat = 1 s), 32 seeds x 120 s
(docs/beyond_the_paper.md: limit cycles at tau >= 2 s). Prints one Markdown table.

    .venv/bin/python tools/limit_cycle_evidence.py paper   # beyond.noisy_case: 100 Hz, no limit
    .venv/bin/python tools/limit_cycle_evidence.py sweep   # beyond_all_three: 20 Hz, 400 rad/s

An optional third argument sets the range filter's process noise q [m^2/s^5].
"""

from __future__ import annotations

import sys

import numpy as np

from auv_plant_sim.paper import beyond
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.sim.engine import simulate

TAUS = (0.5, 1.0, 2.0, 3.0)


# the old three-window rule this tool measures: A_3 <= 10 % of the step, or A_1 > A_2 > A_3 with
# A_3 <= 0.9 A_1 (today's verdict: auv_plant_sim.sweep.verdict)
AMPLITUDE_FLOOR = 0.1
DECAY_RATIO = 0.9

def main(setting: str = 'paper', seeds: int = 32, q: float | None = None) -> None:
    if setting == 'paper':
        sc = beyond.noisy_case(1.0, **beyond.LAG_CONTROLLER)
    else:
        sc = load_scenario('beyond_all_three').replace(duration_s=beyond.WINDOW_S)
    if q is not None and sc.estimator is not None:
        sc = sc.replace(estimator=sc.estimator.replace(process_noise=q))
    shape = (len(TAUS), seeds)
    sc = sc.replace(plant=sc.plant.replace(tau=np.repeat(TAUS, seeds).reshape(shape)))
    r = simulate(sc, shape, record=('x', 'n'))
    r.x, r.n = r.history('x'), r.history('n')
    st = beyond.ensemble_stats(r)
    t, x = r.t, r.x
    # the sweep's verdict: last three 10 s windows' peak-to-peak (sweep.run_metrics)
    amps = [np.ptp(x[(t >= t[-1] - i * 10 - 1e-9) & ((t < t[-1] - (i - 1) * 10 - 1e-9)
                                                      if i > 1 else True)], axis=0)
            for i in (3, 2, 1)]
    step = abs(sc.setpoint_m - sc.initial_position_m + sc.sonar.target_position)
    shrinking = (amps[0] > amps[1]) & (amps[1] > amps[2]) & (amps[2] <= DECAY_RATIO * amps[0])
    stable = np.isfinite(x).all(axis=0) & ((amps[2] <= AMPLITUDE_FLOOR * step) | shrinking)
    print(f'{setting}: {seeds} seeds x {sc.duration_s:g} s, q = {sc.estimator.process_noise}'
          if sc.estimator is not None else setting)
    print('| plant tau [s] | stable | settled <= 15 s | settling max [s] | '
          'late p2p mean +- sd [ft] | worst [ft] | propeller std [rpm] |')
    print('|---|---|---|---|---|---|---|')
    for i, tau in enumerate(TAUS):
        p, s = st['late_p2p_ft'][i], st['settling_s'][i]
        print(f'| {tau} | {stable[i].mean():.2f} | {np.mean(s <= 15.0):.2f} | {s.max():.2f} | '
              f'{p.mean():.3f} +- {p.std(ddof=1):.3f} | {p.max():.3f} | '
              f'{st["late_rpm_std"][i].mean():.0f} |')


if __name__ == '__main__':
    main(sys.argv[1] if len(sys.argv) > 1 else 'paper', 32,
         float(sys.argv[2]) if len(sys.argv) > 2 else None)
