"""The online lag estimate after the plant's lag changes mid-run without a new step.

The paper's Fig. 6 setting (100 Hz, +-0.5 ft noise, fast filter) with the adaptive lag
controller (``beyond.LAG_CONTROLLER``), the prior = the first lag; at ``t_change`` the plant's
lag changes (a scenario event), the setpoint does not. One batch holds the six changes of the
issue (columns) over the seeds (rows, one noise stream each, shared by a row's six vehicles).
"""

from __future__ import annotations

import numpy as np
import pytest

from auv_plant_sim.paper import beyond
from auv_plant_sim.paper.beyond import FT
from auv_plant_sim.sim.engine import simulate

#: (lag before, lag after) [s].
CHANGES = [(1.0, 2.0), (2.0, 1.0), (2.0, 3.0), (3.0, 2.0), (2.0, 4.0), (4.0, 2.0)]
BEFORE = np.array([a for a, _ in CHANGES])
AFTER = np.array([b for _, b in CHANGES])
#: Late window of the p2p [s].
LATE_S = 20.0


def run_changes(seeds: int, t_change: float, duration: float, columns: slice = slice(None),
                adaptive: bool = True, changed: bool = True,
                trim: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Final lag estimate [s] and late p2p [ft], shape ``(seeds, columns)``. With ``changed``
    False the plant has the second lag from the start and the loop is given it (the
    reference: ``thruster_tau_hat`` = the plant's lag, fixed unless ``adaptive``). With
    ``trim`` the run starts at the setpoint (no step) with the prior = the first lag and the
    plant the second, no change."""
    before, after = BEFORE[columns], AFTER[columns]
    prior = before if changed else after
    sc = beyond.noisy_case(1.0, **dict(beyond.LAG_CONTROLLER, thruster_tau_hat=prior,
                                        thruster_tau_adaptive=adaptive))
    sc = sc.replace(duration_s=duration, plant=sc.plant.replace(tau=after if trim else prior),
                    events=({'t': t_change, 'plant': {'tau': after}},)
                    if changed and not trim else ())
    if trim:
        sc = sc.replace(initial_position_m=sc.sonar.target_position + sc.setpoint_m)
    r = simulate(sc, (seeds, len(after)), record=('x', 'tau_estimate'), seed=list(range(seeds)))
    x = np.asarray(r.history('x'))
    late = r.t >= duration - LATE_S
    p2p = (x[late].max(axis=0) - x[late].min(axis=0)) / FT
    return np.asarray(r.history('tau_estimate'))[-1], p2p


@pytest.mark.pure
def test_started_in_trim_the_estimate_identifies_the_lag():
    """Prior 1 s on a 2 s plant and 2 s on a 1 s plant, started at the setpoint (no step), 4
    seeds x 80 s: the estimate is within 10 % of the plant's lag in every seed (measured:
    0.98-1.01x; the former bank, observers' likelihoods behind a 0.03 m gate: 62-91 % of 32
    seeds within 20 % after 120 s) and the loop stays near the true-lag loop's p2p (measured
    0.16-0.23 ft)."""
    est, p2p = run_changes(4, 0.0, 80.0, slice(0, 2), trim=True)
    ratio = est / AFTER[:2]
    assert np.all(np.abs(ratio - 1.0) <= 0.1), ratio
    assert np.all(p2p <= 0.3), p2p


@pytest.mark.evidence
@pytest.mark.pure
def test_after_a_lag_change_the_estimate_identifies_the_new_lag():
    """32 seeds x 220 s, the change at 100 s, the estimate and the p2p at 220 s; from trim,
    32 seeds x 120 s.

    Measured (docs/beyond_the_paper.md, "Lag changes"): the estimate is within 20 % of the
    new lag in 91-100 % of the seeds after a change (every seed within 0.75-1.22x) and in
    every seed from trim (the issue's target: >= 90 % in each); the late p2p is 1.00-1.01x
    that of the loop given the true lag (fixed tau_hat = the new lag)."""
    est, p2p = run_changes(32, 100.0, 220.0)
    _, ref = run_changes(32, 100.0, 220.0, adaptive=False, changed=False)
    trim, _ = run_changes(32, 0.0, 120.0, trim=True)
    ratio = est / AFTER
    within = np.mean(np.abs(ratio - 1.0) <= 0.2, axis=0)
    within_trim = np.mean(np.abs(trim / AFTER - 1.0) <= 0.2, axis=0)
    for i, change in enumerate(CHANGES):
        print(change, f'estimate {np.median(est[:, i]):.2f} [{est[:, i].min():.2f}, '
              f'{est[:, i].max():.2f}] s, within 20 % {within[i]:.2f}, p2p '
              f'{p2p[:, i].mean():.3f} +- {p2p[:, i].std():.3f} ft, true-lag loop '
              f'{ref[:, i].mean():.3f} +- {ref[:, i].std():.3f} ft, ratio '
              f'{p2p[:, i].mean() / ref[:, i].mean():.2f}; from trim {within_trim[i]:.2f}, '
              f'median {np.median(trim[:, i]) / AFTER[i]:.2f}x, '
              f'[{trim[:, i].min() / AFTER[i]:.2f}, {trim[:, i].max() / AFTER[i]:.2f}]x')
    assert np.all(within >= 0.9), within
    assert np.all(within_trim >= 0.9), within_trim
    assert np.all(p2p.mean(axis=0) <= 1.2 * ref.mean(axis=0))
    assert np.all((ratio >= 0.5) & (ratio <= 2.0))      # no seed far off


@pytest.mark.pure
def test_uncertainty_adds_the_estimates_wander_to_the_spread():
    """A bank whose weights sit on one member has spread 0; while the estimate moves between
    members the uncertainty grows by the wander; held still, the wander decays."""
    from auv_sonar_servo import lag_estimator as le

    m = len(le.TAU_RATIOS)
    bank = le.initial((2,))
    np.testing.assert_allclose(le.tau_log_uncertainty(bank), le.tau_log_spread(bank))

    def on(bank: le.LagBank, member: int, z: float) -> le.LagBank:
        # a measurement the observers take, then weights forced onto one member
        bank = le.observe(bank, [z, np.nan], [0.0, 0.0], 0.0, 0.0, 0.1, 0.001, 0.00774)
        bank = bank._replace(log_l=np.where(np.arange(m) == member, 0.0, -1e3)
                             + np.zeros((2, 1)))
        return le.observe(bank, [z, np.nan], [0.0, 0.0], 0.0, 0.0, 0.1, 0.001, 0.00774,
                          excited=False)

    for k in range(600):                      # 60 s between two members a factor 2 apart
        bank = on(bank, 12 if k % 2 else 16, -2.0)
    assert float(le.tau_log_spread(bank)[0]) == pytest.approx(0.0, abs=1e-9)
    moving = le.tau_log_uncertainty(bank)
    assert 0.25 < moving[0] < 0.45            # sd of ln r over the two members: ln 2 / 2
    assert moving[1] == pytest.approx(0.0, abs=1e-9)      # nothing measured: no wander
    for _ in range(1200):                     # 120 s on one member
        bank = on(bank, 12, -2.0)
    assert le.tau_log_uncertainty(bank)[0] < 0.25 * moving[0]
