"""The fast paths of sweeps and ``auv-servo reproduce`` give the numbers of the slow ones, bit
for bit: a sweep chunk's metrics whatever its metric blocks, the paper's figure runs through
the compiled loop, the ensembles' batched metrics and engine."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from auv_plant_sim.paper import ensemble
from auv_plant_sim.paper.cases import PAPER_CASES
from auv_plant_sim.paper.reproduce import full_run
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.sweep import chunk as runner

def _bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind == 'f' and b.dtype.kind == 'f':
        return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))
    return a.shape == b.shape and np.array_equal(a, b)


@pytest.mark.pure
def test_sweep_chunk_columns_do_not_depend_on_the_metric_blocks(monkeypatch):
    base = load_scenario('paper_step').replace(duration_s=15.0)
    args = (base, ['controller.phi', 'plant.tau'], [(0.2, 0.0), (0.4, 0.3), (0.6, 0.6)],
            [4, 7, 9], [11, 12, 13, 14], [0, 1, 2, 3], 6, 5.0)
    whole = runner.run_chunk(*args)
    # 3 points: blocks of 2 runs slice one seed row's points, of 5 take whole seed rows
    for block_runs in (2, 5):
        monkeypatch.setattr(runner, 'METRICS_BLOCK_RUNS', block_runs)
        blocked = runner.run_chunk(*args)
        assert whole.keys() == blocked.keys()
        for key in whole:
            assert whole[key] == blocked[key] or _bits(whole[key], blocked[key]), key
    # runs in (point, seed) order
    assert whole['run_id'][:5] == [24, 25, 26, 27, 42]
    assert whole['seed'][:5] == [11, 12, 13, 14, 11]


@pytest.mark.pure
def test_a_compiled_chunk_in_seed_slices_equals_the_chunk_as_one_batch(monkeypatch):
    # 3 points x 24 seeds: compiled; slices of 7 runs are 2 seed rows (6 runs) at a time
    base = load_scenario('paper_step').replace(duration_s=12.0)
    seeds = list(range(40, 64))
    args = (base, ['controller.phi'], [(0.2,), (0.4,), (0.6,)], [0, 1, 2], seeds,
            list(range(24)), 24, 4.0)
    res = runner.simulate_chunk(base, args[1], args[2], seeds)
    whole = runner.chunk_columns(res, *args[1:])
    monkeypatch.setattr(runner, 'SIM_SLICE_RUNS', 7)
    assert runner.seed_slices(24, 3, 'compiled') == [slice(s, s + 2) for s in range(0, 24, 2)]
    assert runner.seed_slices(24, 3, 'numpy') == [slice(0, 24)]
    assert runner.seed_slices(5, 100, 'compiled') == [slice(s, s + 1) for s in range(5)]
    seen: list[float] = []
    sliced = runner.run_chunk(*args, report=seen.append)
    assert whole.keys() == sliced.keys()
    for key in whole:
        assert whole[key] == sliced[key] or _bits(whole[key], sliced[key]), key
    # the runs differ (so the comparison saw distinct values) and the progress is the chunk's
    assert len(set(whole['late_p2p_m'])) == 72
    assert seen == sorted(seen) and seen[-1] == 1.0 and len(seen) >= 12


@pytest.mark.pure
@pytest.mark.parametrize('name', ['fig6_tau_0.5', 'fig3_windup'])
def test_figure_run_equals_the_numpy_run(name):
    sc = PAPER_CASES[name].replace(duration_s=6.0)
    fast, slow = full_run(sc), simulate(sc, engine='numpy')
    assert fast.every == slow.every == {}
    for f in dataclasses.fields(slow):
        a, b = getattr(fast, f.name), getattr(slow, f.name)
        if f.name == 'counts':
            assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
        elif isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and _bits(a, b), f.name
        else:
            assert a == b, f.name


@pytest.mark.pure
def test_ensemble_batch_metrics_equal_one_run_at_a_time():
    sc = PAPER_CASES['fig5_noise_0.5'].replace(duration_s=30.0)
    res = simulate(sc, (3, 1), seed=[1, 2, 3], record=ensemble.RECORD, engine='compiled')
    hist = {k: np.moveaxis(res.history(k), 0, -1)[:, 0] for k in ensemble.RECORD}
    batch = ensemble.batch_seed_metrics(res.t, *(np.ascontiguousarray(hist[k])
                                                 for k in ensemble.RECORD),
                                        res.sigma[-1, :, 0], sc, 10.0)
    assert len(batch) == 3
    for j, m in enumerate(batch):
        one = ensemble.run_seed_metrics(res.t, *(hist[k][j] for k in ensemble.RECORD),
                                        float(res.sigma[-1, j, 0]), sc, 10.0)
        assert m.keys() == one.keys()
        assert all(_bits(m[k], one[k]) for k in m), j
    # the seeds' runs differ (the noise draws), so the comparison saw distinct runs
    assert len({m['final_error_ft'] for m in batch}) == 3


@pytest.mark.pure
def test_ensemble_compiled_equals_the_numpy_path(monkeypatch):
    # one batch of two points (the numpy path takes a few seconds)
    cases = {n: PAPER_CASES[n] for n in ('fig6_tau_0.2', 'fig6_tau_1.0')}
    fast = ensemble.run_ensemble(cases, [3], 30.0)
    monkeypatch.setattr(ensemble, '_engine', lambda sc: 'numpy')
    slow = ensemble.run_ensemble(cases, [3], 30.0)
    assert fast.keys() == slow.keys()
    for case in fast:
        assert fast[case].keys() == slow[case].keys()
        for key in fast[case]:
            assert _bits(fast[case][key], slow[case][key]), (case, key)


def _pool_process_state(i: int, report=None) -> tuple[bool, bool, int, bool]:
    import sys
    from auv_plant_sim.sim import compiled
    from auv_plant_sim.sweep import warm
    # the fork server loaded the cached loop without numba's registries (lean_cache_load):
    # numba's numpy support modules were never imported
    return (warm.WARM, 'auv_plant_sim.sim.compiled' in sys.modules, len(compiled._run.overloads),
            'numba.np.arraymath' in sys.modules)


def _pool_process_run(seed: int, report=None) -> tuple[np.ndarray, ...]:
    return _small_run(seed)


def _small_run(seed: int) -> tuple[np.ndarray, ...]:
    from auv_plant_sim.sim import compiled
    sc = load_scenario('paper_step').replace(duration_s=4.0)
    res = compiled.simulate(sc, (3, 2), seed=[seed, seed + 1, seed + 2],
                            record=('x', 'n', 'x_est'))
    return res.x, res.x_est, res.n, res.counts['accepted']


@pytest.mark.process
def test_pool_processes_start_with_the_compiled_loop_loaded():
    from auv_plant_sim.sweep.engines import PoolEngine, pool_context
    if pool_context().get_start_method() != 'forkserver':
        pytest.skip('no forkserver here: the pool spawns its processes')

    class Task:
        def __init__(self, index):
            self.index = index
    pool = PoolEngine(2)
    try:
        states = [r for _, r in pool.map(_pool_process_state, [(Task(i), (i,))
                                                                for i in range(2)])]
        runs = dict(pool.map(_pool_process_run, [(Task(i), (7 * i + 1,)) for i in range(2)]))
    finally:
        pool.close()
    # forked from the fork server after its preload: the loop was loaded before any task
    assert states == [(True, True, 1, False), (True, True, 1, False)]
    # the loop loaded that way runs as one loaded by numba itself (this process), bit for bit
    for task, hist in runs.items():
        here = _small_run(7 * task.index + 1)
        assert all(_bits(a, b) for a, b in zip(hist, here)), task.index


@pytest.mark.pure
def test_without_module_refuses_an_import_for_its_duration_only():
    import importlib
    import sys
    from auv_plant_sim.sweep.warm import without_module
    name = 'json.tool'      # a standard module the test process has not imported
    sys.modules.pop(name, None)
    with without_module(name):
        with pytest.raises(ImportError):
            importlib.import_module(name)
    assert importlib.import_module(name).__name__ == name
    with without_module(name):    # imported already: left alone
        assert importlib.import_module(name) is sys.modules[name]


def _sigint_ignored(i: int) -> tuple[int, bool]:
    import os
    import signal
    import time
    time.sleep(0.2)        # (both processes take one)
    return os.getpid(), signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def _start_then_sleep(started: str, done: str) -> None:
    import time
    from pathlib import Path
    Path(started).write_text('started')
    time.sleep(60)
    Path(done).write_text('done')


@pytest.mark.process
def test_pool_processes_ignore_sigint_and_an_interrupted_close_ends_their_tasks(tmp_path):
    import time
    from concurrent.futures import ProcessPoolExecutor
    from auv_plant_sim.sweep import engines
    executor = ProcessPoolExecutor(2, mp_context=engines.pool_context(),
                                   initializer=engines.pool_process_start)
    try:
        states = dict(executor.map(_sigint_ignored, range(2)))
        # a Ctrl-C reaches the whole group: the pool processes leave it to the command
        assert len(states) == 2 and all(states.values())
        paths = [(tmp_path / f'started{i}', tmp_path / f'done{i}') for i in range(2)]
        for started, done in paths:
            executor.submit(_start_then_sleep, str(started), str(done))
        deadline = time.monotonic() + 60
        while not all(s.exists() for s, _ in paths):
            assert time.monotonic() < deadline, 'the tasks never started'
            time.sleep(0.01)
        processes = list(executor._processes.values())
    finally:
        # as the command's close does while an interrupt propagates: the running tasks end
        engines.end_pool(executor, interrupted=True)
    assert processes and not any(p.is_alive() for p in processes)
    assert not any(d.exists() for _, d in paths)
