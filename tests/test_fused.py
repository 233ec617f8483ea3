"""The compiled closed loop (auv_plant_sim.sim.compiled) against the numpy path of
closed_loop.simulate: the same histories and counts, bit for bit, over the scenarios it runs;
the scenarios it does not run go to the numpy path (engine='auto') or are refused (compiled)."""

from __future__ import annotations

import numpy as np
import pytest

from auv_plant_sim.sim import compiled as fused
from auv_plant_sim.sim.engine import AUTO_COMPILED_VEHICLES, simulate
from auv_plant_sim.sim.result import CONTROL_RATE, SONAR_RATE
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.scenario.overrides import apply_overrides

pytestmark = pytest.mark.pure

ALL = fused.HISTORIES + ('d_hat', 'tau_estimate')


def _same(a, b, names=ALL, atol=0.0):
    """Every named history, the time axis, the decimations and the counts equal bit for bit
    (or to ``atol``)."""
    assert np.array_equal(a.t, b.t)
    assert a.every == b.every
    for name in names:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        same = (np.array_equal(x, y, equal_nan=True) if atol == 0.0 else
                np.allclose(x, y, rtol=0.0, atol=atol, equal_nan=True))
        assert same, f'{name}: max difference {np.nanmax(np.abs(x - y))}'
    assert a.counts.keys() == b.counts.keys()
    for key in b.counts:
        assert np.array_equal(a.counts[key], b.counts[key]), key


def _paper(duration=12.0):
    return load_scenario('paper_step').replace(duration_s=duration)


def _variants():
    sc = _paper()
    s, c, p = sc.sonar, sc.controller, sc.plant
    return {
        'paper_step': sc,
        'thruster lag': sc.replace(plant=p.replace(tau=0.4)),
        'perfect state': sc.replace(estimator=None),
        'gaussian noise': sc.replace(sonar=s.replace(noise_model='gaussian')),
        # no noise: no draws, every return valid (frozen detection only counts identical
        # returns here: the scenario's screening keeps frozen_is_invalid off)
        'no noise': sc.replace(sonar=s.replace(noise_model='none')),
        'windows and gate': sc.replace(
            sonar=s.replace(dropout_windows=((2.0, 3.1),), frozen_windows=((5.0, 5.6),)),
            estimator=sc.estimator.replace(gate_threshold=2.0, reacquire_count=3)),
        'coast and failsafe': sc.replace(
            sonar=s.replace(dropout_windows=((3.0, 5.0),)), coast_timeout_s=0.2,
            estimate_timeout_s=0.3),
        'saturation and windup': sc.replace(
            controller=c.replace(max_propeller_speed=60.0, z_limit=0.2)),
        'two RK4 sub-steps': sc.replace(plant=p.replace(alpha=60.0)),
        'slow sonar, fast control': sc.replace(sonar_rate_hz=10.0, control_rate_hz=50.0),
        # events the compiled loop applies: two at one tick, one between ticks (due at the
        # next), one after the end; worked out by hand in
        # test_events_fall_due_at_the_numpy_paths_ticks
        'events': sc.replace(events=(
            {'t': 4.0, 'setpoint_m': -3.0}, {'t': 4.0, 'plant': {'current': -0.5}},
            {'t': 7.005, 'sonar': {'target_position': 5.5}, 'setpoint_m': -2.5},
            {'t': 100.0, 'setpoint_m': -1.0})),
        # the setpoint rate limit (the ramp from where the vehicle is at the first step), with
        # a dropout window: the commanded position is held through the failsafe
        'setpoint rate limit': sc.replace(
            controller=c.replace(setpoint_rate_limit=0.3),
            sonar=s.replace(dropout_windows=((3.0, 4.0),)), coast_timeout_s=0.2,
            estimate_timeout_s=0.3),
        'rate limit, setpoint event': sc.replace(
            controller=c.replace(setpoint_rate_limit=0.5),
            events=({'t': 6.0, 'setpoint_m': -3.5},)),
        # random faults: their draws interleave with the noise in each row's stream
        'sonar spikes': sc.replace(sonar=s.replace(spike_probability=0.08)),
        'random dropouts': sc.replace(sonar=s.replace(dropout_probability=0.03,
                                                      dropout_duration=0.4)),
        'spikes and dropouts, no noise': sc.replace(sonar=s.replace(
            noise_model='none', spike_probability=0.1, dropout_probability=0.05)),
        # a current event changes the RK4 sub-step rule's speed floor too
        'current event, two sub-steps': sc.replace(plant=p.replace(alpha=60.0), events=(
            {'t': 4.0, 'plant': {'current': -0.5}}, {'t': 8.0, 'plant': {'current': -2.5}})),
    }


