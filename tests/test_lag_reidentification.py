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
                adaptive: bool = True, changed: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Final lag estimate [s] and late p2p [ft], shape ``(seeds, columns)``. With ``changed``
    False the plant has the second lag from the start and the loop is given it (the
    reference: ``thruster_tau_hat`` = the plant's lag, fixed unless ``adaptive``)."""
    before, after = BEFORE[columns], AFTER[columns]
    prior = before if changed else after
    sc = beyond.noisy_case(1.0, **dict(beyond.LAG_CONTROLLER, thruster_tau_hat=prior,
                                        thruster_tau_adaptive=adaptive))
    sc = sc.replace(duration_s=duration, plant=sc.plant.replace(tau=prior),
                    events=({'t': t_change, 'plant': {'tau': after}},) if changed else ())
    r = simulate(sc, (seeds, len(after)), record=('x', 'tau_estimate'), seed=list(range(seeds)))
    x = np.asarray(r.history('x'))
    late = r.t >= duration - LATE_S
    p2p = (x[late].max(axis=0) - x[late].min(axis=0)) / FT
    return np.asarray(r.history('tau_estimate'))[-1], p2p


@pytest.mark.pure
def test_the_estimate_keeps_learning_in_station_keeping_after_a_lag_change():
    """1 -> 2 s at 20 s, 4 seeds, 80 s after the change: the estimate leaves the old lag
    without a new step and the oscillation the wrong lag starts is smaller (measured: the
    estimate 1.20-1.46 s, late p2p 0.79-1.17 ft; with the former 0.15 m gate 0.99-1.08 s and
    1.21-1.76 ft; 120 s after the change the p2p is near the true-lag loop's, see the
    evidence test)."""
    est, p2p = run_changes(4, 20.0, 100.0, slice(0, 1))
    assert np.all(est >= 1.15), est
    assert np.mean(p2p) <= 1.2, p2p


@pytest.mark.evidence
@pytest.mark.pure
def test_after_a_lag_change_the_loop_stays_near_its_true_lag_p2p():
    """32 seeds x 220 s, the change at 100 s, the estimate and the p2p at 220 s.

    Measured (docs/beyond_the_paper.md, "Lag changes"): the late p2p is 1.04-1.10x that of
    the loop given the true lag (fixed tau_hat = the new lag; the former 0.15 m gate: up to
    6x); the estimate is within 20 % of the new lag in 6-53 % of the seeds (the issue's 90 %
    target is not met) and stays within 0.35-2.2x of it."""
    est, p2p = run_changes(32, 100.0, 220.0)
    _, ref = run_changes(32, 100.0, 220.0, adaptive=False, changed=False)
    ratio = est / AFTER
    within = np.mean(np.abs(ratio - 1.0) <= 0.2, axis=0)
    print('within 20 %:', dict(zip(map(str, CHANGES), within.round(2))))
    print('p2p ratio:', (p2p.mean(axis=0) / ref.mean(axis=0)).round(2))
    assert np.all(p2p.mean(axis=0) <= 1.2 * ref.mean(axis=0))
    assert np.all((ratio >= 0.3) & (ratio <= 3.0))      # no runaway to the grid's ends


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
