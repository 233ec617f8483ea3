"""The sweep's stability verdict (:mod:`auv_plant_sim.sweep.verdict`): an oscillation above
the noise floor is never stable, a run too short to decide is undetermined (with a duration
that decides it), and the simulated verdicts agree with the linearised loop away from its
boundary."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from auv_msgs_util.errors import UserError
from auv_plant_sim import cli
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.analysis.linear import critical_tau
from auv_plant_sim.sweep.verdict import (FLOOR_NOISE_SIGMAS, STABLE, UNDETERMINED, UNSTABLE,
                                         stability_verdict)
from auv_plant_sim.sweep.chunk import run_chunk, run_metrics
from auv_plant_sim.sweep.runner import SweepSpec, build_points, sweep
from auv_plant_sim.sweep.cli import undetermined_warning

#: The reproduced point: tau = 1.3 s, eta = 0.1524 m/s^2 (k = eta/phi = 0.5 /s).
REPRO = (('plant.tau', (1.3,)), ('controller.eta', (0.1524,)))
SEEDS = 4


def _chunk(grid: tuple[tuple[str, tuple[float, ...]], ...], seeds: int, duration_s: float,
           window_s: float = 10.0) -> dict[str, list]:
    """Run columns of one chunk holding every point of ``grid`` x ``seeds`` (compiled engine)."""
    spec = SweepSpec(scenario='paper_step', grid=grid, seeds=seeds, duration_s=duration_s,
                     window_s=window_s)
    base, rows = build_points(spec)
    return run_chunk(base, spec.fields, rows, list(range(len(rows))),
                     [base.seed + j for j in range(seeds)], list(range(seeds)), seeds, window_s)


@pytest.mark.evidence
@pytest.mark.pure
def test_reproduced_oscillation_is_not_stable_at_60_s_and_is_decided_when_run_longer(tmp_path):
    # 60 s: the late p2p (0.75-1.0 m) is above the 0.53 m floor and still decaying, so no
    # seed is stable (the old rule called the shrinking windows stable: fraction 1.0); the
    # warning names a duration, and at that duration every seed decides. The linearised loop
    # is unstable there (critical tau 1.12 s at k = 0.5 /s), but the paper's +-0.1524 m sonar
    # noise breaks the nonlinear loop's limit cycle (next test) up to 0.2-0.45 m p2p, inside
    # the noise floor: stable in every seed.
    spec = SweepSpec(scenario='paper_step', grid=REPRO, seeds=SEEDS, duration_s=60.0)
    summary = sweep(spec, tmp_path / 'short', plots=False)
    assert summary['fraction_stable'] == 0.0
    assert summary['fraction_undetermined'] + summary['fraction_unstable'] == 1.0
    warning = undetermined_warning(summary)
    assert warning is not None and '--duration' in warning
    longer = summary['undetermined']['suggest_duration_s']
    assert 60.0 < longer <= 300.0 and f'--duration {longer:g}' in warning
    decided = sweep(SweepSpec(scenario='paper_step', grid=REPRO, seeds=SEEDS,
                              duration_s=longer), tmp_path / 'long', plots=False)
    assert decided['fraction_undetermined'] == 0.0 and decided['undetermined'] is None
    assert undetermined_warning(decided) is None
    assert critical_tau(load_scenario('paper_step'), k=0.5) < 1.3
    assert decided['fraction_stable'] == 1.0
    runs = pq.read_table(tmp_path / 'long' / 'runs.parquet').to_pydict()
    assert max(runs['amplitude_last_m']) < FLOOR_NOISE_SIGMAS * 0.1524 / math.sqrt(3)


@pytest.mark.pure
def test_reproduced_point_without_sonar_noise_is_a_limit_cycle_called_unstable():
    # Without sonar noise the simulation holds a limit cycle (0.51 m p2p at 120 s, above the
    # 0.30 m floor of 10 % of the step, the envelope no longer shrinking): unstable.
    quiet = _chunk(REPRO + (('sonar.noise_amplitude', (0.0,)),), 1, 120.0)
    assert quiet['verdict'] == ['unstable'] and quiet['stable'] == [False]
    assert quiet['amplitude_last_m'][0] > 0.4 and quiet['decay_ratio'][0] > 0.9


def _traces(seeds: int, duration_s: float, kind: str, noise_std: float) -> np.ndarray:
    t = np.arange(0.0, duration_s + 1e-9, 0.05)
    rng = np.random.default_rng(11)
    noise = rng.normal(0.0, noise_std / 2, (seeds, t.size))   # what the loop leaves of it
    w = 2 * np.pi / 5.0     # 5 s period: two per 10 s window
    shape = {'sustained': 0.5 * np.sin(w * t), 'decaying': 0.5 * np.exp(-t / 8.0) * np.sin(w * t),
             'flat': 0.0 * t, 'growing': 0.05 * np.exp(t / 20.0) * np.sin(w * t),
             'slow': 0.5 * np.sin(2 * np.pi * t / 40.0),
             'slowly': 0.5 * np.exp(-t / 30.0) * np.sin(w * t),
             'entering': 0.5 * np.exp(-t / 12.0) * np.sin(w * t)}[kind]
    return t, -2.0 + shape + noise


#: Synthetic traces: a 0.5 m step, sensor noise sigma with a floor of 6 sigma = 0.1 m p2p; the
#: position carries white noise of sigma / 2 (a closed loop filters the sensor noise; white
#: noise of sigma itself reaches 6 sigma p2p in a 10 s window at 20 Hz).
STEP, NOISE_STD = 0.5, 0.1 / FLOOR_NOISE_SIGMAS


@pytest.mark.pure
@pytest.mark.parametrize('kind, duration_s, expected', [
    ('sustained', 60.0, UNSTABLE),     # 1.0 m p2p, 10x the floor, not decaying
    ('growing', 60.0, UNSTABLE),
    ('decaying', 90.0, STABLE),        # e-fold 8 s: down in the noise by 60 s
    ('flat', 60.0, STABLE),            # noise only: p2p about 3 sigma < 6 sigma
    ('flat', 20.0, UNDETERMINED),      # shorter than the 3 windows of 10 s
    ('slow', 60.0, UNDETERMINED),      # a 40 s period: a 10 s window holds a quarter cycle
    ('slowly', 60.0, UNDETERMINED),    # e-fold 30 s: still 0.2 m p2p at 60 s, shrinking
    ('entering', 45.0, UNDETERMINED),  # e-fold 12 s: only the last window within the floor
])
def test_synthetic_traces_over_16_noise_seeds(kind, duration_s, expected):
    t, x = _traces(16, duration_s, kind, NOISE_STD)
    v = stability_verdict(t, x, -2.0, -2.0 - STEP, NOISE_STD, 10.0)
    assert v.floor_m == pytest.approx(0.1)
    assert list(v.code) == [expected] * 16, (v.code, v.amplitudes[:, -1], v.decay_ratio)
    one = [int(stability_verdict(t, row, -2.0, -2.0 - STEP, NOISE_STD, 10.0).code)
           for row in x]
    assert one == list(v.code)
    if expected == UNDETERMINED:     # a suggestion that, taken, decides the trace
        assert np.all(v.suggest_duration_s > duration_s)
        longer = float(np.max(v.suggest_duration_s))
        window = float(np.max(v.suggest_window_s))
        assert (window > 10.0) == (kind == 'slow')
        t2, x2 = _traces(16, longer, kind, NOISE_STD)
        again = stability_verdict(t2, x2, -2.0, -2.0 - STEP, NOISE_STD, window).code
        assert np.all(again != UNDETERMINED), again
    else:
        assert np.all(np.isnan(v.suggest_duration_s))


@pytest.mark.pure
def test_run_metrics_keeps_a_boolean_stable_true_only_for_the_stable_verdict():
    t, x = _traces(3, 60.0, 'sustained', NOISE_STD)
    x[1] = -2.0 + 0.001 * np.sin(t)
    x[2, 500] = np.nan
    n = np.zeros_like(x)
    kw = dict(setpoint=-2.0, initial=-2.0 - STEP, window_s=10.0, control_div=5,
              control_period_s=0.05, has_estimator=False, noise_std=NOISE_STD)
    m = run_metrics(t, x, n, n, **kw)
    assert list(m['verdict']) == [UNSTABLE, STABLE, UNSTABLE]
    assert list(m['stable']) == [False, True, False]


#: Small tau x k map: tau well below (<= 0.7 x) or above (>= 1.3 x) the linear critical tau.
MAP_TAUS = (0.3, 0.7, 1.5, 1.8)
MAP_KS = (0.5, 1.0, 2.0)
MAP_SEEDS = 4
MAP_DURATION_S = 150.0


@pytest.mark.evidence
@pytest.mark.pure
def test_simulated_verdicts_agree_with_the_linear_analysis_away_from_the_boundary():
    base = load_scenario('paper_step')
    phi = float(base.controller.phi)
    crit = {k: critical_tau(base, k=k) for k in MAP_KS}
    points = [(tau, k) for tau in MAP_TAUS for k in MAP_KS]
    sc = base.replace(duration_s=MAP_DURATION_S)
    rows = [(tau, k * phi) for tau, k in points]
    cols = run_chunk(sc, ['plant.tau', 'controller.eta'], rows, list(range(len(rows))),
                     [sc.seed + j for j in range(MAP_SEEDS)], list(range(MAP_SEEDS)),
                     MAP_SEEDS, 10.0)
    verdicts = np.array(cols['verdict']).reshape(len(points), MAP_SEEDS)
    stable = np.array(cols['stable']).reshape(len(points), MAP_SEEDS)
    for (tau, k), v, s in zip(points, verdicts, stable):
        margin = tau / crit[k]
        assert margin <= 0.7 or margin >= 1.3, (tau, k, crit[k])
        want = 'stable' if margin < 1.0 else 'unstable'
        assert list(v) == [want] * MAP_SEEDS, (tau, k, crit[k], list(v))
        assert bool(s.all()) == (want == 'stable') and bool(s.any()) == (want == 'stable')


@pytest.mark.pure
def test_the_command_prints_the_verdict_fractions_and_warns_of_undetermined_points(tmp_path,
                                                                                   capsys):
    # the command with 2 seeds and a stable neighbour (tau = 0.3 s): the reproduced
    # point is undetermined at 60 s, never stable; the map marks it, a warning names a duration
    out = tmp_path / 'sweep'
    assert cli.main(['sweep', '--grid', 'plant.tau=0.3,1.3', '--grid', 'controller.eta=0.1524',
                     '--seeds', '2', '--duration', '60', '--out', str(out)]) == 0
    printed = capsys.readouterr()
    assert 'stable 50%, unstable 0%, undetermined 50%' in printed.out
    warning = [line for line in printed.err.splitlines() if line.startswith('warning:')]
    assert len(warning) == 1 and '2 of 4 runs (1 of 2 points) are undetermined' in warning[0]
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['fraction_stable'] == 0.5 and summary['fraction_undetermined'] == 0.5
    longer = summary['undetermined']['suggest_duration_s']
    assert 60.0 < longer <= 300.0 and f'--duration {longer:g} (s)' in warning[0]
    points = pq.read_table(out / 'points.parquet').to_pydict()
    assert points['plant.tau'] == [0.3, 1.3]
    assert points['fraction_stable'] == [1.0, 0.0]
    assert points['fraction_undetermined'] == [0.0, 1.0]
    assert (out / 'map_fraction_undetermined.png').is_file()


@pytest.mark.pure
def test_resuming_chunks_from_before_the_verdict_is_refused(tmp_path):
    out = tmp_path / 'sweep'
    spec = SweepSpec(scenario='paper_step', grid=(('plant.tau', (0.3, 0.5)),), seeds=1,
                     duration_s=30.0, chunk_runs=1)
    sweep(spec, out, plots=False)
    chunks = sorted((out / 'chunks').iterdir())
    assert len(chunks) == 2
    old = pq.read_table(chunks[0])
    pq.write_table(old.drop_columns(['verdict', 'period_s', 'suggest_duration_s',
                                     'suggest_window_s']), chunks[0])
    chunks[1].unlink()
    with pytest.raises(UserError, match='older auv-servo sweep'):
        sweep(spec, out, resume=True, plots=False)
    assert not chunks[1].exists()


@pytest.mark.pure
def test_window_amplitudes_are_the_peak_to_peak_of_the_window_samples():
    from auv_plant_sim.metrics.step import mask_as_slice
    from auv_plant_sim.sweep import verdict
    mask = np.zeros(10, dtype=bool)
    mask[3:7] = True
    assert mask_as_slice(mask) == slice(3, 7)
    mask[8] = True                      # not consecutive: the mask itself
    assert mask_as_slice(mask) is mask
    empty = np.zeros(4, dtype=bool)
    assert mask_as_slice(empty) is empty
    # the three windows' amplitudes, worked out from the samples the masks select
    t = np.arange(301) * 0.1
    x = np.random.default_rng(5).normal(size=(4, 301))
    v = verdict.stability_verdict(t, x, 1.0, 0.0, 0.0, 10.0)
    for k, (lo, hi) in enumerate(((0.0, 10.0), (10.0, 20.0), (20.0, 31.0))):
        sel = (t >= lo - 1e-9) & (t < hi - 1e-9)
        assert np.array_equal(v.amplitudes[:, k], x[:, sel].max(axis=1) - x[:, sel].min(axis=1))