@pytest.mark.parametrize('name', list(_variants()))
def test_histories_equal_the_numpy_path(name):
    sc = _variants()[name]
    seeds = [3, 17, 101, 7]
    rec = ('x', 'xdot', 'thrust', 'setpoint') + SONAR_RATE + CONTROL_RATE
    a = simulate(sc, (4,), record=rec, seed=seeds, engine='compiled')
    b = simulate(sc, (4,), record=rec, seed=seeds, engine='numpy')
    _same(a, b)
    assert np.all(np.isfinite(a.x))


def test_tanh_layer_within_1e_9_m():
    """numba's tanh is the C library's; numpy's array tanh may round its last bit otherwise:
    the tanh boundary layer agrees to 1e-9 m (the issue's tolerance), not bit for bit."""
    sc = load_scenario('paper_step')
    sc = sc.replace(controller=sc.controller.replace(boundary_layer='tanh'))
    seeds = [3, 17, 101, 7]
    a = simulate(sc, (4,), record=('x', 'n', 'x_est'), seed=seeds, engine='compiled')
    b = simulate(sc, (4,), record=('x', 'n', 'x_est'), seed=seeds, engine='numpy')
    _same(a, b, names=('x', 'x_est'), atol=1e-9)
    _same(a, b, names=('n',), atol=1e-6)          # rad/s


def test_the_variants_exercise_the_rules_they_name():
    """Each variant above reaches the branch it is there for (else the equality proves less)."""
    v = _variants()
    rec = ('n', 'x_est', 'nis', 'z')
    runs = {k: simulate(sc, (4,), record=rec, seed=[3, 17, 101, 7], engine='compiled')
            for k, sc in v.items()}
    assert np.all(runs['no noise'].counts['invalid'] == 0)
    frozen_runs = runs['no noise']
    assert frozen_runs.counts['accepted'].min() > 0
    windows = runs['windows and gate']
    assert windows.counts['invalid'].min() >= 20          # 1.1 s of +inf returns at 20 Hz
    assert windows.counts['rejected'].sum() + windows.counts['reacquired'].sum() > 0
    coast = runs['coast and failsafe']
    assert coast.counts['published'].max() < coast.counts['processed'].min()
    assert np.any(coast.n[1:] == 0.0)                     # failsafe cycles: zero command
    sat = runs['saturation and windup']
    assert np.any(np.abs(sat.n) == 60.0) and np.all(np.abs(sat.z) <= 0.2)
    assert fused.dynamics.substeps_for_speed(60.0, 1.2192, 0.01) == 2
    assert runs['sonar spikes'].counts['rejected'].min() > 0          # the gate meets them
    assert runs['random dropouts'].counts['invalid'].min() > 0        # +inf returns
    both = runs['spikes and dropouts, no noise'].counts
    assert both['rejected'].min() > 0 and both['invalid'].min() > 0
    ramp = runs['setpoint rate limit']
    assert ramp.counts['invalid'].min() > 0 and np.any(ramp.n[1:] == 0.0)   # the failsafe


def test_sweep_batches_per_point_parameters_and_seed_rows():
    """A sweep's chunk: (seeds, points) with a parameter per point column and one generator
    per seed row shared along the row, and the final-sample-only record."""
    sc = apply_overrides(_paper(8.0), {'controller.eta': np.array([0.15, 0.3, 0.6]),
                                       'plant.tau': np.array([0.0, 0.3, 0.9])})
    for record in (('x', 'n', 'x_est'), False):
        a = simulate(sc, (5, 3), record=record, seed=[1, 2, 3, 4, 5], engine='compiled')
        b = simulate(sc, (5, 3), record=record, seed=[1, 2, 3, 4, 5], engine='numpy')
        _same(a, b)
        assert a.x.shape[1:] == (5, 3)
    # one seed for the whole batch (one generator draws every vehicle each ping)
    _same(simulate(sc, (2, 3), record=('x',), seed=9, engine='compiled'),
          simulate(sc, (2, 3), record=('x',), seed=9, engine='numpy'))


def test_a_run_does_not_depend_on_its_batch():
    """Seed per run: a vehicle's history is the same alone and among others, and the same as
    one scenario of batch shape () on the numpy path (the node's scalar rules)."""
    sc = _paper(6.0)
    many = simulate(sc, (9,), record=('x', 'n'), seed=list(range(40, 49)), engine='compiled')
    one = simulate(sc, (1,), record=('x', 'n'), seed=[44], engine='compiled')
    assert np.array_equal(many.x[:, 4], one.x[:, 0])
    scalar = simulate(sc.replace(seed=44), (), record=('x', 'n'), engine='numpy')
    assert np.array_equal(one.x[:, 0], scalar.x)
    assert np.array_equal(one.n[:, 0], scalar.n)


def test_auto_compiles_large_batches_and_keeps_the_rest_on_numpy(monkeypatch):
    calls = []
    real = fused.simulate
    monkeypatch.setattr(fused, 'simulate', lambda *a, **k: calls.append(a[1]) or real(*a, **k))
    sc = _paper(1.0)
    n = AUTO_COMPILED_VEHICLES
    simulate(sc, (n,), record=False, seed=list(range(n)))
    simulate(sc, (n - 1,), record=False, seed=list(range(n - 1)))      # too small
    simulate(sc, (n,), record=True, seed=list(range(n)))               # full histories
    bad = sc.replace(sonar=sc.sonar.replace(bad_value_probability=0.1))
    simulate(bad, (n,), record=False, seed=list(range(n)))             # not compiled
    assert calls == [(n,)]


def test_events_fall_due_at_the_numpy_paths_ticks():
    # 100 Hz: t = 4.0 s is tick 400 (both events, in their order), 7.005 s falls between
    # ticks 700 and 701: due at 701; 100 s is after the last tick (1200 at 12 s): never
    from auv_plant_sim.sim.support import event_schedule
    from auv_plant_sim.sim.tick import event_due
    assert event_due(4.0, 4.0) and event_due(4.0 + 5e-13, 4.0) and not event_due(7.005, 7.0)
    ticks, setpoint, current, _floor, target = event_schedule(
        _variants()['events'].events, 0.01, 1200)
    assert list(ticks) == [400, 400, 701]
    assert list(setpoint[:1]) == [-3.0] and np.isnan(setpoint[1]) and setpoint[2] == -2.5
    assert np.isnan(current[0]) and current[1] == -0.5 and np.isnan(current[2])
    assert list(np.isnan(target)) == [True, True, False] and target[2] == 5.5
    sc = _variants()['events']
    res = simulate(sc, (4,), record=('setpoint',), seed=[3, 17, 101, 7], engine='compiled')
    sp = res.history('setpoint')[:, 0]
    assert sp[399] == -2.0 and sp[400] == -3.0 and sp[700] == -3.0 and sp[701] == -2.5
    assert sp[-1] == -2.5


@pytest.mark.parametrize('change, words', [
    (dict(events=({'t': 1.0, 'estimator': {'gate_threshold': 5.0}},)), 'events changing'),
    (dict(events=({'t': 1.0, 'plant': {'tau': 0.5}},)), 'events changing'),
    (dict(sonar='bad_value_probability'), 'bad sonar values'),
    (dict(sonar='spike_probability', gaussian=True), 'with gaussian noise'),
    (dict(sonar='stamp_disorder_probability'), 'stamp disorder'),
    (dict(controller='disturbance_observer'), 'beyond-the-paper'),
])
def test_compiled_refuses_what_it_does_not_run(change, words):
    sc = _paper(1.0)
    if 'sonar' in change:
        sc = sc.replace(sonar=sc.sonar.replace(**{change['sonar']: 0.1}))
        if change.get('gaussian'):
            sc = sc.replace(sonar=sc.sonar.replace(noise_model='gaussian'))
    elif 'controller' in change:
        sc = sc.replace(controller=sc.controller.replace(**{change['controller']: True}))
    else:
        sc = sc.replace(**change)
    assert words in fused.unsupported(sc, record=False)
    with pytest.raises(ValueError, match=words):
        simulate(sc, (2,), record=False, seed=[1, 2], engine='compiled')
    with pytest.raises(ValueError, match='full histories'):
        simulate(_paper(1.0), (2,), record=True, seed=[1, 2], engine='compiled')
    with pytest.raises(ValueError, match="engine = 'fast' is not allowed"):
        simulate(_paper(1.0), (2,), engine='fast')


def test_the_cache_folder_follows_the_rule_sources(tmp_path, monkeypatch):
    """An edited rule gets a new cache folder (never a stale compiled loop); no usable folder:
    None (compile in memory)."""
    monkeypatch.setenv('AUV_SERVO_CACHE_DIR', str(tmp_path / 'cache'))
    first = fused.cache_dir()
    assert first is not None and first.parent == tmp_path / 'cache'
    from pathlib import Path
    real = Path.read_bytes
    monkeypatch.setattr(Path, 'read_bytes', lambda self: real(self) + (
        b'# edited' if self.name == 'dynamics.py' else b''))
    assert fused.cache_dir() not in (None, first)
    monkeypatch.setattr(Path, 'read_bytes', lambda self: real(self) + (
        b'# edited' if self.name == 'compiled.py' else b''))
    assert fused.cache_dir() not in (None, first)      # the loop's own module is hashed too
    blocked = tmp_path / 'file'
    blocked.write_text('not a folder')
    monkeypatch.setenv('AUV_SERVO_CACHE_DIR', str(blocked))
    assert fused.cache_dir() is None


def test_a_rate_limit_per_point_and_its_absence_in_one_chunk_equal_the_numpy_path():
    # a sweep chunk's points as columns: no limit (0), 0.2 and 0.6 m/s
    sc = _paper()
    sc = sc.replace(controller=sc.controller.replace(
        setpoint_rate_limit=np.array([0.0, 0.2, 0.6])))
    rec = ('x', 'setpoint') + SONAR_RATE + CONTROL_RATE
    a = simulate(sc, (4, 3), record=rec, seed=[3, 17, 101, 7], engine='compiled')
    b = simulate(sc, (4, 3), record=rec, seed=[3, 17, 101, 7], engine='numpy')
    _same(a, b)
    # the limit-0 column is the plain law's run, bit for bit; the limited ones differ
    plain = simulate(_paper(), (4,), record=rec, seed=[3, 17, 101, 7], engine='compiled')
    assert np.array_equal(a.x[:, :, 0], plain.x) and np.array_equal(a.n[:, :, 0], plain.n)
    assert not np.array_equal(a.x[:, :, 1], plain.x) and not np.array_equal(a.x[:, :, 2],
                                                                            a.x[:, :, 1])


@pytest.mark.parametrize('seed', [11, [3, 17]])
def test_faults_of_one_generator_for_the_batch_or_one_per_row_equal_the_numpy_path(seed):
    sc = _paper()
    sc = sc.replace(sonar=sc.sonar.replace(spike_probability=0.1, dropout_probability=0.05))
    rec = ('x', 'range_measured') + CONTROL_RATE
    a = simulate(sc, (2, 3), record=rec, seed=seed, engine='compiled')
    b = simulate(sc, (2, 3), record=rec, seed=seed, engine='numpy')
    _same(a, b, names=rec)
    r = a.history('range_measured')
    assert np.isinf(r).any() and np.isfinite(r).any()        # the dropouts really happen


def test_faults_and_the_rate_limit_across_lane_groups_with_a_partial_failsafe():
    # 300 vehicles (3 lane groups of 128, 2 compiled blocks): the dropout state and the
    # commanded position start afresh in each group; random dropouts put some vehicles in
    # failsafe while others run (the commanded position held per vehicle)
    sc = _paper(8.0)
    sc = sc.replace(sonar=sc.sonar.replace(spike_probability=0.05, dropout_probability=0.04,
                                           dropout_duration=0.5),
                    controller=sc.controller.replace(setpoint_rate_limit=0.4),
                    coast_timeout_s=0.2, estimate_timeout_s=0.3)
    assert fused.LANES < 300
    rec = ('x', 'range_measured') + CONTROL_RATE
    a = simulate(sc, (300,), record=rec, seed=list(range(300)), engine='compiled')
    b = simulate(sc, (300,), record=rec, seed=list(range(300)), engine='numpy')
    _same(a, b, names=rec)
    zero = a.history('n')[1:] == 0.0
    assert np.any(zero.any(axis=1) & ~zero.all(axis=1))   # ticks with some vehicles failsafe
