"""``auv-servo sweep``: bad specs, engine equivalence (in-process vs a 2-worker Dask
LocalCluster), resume after a kill, agreement with ``closed_loop.simulate``, the verdict, and
``auv-servo run --set`` through the node graph."""

from __future__ import annotations

import json
import os
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from auv_plant_sim.metrics.step import step_response_metrics
from auv_plant_sim import cli
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.scenario.overrides import apply_overrides, parse_sets
from auv_plant_sim.plant.sonar import RowStreams
from auv_plant_sim.sweep.verdict import STABLE, UNDETERMINED, UNSTABLE, VERDICT_NAMES
from auv_plant_sim.sweep.chunk import run_chunk, run_metrics
from auv_plant_sim.sweep.runner import SweepSpec, build_points, sweep
from auv_plant_sim.sweep.engines import ChunkProgress, DaskEngine, quiet_shutdown
from auv_plant_sim.sweep.plan import makespan, plan_chunks

BIN = Path(sys.executable).parent
TINY = ['--grid', 'plant.tau=0,0.8', '--grid', 'controller.eta=0.3048,0.6096',
        '--seeds', '3', '--duration', '6', '--window', '2']


def tiny_spec(**kw) -> SweepSpec:
    args = dict(scenario='paper_step', grid=(('plant.tau', (0.0, 0.8)),
                                             ('sonar.noise_amplitude', (0.1, 0.2))),
                seeds=3, duration_s=6.0, window_s=2.0)
    args.update(kw)
    return SweepSpec(**args)


def assert_tables_bitwise_equal(a: Path, b: Path) -> None:
    ta, tb = pq.read_table(a), pq.read_table(b)
    assert ta.schema == tb.schema
    assert ta.num_rows == tb.num_rows > 0
    for name in ta.column_names:
        x = ta.column(name).to_numpy(zero_copy_only=False)
        y = tb.column(name).to_numpy(zero_copy_only=False)
        if x.dtype == np.float64:
            assert np.array_equal(x.view(np.uint64), y.view(np.uint64)), name
        else:
            assert list(x) == list(y), name


@pytest.mark.pure
@pytest.mark.parametrize('argv, needle', [
    (['--grid', 'plant.taux=1'], "'taux' is not a field of plant"),
    (['--grid', 'plnt.tau=1'], "section 'plnt' is not known"),
    (['--grid', 'plant.tau=0,-1'], 'tau = -1'),
    (['--grid', 'plant.tau=0,a'], 'all numbers or all words'),
    (['--grid', 'controller.boundary_layer=sat,cubic'], 'boundary_layer'),
    (['--grid', 'plant.tau'], 'must be SECTION.FIELD=VALUE'),
    (['--random', 'plant.tau=1:0.5', '--samples', '3'], 'LOW < HIGH'),
    (['--random', 'plant.tau=0:1'], '--samples N'),
    (['--grid', 'plant.tau=0', '--seeds', '0'], '--seeds = 0'),
    (['--grid', 'plant.tau=0', '--duration', '20', '--window', '10'], '3 windows'),
    (['--grid', 'plant.tau=0', '--scenario', 'nope'], "scenario 'nope' is not known"),
    (['--grid', 'plant.tau=0', '--grid', 'plant.tau=1'], 'swept twice'),
    ([], 'nothing to sweep'),
    (['--grid', 'plant.tau=0', '--scheduler', 'tcp://127.0.0.1:1'], 'cannot connect'),
    (['--grid', 'plant.tau=0', '--workers', '0'], '--workers = 0'),
    (['--grid', 'plant.tau=0', '--jobs', '-1'], '--jobs = -1'),
    (['--grid', 'plant.tau=0', '--jobs', '2', '--workers', '2'], '--jobs is not allowed'),
    (['--grid', 'scenario.duration_s=10,20'], 'use --duration'),
])
def test_bad_spec_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, argv, needle):
    out = tmp_path / 'sweep'
    assert cli.main(['sweep', '--out', str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('auv-servo: error: ') and needle in err[0], err
    assert not out.exists()


@pytest.mark.pure
def test_existing_sweep_without_resume_is_refused_and_kept(tmp_path, capsys):
    out = tmp_path / 'sweep'
    assert cli.main(['sweep', '--out', str(out), *TINY]) == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.rglob('*') if p.is_file()}
    assert cli.main(['sweep', '--out', str(out), *TINY]) == 2
    assert '--resume' in capsys.readouterr().err
    assert {p.name: p.stat().st_mtime_ns for p in out.rglob('*') if p.is_file()} == before
    # a resume with another spec is refused too
    assert cli.main(['sweep', '--out', str(out), *TINY[:-1], '1', '--resume']) == 2


@pytest.mark.graph
def test_run_set_bad_override_is_one_line_exit_2(tmp_path, capsys):
    assert cli.main(['run', '--set', 'plant.tau=-1', '--no-record',
                     '--out', str(tmp_path / 'r')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'plant.tau' in err[0] and 'tau = -1' in err[0]


@pytest.mark.process
def test_in_process_equals_two_worker_local_cluster_bitwise(tmp_path):
    spec = tiny_spec()
    one = sweep(spec, tmp_path / 'inproc', plots=False)
    two = sweep(tiny_spec(chunk_runs=2), tmp_path / 'dask', workers=2, plots=False)
    assert two['engine']['kind'] == 'dask-local' and two['engine']['workers'] == 2
    # sonar values split the points; 12 runs in chunks of <= 2: 6, a multiple of 2 workers
    assert one['chunks'] == 2 and (two['chunks'], two['plan_parallel']) == (6, 2)
    for name in ('runs.parquet', 'points.parquet'):
        assert_tables_bitwise_equal(tmp_path / 'inproc' / name, tmp_path / 'dask' / name)
    runs = pq.read_table(tmp_path / 'inproc' / 'runs.parquet').to_pydict()
    assert runs['run_id'] == list(range(12))
    assert runs['seed'] == [1, 2, 3] * 4
    summary = json.loads((tmp_path / 'dask' / 'summary.json').read_text())
    assert summary['vehicle_steps'] == 12 * 600 and summary['vehicle_steps_per_s'] > 0
    # per-point aggregates are the seeds' mean / sd / fractions
    points = pq.read_table(tmp_path / 'inproc' / 'points.parquet').to_pydict()
    e = np.array(runs['final_error_m']).reshape(4, 3)
    assert np.allclose(points['final_error_m_mean'], e.mean(axis=1), rtol=0, atol=1e-15)
    assert np.allclose(points['final_error_m_sd'], e.std(axis=1, ddof=1), rtol=0, atol=1e-15)
    settled = np.array(runs['settled']).reshape(4, 3)
    assert points['fraction_settled'] == list(settled.mean(axis=1))


def _alloc_faults(rounds: int = 300, size: int = 40_000) -> int:
    # minor page faults of this thread while numpy allocates and frees 320 kB arrays
    import resource
    f0 = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    for _ in range(rounds):
        a = np.ones(size)
        b = a * 2.0
        del a, b
    return resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - f0


def _worker_threads(dask_worker) -> dict[str, object]:
    return {'profiler': 'profile' in dask_worker.periodic_callbacks,
            'tick_s': dask_worker._tick_interval}


@pytest.mark.process
@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='glibc malloc, RUSAGE_THREAD')
def test_dask_workers_keep_batch_temporaries_instead_of_faulting_them_in_again():
    # issue 9: the nanny's MALLOC_TRIM_THRESHOLD_=65536 made every freed batch temporary go
    # back to the system (about 50 page faults per 320 kB array: 47,000 in this loop); the
    # engine's worker plugin gives every worker the settings the in-process engine runs with.
    # And the LocalCluster's workers run without the threads that woke every 10-100 ms for the
    # GIL (profiler, event-loop tick, monitors); this process's dask config is left as it was.
    import distributed  # noqa: F401  (its config defaults)
    from auv_plant_sim.sweep.engines import LOCAL_CLUSTER_CONFIG, worker_config
    before = worker_config(None)   # this process's values of the keys
    engine = DaskEngine(workers=1, scheduler=None)
    try:
        assert list(engine.batch_malloc().values()) == [True]
        on_worker = engine.client.submit(_alloc_faults, pure=False).result()
        configs = list(engine.client.run(worker_config).values())
        threads = list(engine.client.run(_worker_threads).values())
    finally:
        engine.close()
    assert on_worker < 3_000, on_worker
    assert configs == [LOCAL_CLUSTER_CONFIG]
    assert threads == [{'profiler': False, 'tick_s': 1.0}]
    assert worker_config(None) == before
    assert before['distributed.worker.profile.enabled'] is True   # the default, here


@pytest.mark.process
@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='glibc malloc')
def test_jobs_pool_processes_run_with_the_batch_malloc_settings():
    # the compiled closed loop leaves a chunk mostly its metrics' temporaries: with glibc's
    # default settings a 7,824-run chunk faulted in 463,000 pages and took 1.65x as long
    from auv_plant_sim.sweep.engines import PoolEngine, pool_batch_malloc
    engine = PoolEngine(1)
    try:
        assert engine.executor.submit(pool_batch_malloc).result(timeout=120) is True
    finally:
        engine.close()
    assert pool_batch_malloc() is False       # this process: never set by the pool


def _worker_plugins(dask_scheduler) -> list[str]:
    return sorted(dask_scheduler.worker_plugins)


@pytest.mark.process
def test_a_visited_scheduler_keeps_no_plugin_of_ours_after_the_sweep():
    # --scheduler: the workers run the sweep with the batch malloc settings, and workers
    # that join the (shared) cluster after it do not get them
    from dask.distributed import Client, LocalCluster
    from auv_plant_sim.sweep.dask_worker import BatchMallocPlugin
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=':0') as cluster, Client(cluster) as owner:
        engine = DaskEngine(workers=None, scheduler=cluster.scheduler_address)
        assert list(engine.batch_malloc().values()) == [True]
        assert BatchMallocPlugin.name in owner.run_on_scheduler(_worker_plugins)
        engine.close()
        assert BatchMallocPlugin.name not in owner.run_on_scheduler(_worker_plugins)


@pytest.mark.process
def test_local_cluster_sweep_shuts_down_without_a_traceback(tmp_path, spawn):
    # issue 9: the LocalCluster's shutdown printed a CommClosedError heartbeat traceback
    out = tmp_path / 'sweep'
    proc = spawn([BIN / 'auv-servo', 'sweep', *TINY, '--workers', '2', '--out', out])
    assert proc.wait(timeout=180) == 0, proc.stderr_text()
    err = proc.stderr_text(None)
    assert 'Traceback' not in err and 'CommClosedError' not in err, err
    assert json.loads((out / 'summary.json').read_text())['engine']['workers'] == 2


@pytest.mark.pure
def test_quiet_shutdown_silences_distributed_only_while_closing():
    import logging

    class Keep(logging.Handler):
        def __init__(self):
            super().__init__()
            self.messages = []

        def emit(self, record):
            self.messages.append(record.getMessage())

    worker, other = logging.getLogger('distributed.worker'), logging.getLogger('auv.other')
    keep = Keep()
    level = worker.level
    for lg in (worker, other):
        lg.addHandler(keep)
    try:
        with quiet_shutdown():
            worker.error('heartbeat failed')           # the shutdown noise: dropped
            other.error('not distributed')            # other loggers: kept
        worker.error('during the run')                 # after the close: kept
    finally:
        for lg in (worker, other):
            lg.removeHandler(keep)
    assert keep.messages == ['not distributed', 'during the run']
    assert worker.level == level


@pytest.mark.process
def test_two_process_in_process_engine_equals_one_process_bitwise(tmp_path):
    # issue 9: chunks on 2 local processes (and other chunk sizes) give the same tables
    one = sweep(tiny_spec(), tmp_path / 'one', plots=False)
    two = sweep(tiny_spec(chunk_runs=4), tmp_path / 'two', plots=False, jobs=2)
    assert {k: two['engine'][k] for k in ('kind', 'workers')} == {'kind': 'in-process',
                                                                  'workers': 2}
    assert one['chunks'] == 2 and two['chunks'] == 4
    for name in ('runs.parquet', 'points.parquet'):
        assert_tables_bitwise_equal(tmp_path / 'one' / name, tmp_path / 'two' / name)


def single_group_spec(**kw) -> SweepSpec:
    # 6 points in one group (tau and eta are batched) x 3 seeds = 18 runs
    args = dict(scenario='paper_step', grid=(('plant.tau', (0.0, 0.4, 0.8)),
                                             ('controller.eta', (0.3048, 0.6096))),
                seeds=3, duration_s=6.0, window_s=2.0, chunk_runs=8)
    args.update(kw)
    return SweepSpec(**args)


@pytest.mark.process
def test_balanced_plan_gives_the_fixed_plans_tables_and_a_resume_keeps_it(tmp_path):
    # issue 9: 3 chunks of 6 runs in one process; on 2 processes a multiple of 2 (4 chunks of
    # 6, 6, 3, 3 runs), the same tables bit for bit; a resume on 1 process keeps that plan
    one = sweep(single_group_spec(), tmp_path / 'one', plots=False)
    two = sweep(single_group_spec(), tmp_path / 'two', plots=False, jobs=2)
    assert (one['chunks'], one['plan_parallel']) == (3, 1)
    assert (two['chunks'], two['plan_parallel'], two['largest_chunk_runs']) == (4, 2, 6)
    for name in ('runs.parquet', 'points.parquet'):
        assert_tables_bitwise_equal(tmp_path / 'one' / name, tmp_path / 'two' / name)
    kept = sorted((tmp_path / 'two' / 'chunks').glob('chunk_*.parquet'))
    kept[1].unlink()
    (tmp_path / 'two' / 'runs.parquet').unlink()
    again = sweep(single_group_spec(), tmp_path / 'two', plots=False, resume=True)
    assert (again['chunks'], again['plan_parallel']) == (4, 2)
    assert again['runs_computed'] == 18 - again['runs_resumed'] < 18
    for name in ('runs.parquet', 'points.parquet'):
        assert_tables_bitwise_equal(tmp_path / 'one' / name, tmp_path / 'two' / name)


def _plan_shapes():
    # (grid, seeds, max_runs): one group; groups of unequal sizes (sonar values are not
    # batched); seeds over several blocks; the issue's 5 chunks of 4,096 runs
    tau = ('plant.tau', tuple(0.1 * i for i in range(16)))
    eta = ('controller.eta', tuple(0.1 + 0.05 * i for i in range(16)))
    yield (tau, eta), 80, 4096                                       # 20,480 runs: 5 chunks
    yield (tau,), 7, 10                                             # 112 runs, seeds split
    yield (('plant.tau', (0.0, 0.4, 0.8)), ('sonar.noise_amplitude', (0.1, 0.2))), 5, 4
    yield (('plant.tau', (0.0, 0.4, 0.8, 1.2, 1.6)),), 1, 2                # 5 runs, 3 chunks
    yield (tau, ('sonar.noise_amplitude', (0.1, 0.2, 0.3))), 9, 50


@pytest.mark.pure
@pytest.mark.parametrize('parallel', [1, 2, 3, 4])
@pytest.mark.parametrize('shape', list(_plan_shapes()), ids=lambda s: f'{s[1]}seeds-{s[2]}')
def test_chunk_plan_covers_every_run_once_in_a_multiple_of_the_processes(shape, parallel):
    grid, seeds, max_runs = shape
    spec = SweepSpec(scenario='paper_step', grid=grid, seeds=seeds, duration_s=6.0,
                     window_s=2.0)
    _, rows = build_points(spec)
    fixed = plan_chunks(spec, rows, max_runs)
    chunks = plan_chunks(spec, rows, max_runs, parallel)
    runs = [(p, j) for c in chunks for p in c.points for j in c.seed_indices]
    assert sorted(runs) == [(p, j) for p in range(len(rows)) for j in range(seeds)]
    assert [c.index for c in chunks] == list(range(len(chunks)))
    assert max(c.runs for c in chunks) <= max_runs
    sonar = {i: rows[p][-1] for i, c in enumerate(chunks) for p in c.points}
    if len(grid) > 1 and grid[-1][0].startswith('sonar.'):   # one sonar value per chunk
        assert all(len({rows[p][-1] for p in c.points}) == 1 for c in chunks), sonar
    if parallel == 1:
        assert chunks == fixed
        return
    assert len(fixed) > 1 and len(chunks) % parallel == 0
    # the busiest process does no more than its share plus one of the larger chunks
    total = len(rows) * seeds
    assert makespan([c.runs for c in chunks], parallel) <= \
        min(makespan([c.runs for c in fixed], parallel),
            -(-total // parallel) + max(c.runs for c in chunks))
    assert plan_chunks(spec, rows, max_runs, parallel) == chunks     # deterministic


@pytest.mark.pure
def test_issue_example_five_chunks_on_two_processes_become_an_even_split():
    grid = (('plant.tau', tuple(0.1 * i for i in range(16))),
            ('controller.eta', tuple(0.1 + 0.05 * i for i in range(16))))
    spec = SweepSpec(scenario='paper_step', grid=grid, seeds=80, duration_s=6.0, window_s=2.0)
    _, rows = build_points(spec)
    fixed = plan_chunks(spec, rows, 4096)
    two = plan_chunks(spec, rows, 4096, 2)
    assert len(fixed) == 6 and makespan([c.runs for c in fixed], 2) == 3 * 4080
    assert len(two) % 2 == 0 and makespan([c.runs for c in two], 2) == 20480 // 2


@pytest.mark.pure
def test_chunk_reports_progress_while_it_simulates_and_the_bar_counts_every_run_once():
    base, rows = build_points(tiny_spec())
    fractions: list[float] = []
    run_chunk(base, tiny_spec().fields, rows[:2], [0, 1], [1, 2, 3], [0, 1, 2], 3, 2.0,
              report=fractions.append)
    assert len(fractions) >= 10 and fractions == sorted(fractions)
    assert 0 < fractions[0] < 0.1 and fractions[-1] == 1.0
    got: list[int] = []
    progress = ChunkProgress({0: 6, 1: 10}, got.append)
    for f in (0.1, 0.5, 0.4, 1.0):        # late or repeated reports never count twice
        progress.report(1, f)
    assert 0 < sum(got) < 10
    progress.finish(1)
    progress.report(1, 0.7)
    progress.finish(0)
    assert sum(got) == 16 and all(d > 0 for d in got)


@pytest.mark.pure
def test_batch_metrics_equal_the_runs_one_at_a_time_bitwise():
    # run_metrics on (runs, T) histories is what a chunk computes; each value must be the
    # one-run value bit for bit (NaN and inf runs, estimates missing at the start or inside)
    rng = np.random.default_rng(7)
    t = np.arange(1501) * 0.01
    x = -2.0 + 0.05 * rng.normal(size=(9, t.size)).cumsum(axis=1) / 10
    x[1, 700] = np.nan
    x[2, -300:] = np.inf
    x[3] = -2.0
    n = np.repeat(rng.normal(0.0, 50.0, (9, t.size // 5 + 1)), 5, axis=1)[:, :t.size]
    n[4, 100:400] = 0.0
    x_est = x + rng.normal(0.0, 0.01, x.shape)
    x_est[5, :37] = np.nan
    x_est[6, 500:510] = np.nan
    x_est[7] = np.nan
    n[8, 500:900] = np.where(n[8, 500:900] < 0, -60.0, 60.0)    # at the limit below
    kw = dict(setpoint=-2.0, initial=-5.048, window_s=3.0, control_div=5,
              control_period_s=0.05, has_estimator=True)
    # the command limit one per run (saturation_fraction), 60 rad/s for row 8
    limits = np.array([40.0, 60.0, 80.0, math.inf, 50.0, 60.0, 70.0, 45.0, 60.0])
    batch = run_metrics(t, x, n, x_est, max_propeller_speed=limits, **kw)
    assert 0 < batch['saturation_fraction'][8] < 1 and batch['saturation_fraction'][3] == 0
    for i in range(x.shape[0]):
        one = run_metrics(t, x[i].copy(), n[i].copy(), x_est[i].copy(),
                          max_propeller_speed=float(limits[i]), **kw)
        for key, value in one.items():
            got = batch[key][i]
            assert np.array_equal(np.float64(got), np.float64(value), equal_nan=True) and \
                np.float64(got).tobytes() == np.float64(value).tobytes() or \
                (math.isnan(value) and math.isnan(got)), (i, key, got, value)


@pytest.mark.pure
def test_row_streams_blocks_give_the_scalar_streams_for_any_draw_pattern():
    # repeated uniform/random draws come from per-row blocks; a different draw rewinds them
    rng = np.random.default_rng(3)
    kinds = [('uniform', (-0.2, 0.2)), ('random', ()), ('integers', (0, 6)),
             ('normal', (0.0, 0.3)), ('uniform', (1.0, 3.0))]
    for trial in range(40):
        seeds = [3, 17, 99]
        rows, ref = RowStreams(seeds), [np.random.default_rng(s) for s in seeds]
        for _ in range(int(rng.integers(1, 300))):
            method, args = kinds[int(rng.integers(0, len(kinds)))] if rng.random() < 0.1 \
                else kinds[0]
            got = getattr(rows, method)(*args, (3, 2))
            want = np.array([getattr(g, method)(*args, ()) for g in ref])
            assert np.array_equal(got, np.repeat(want[:, None], 2, axis=1)), (trial, method)


@pytest.mark.graph
def test_sweep_run_agrees_with_closed_loop_simulate(tmp_path):
    spec = SweepSpec(scenario='paper_step', grid=(('plant.tau', (0.0, 0.8)),
                                                  ('controller.eta', (0.3048, 0.6096))),
                     seeds=2, duration_s=8.0, window_s=2.0)
    sweep(spec, tmp_path, plots=False)
    runs = pq.read_table(tmp_path / 'runs.parquet').to_pylist()
    base = load_scenario('paper_step').replace(duration_s=8.0)
    row = next(r for r in runs if r['plant.tau'] == 0.8 and r['controller.eta'] == 0.6096
               and r['seed'] == base.seed + 1)
    sc = apply_overrides(base, {'plant.tau': 0.8, 'controller.eta': 0.6096})
    res = simulate(sc, seed=base.seed + 1)   # one vehicle, scalar fast paths
    m = step_response_metrics(res.t, res.x, sc.setpoint_m, -sc.sonar.target_position,
                              command=res.n, late_window=2.0)
    assert abs(row['final_error_m'] - m['final_error']) <= 1e-9
    assert abs(row['overshoot_m'] - m['overshoot']) <= 1e-9
    assert abs(row['late_p2p_m'] - m['late_p2p']) <= 1e-9
    assert abs(row['iae_m_s'] - m['iae']) <= 1e-9
    rmse = math.sqrt(np.nanmean((res.x_est - res.x) ** 2))
    assert abs(row['estimate_rmse_m'] - rmse) <= 1e-9
    assert abs(row['estimate_max_abs_error_m'] - np.nanmax(np.abs(res.x_est - res.x))) <= 1e-9
    assert row['min_range_m'] == pytest.approx(-np.max(res.x), abs=1e-9)
    # a different seed is different noise
    other = next(r for r in runs if r['plant.tau'] == 0.8 and r['controller.eta'] == 0.6096
                 and r['seed'] == base.seed)
    assert other['final_error_m'] != row['final_error_m']


def _files(out: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns)
            for p in (out / 'chunks').glob('chunk_*.parquet')}




def _descendants(pid: int) -> list[int]:
    # every process below pid (from /proc's parent links; Linux)
    parents: dict[int, list[int]] = {}
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _alive(pid: int) -> bool:
    # running (a zombie has exited: only its parent has not reaped it yet)
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


@pytest.mark.process
def test_resume_after_kill_computes_no_run_twice_and_gives_the_same_tables(tmp_path, spawn):
    argv = ['sweep', '--grid', 'plant.tau=0,0.4,0.8,1.2', '--grid', 'controller.eta=0.3,0.6',
            '--seeds', '2', '--duration', '20', '--window', '5', '--chunk-runs', '1']
    killed = tmp_path / 'killed'
    proc = spawn([BIN / 'auv-servo', *argv, '--out', killed])
    deadline = time.monotonic() + 120
    while len(_files(killed)) < 3 if killed.exists() else True:
        assert proc.poll() is None, proc.stderr_text()
        assert time.monotonic() < deadline, 'no chunk written'
        time.sleep(0.02)
    pool = _descendants(proc.pid)     # the fork server, its pool processes, the tracker
    assert pool, 'the sweep runs no pool'
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    # nothing of the killed sweep lives on (sweep.lifetime): within a bounded wait every
    # process it started has exited
    deadline = time.monotonic() + 30
    while (alive := [p for p in pool if _alive(p)]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive, f'processes of the killed sweep still run: {alive}'
    done = _files(killed)
    assert 3 <= len(done) < 16 and not (killed / 'runs.parquet').exists()
    assert cli.main([*argv, '--out', str(killed), '--resume']) == 0
    summary = json.loads((killed / 'summary.json').read_text())
    assert summary['runs'] == 16 and summary['runs_resumed'] == len(done)
    assert summary['runs_computed'] == 16 - len(done)
    after = _files(killed)
    assert len(after) == 16 and all(after[k] == v for k, v in done.items())  # not recomputed
    full = tmp_path / 'full'
    assert cli.main([*argv, '--out', str(full)]) == 0
    for name in ('runs.parquet', 'points.parquet'):
        assert_tables_bitwise_equal(killed / name, full / name)


@pytest.mark.pure
@pytest.mark.parametrize('stop_s', [39.0, 39.5, 40.3, 41.1])
def test_verdict_does_not_depend_on_where_the_cycle_stops(stop_s):
    t = np.arange(0.0, stop_s, 0.01)
    step = 3.0
    initial, setpoint = -step - 2.0, -2.0
    period = 4.0
    kw = dict(setpoint=setpoint, initial=initial, window_s=10.0, control_div=5,
              control_period_s=0.05, has_estimator=False)

    def wave(t):
        return {'sustained': setpoint + 0.5 * np.sin(2 * np.pi * t / period),
                'growing': setpoint + 0.05 * np.exp(t / 20.0) * np.sin(2 * np.pi * t / period),
                'decaying': setpoint + 2.0 * np.exp(-t / 15.0) * np.sin(2 * np.pi * t / period),
                'quiet': setpoint + 0.01 * np.sin(2 * np.pi * t / period),
                # grows, but stays within the floor (10 % of the step: 0.3 m p2p)
                'noisy': setpoint + 0.05 * (1 + t / 40.0) * np.sin(2 * np.pi * t / period)}

    n = np.zeros_like(t)
    # still 0.6 m p2p (twice the floor) at about 40 s: decaying, but too early to call stable
    want = {'sustained': UNSTABLE, 'growing': UNSTABLE, 'decaying': UNDETERMINED,
            'quiet': STABLE, 'noisy': STABLE}
    for kind, x in wave(t).items():
        m = run_metrics(t, x, n, n, **kw)
        assert (m['verdict'], m['stable']) == (want[kind], want[kind] == STABLE), kind
    cut = run_metrics(t, np.where(t > 30, np.nan, wave(t)['sustained']), n, n, **kw)
    assert (cut['verdict'], cut['stable']) == (UNSTABLE, False)
    # the suggested duration decides the decaying cycle: it is within the floor by then
    longer = run_metrics(t, wave(t)['decaying'], n, n, **kw)['suggest_duration_s']
    assert stop_s < longer <= 120.0
    t2 = np.arange(0.0, longer, 0.01)
    assert run_metrics(t2, wave(t2)['decaying'], np.zeros_like(t2), np.zeros_like(t2),
                       **kw)['verdict'] == STABLE


@pytest.mark.pure
def test_set_parses_like_the_grid():
    assert parse_sets(['plant.tau=0.5', 'controller.boundary_layer=tanh',
                       'estimator.reacquire_count=5']) == {
        'plant.tau': 0.5, 'controller.boundary_layer': 'tanh', 'estimator.reacquire_count': 5}
    sc = apply_overrides(load_scenario('paper_step'), parse_sets(['plant.tau=0.5',
                                                                  'scenario.setpoint_m=-3']))
    assert float(sc.plant.tau) == 0.5 and sc.setpoint_m == -3.0


@pytest.mark.graph
def test_run_set_through_the_node_graph_gives_the_sweep_point(tmp_path):
    duration = 6.0
    spec = SweepSpec(scenario='paper_step', grid=(('plant.tau', (0.6,)),
                                                  ('controller.eta', (0.6096,))),
                     seeds=1, duration_s=duration, window_s=2.0)
    sweep(spec, tmp_path / 'sweep', plots=False)
    row = pq.read_table(tmp_path / 'sweep' / 'runs.parquet').to_pylist()[0]
    out = tmp_path / 'run'
    assert cli.main(['run', '--set', 'plant.tau=0.6', '--set', 'controller.eta=0.6096',
                     '--duration', str(duration), '--no-record', '--out', str(out)]) == 0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert abs(metrics['final_error_m'] - row['final_error_m']) <= 1e-6
    assert abs(metrics['overshoot_m'] - row['overshoot_m']) <= 1e-6


@pytest.mark.pure
@pytest.mark.parametrize('noise_model', ['uniform', 'gaussian'])
def test_sonar_seed_rows_draw_like_single_sonars(noise_model):
    from auv_plant_sim.plant.sonar import SonarModel, SonarParams
    params = SonarParams(noise_model=noise_model, noise_amplitude=0.2, spike_probability=0.2,
                         dropout_probability=0.05, bad_value_probability=0.1)
    seeds = [3, 11, 4]
    batch = SonarModel(params, seed=seeds, batch_shape=(3, 2))
    singles = [[SonarModel(params, seed=s) for _ in range(2)] for s in seeds]
    x = np.array([[0.0, 1.0], [0.5, -1.0], [2.0, 0.0]])
    kinds = set()
    for k in range(300):
        r = batch.measure(x, 0.05 * k)
        for i in range(3):
            for j in range(2):
                one = singles[i][j].measure(x[i, j], 0.05 * k)
                assert np.array_equal(r[i, j], one, equal_nan=True), (k, i, j)
        kinds |= {'nan' if np.isnan(v) else 'inf' if np.isinf(v) else 'finite' for v in r.ravel()}
    assert kinds == {'nan', 'inf', 'finite'}   # the fault draws were exercised
    assert not np.array_equal(r[0], r[1])      # rows are independent streams
    with pytest.raises(ValueError, match='one per row'):
        SonarModel(params, seed=[1, 2], batch_shape=(3,))


@pytest.mark.graph
def test_estimator_noise_sweep_is_one_chunk_and_equals_single_runs(tmp_path):
    # issue 9c: q and R are batched over the points axis like plant/controller fields; each
    # run's metrics equal closed_loop.simulate of its point alone (one vehicle, scalar paths)
    qs, Rs = (0.1, 10.0, 1000.0), (0.00774, 0.05)
    spec = SweepSpec(scenario='paper_step', grid=(('estimator.process_noise', qs),
                                                  ('estimator.measurement_noise', Rs)),
                     seeds=2, duration_s=8.0, window_s=2.0)
    summary = sweep(spec, tmp_path, plots=False)
    assert summary['chunks'] == 1 and summary['runs'] == 12
    base = load_scenario('paper_step').replace(duration_s=8.0)
    control_div = base.control_div
    for row in pq.read_table(tmp_path / 'runs.parquet').to_pylist():
        sc = apply_overrides(base, {'estimator.process_noise': row['estimator.process_noise'],
                                    'estimator.measurement_noise':
                                        row['estimator.measurement_noise']})
        res = simulate(sc, seed=row['seed'])
        m = run_metrics(res.t, res.x, res.n, res.x_est, float(res.setpoint[-1]),
                        sc.initial_position_m - sc.sonar.target_position, 2.0, control_div,
                        1.0 / sc.control_rate_hz, True, noise_std=sc.position_noise_std,
                        setpoints=sc.setpoint_history,
                        max_propeller_speed=sc.controller.max_propeller_speed)
        for key, value in m.items():
            got = row[key]
            if key == 'verdict':        # the table holds the verdict's name
                assert got == VERDICT_NAMES[value], (got, value)
            elif isinstance(value, bool) or math.isnan(value):
                assert got == value or (math.isnan(value) and math.isnan(got)), key
            else:
                assert abs(got - value) <= 1e-12 * max(1.0, abs(value)), (key, got, value)
    runs = pq.read_table(tmp_path / 'runs.parquet').to_pydict()
    assert set(runs['estimator.process_noise']) == set(qs)
    assert len(set(runs['estimate_rmse_m'])) == 12     # every point filters differently


@pytest.mark.pure
def test_the_command_runs_on_every_usable_core_by_default_and_jobs_1_opts_out(tmp_path):
    from auv_plant_sim.sweep.runner import usable_cores
    cores = usable_cores()
    assert cores == len(os.sched_getaffinity(0))
    for argv, workers in (([], cores), (['--jobs', '1'], 1), (['--jobs', '0'], cores)):
        out = tmp_path / f'sweep{len(argv)}{workers}'
        assert cli.main(['sweep', '--out', str(out), *TINY, *argv]) == 0
        summary = json.loads((out / 'summary.json').read_text())
        assert {k: summary['engine'][k] for k in ('kind', 'workers')} == {
            'kind': 'in-process', 'workers': workers}
        assert summary['plan_parallel'] == workers


@pytest.mark.pure
def test_engine_for_names_the_engine_and_why_not_compiled():
    from auv_plant_sim.sim.engine import AUTO_COMPILED_VEHICLES, engine_for
    step, late = load_scenario('paper_step'), load_scenario('sonar_latency')
    n = AUTO_COMPILED_VEHICLES
    assert engine_for(step, (n,), ('x',)) == ('compiled', None)
    assert engine_for(step, (n - 1,), ('x',)) == (
        'numpy', f'a batch of {n - 1} vehicles (< {n}) is not worth compiling')
    assert engine_for(step, (n,), True) == (
        'numpy', 'the compiled engine does not run full histories (record=True)')
    assert engine_for(late, (n,), ('x',)) == (
        'numpy', 'the compiled engine does not run sonar latency, the latency predictor')
    assert engine_for(late, (n,), ('x',), engine='numpy') == ('numpy', None)
    with pytest.raises(ValueError, match="engine = 'fast' is not allowed"):
        engine_for(step, (n,), ('x',), engine='fast')


@pytest.mark.pure
def test_a_sweep_says_which_engine_ran_it_and_why_the_slower_one(tmp_path, capsys):
    # 2 latencies x 40 seeds, --jobs 1: one chunk per latency (a field the batch cannot
    # vary), 40 runs each, both on the numpy engine for the latency; the paper's step of
    # 2 x 40 runs in one 80-run chunk: the compiled engine
    late = ['sweep', '--scenario', 'sonar_latency', '--grid', 'sonar.latency=0,0.8',
            '--seeds', '40', '--duration', '6', '--window', '2', '--jobs', '1']
    assert cli.main([*late, '--out', str(tmp_path / 'late')]) == 0
    out, err = capsys.readouterr()
    sim = json.loads((tmp_path / 'late' / 'summary.json').read_text())['engine']['simulation']
    assert sim['runs'] == {'compiled': 0, 'numpy': 80} and sim['unsupported'] == 80
    assert sim['numpy_because'] == [
        'the compiled engine does not run sonar latency, the latency predictor']
    assert ('auv-servo sweep: 80 of 80 runs need the numpy simulation engine (slower): the '
            'compiled engine does not run sonar latency, the latency predictor') in err
    assert ' on in-process (numpy engine) in ' in out
    step = ['sweep', '--scenario', 'paper_step', '--grid', 'controller.phi=0.2,0.4',
            '--seeds', '40', '--duration', '30', '--jobs', '1']
    assert cli.main([*step, '--out', str(tmp_path / 'step')]) == 0
    out, err = capsys.readouterr()
    sim = json.loads((tmp_path / 'step' / 'summary.json').read_text())['engine']['simulation']
    assert sim == {'runs': {'compiled': 80, 'numpy': 0}, 'numpy_because': None,
                   'unsupported': 0, 'unsupported_because': None}
    assert 'numpy simulation engine' not in err and ' (compiled engine) in ' in out


@pytest.mark.pure
def test_a_mixed_sweep_counts_each_engine_and_warns_only_of_what_is_not_compiled(
        tmp_path, capsys):
    # the paper's step at two latencies: latency 0 compiles (70 runs >= 64), latency 0.8 s
    # needs the numpy engine; with 40 seeds the latency-0 chunk is too small to compile
    # (numpy too, not warned about: fast anyway)
    def go(seeds, out):
        argv = ['sweep', '--scenario', 'paper_step', '--grid', 'sonar.latency=0,0.8',
                '--seeds', str(seeds), '--duration', '6', '--window', '2', '--jobs', '1',
                '--out', str(tmp_path / out)]
        assert cli.main(argv) == 0
        text, err = capsys.readouterr()
        return json.loads((tmp_path / out / 'summary.json').read_text())['engine'][
            'simulation'], text, err
    late = 'the compiled engine does not run sonar latency'
    sim, out, err = go(70, 'mixed')
    assert sim == {'runs': {'compiled': 70, 'numpy': 70}, 'numpy_because': [late],
                   'unsupported': 70, 'unsupported_because': [late]}
    assert f'auv-servo sweep: 70 of 140 runs need the numpy simulation engine (slower): {late}' \
        in err
    assert ' on in-process (compiled 70, numpy 70 runs) in ' in out
    sim, out, err = go(40, 'small')
    assert sim['runs'] == {'compiled': 0, 'numpy': 80} and sim['unsupported'] == 40
    assert sim['numpy_because'] == [
        'a batch of 40 vehicles (< 64) is not worth compiling', late]
    assert sim['unsupported_because'] == [late]
    assert f'40 of 80 runs need the numpy simulation engine (slower): {late}' in err


@pytest.mark.pure
def test_a_sweep_says_when_its_first_compiled_run_compiles_the_loop(tmp_path, capsys,
                                                                   monkeypatch):
    from auv_plant_sim.sim import cache
    from auv_plant_sim.sweep import runner
    # the cache folder's rule: no index of the loop, a note naming the folder; with one, none
    monkeypatch.setenv('AUV_SERVO_CACHE_DIR', str(tmp_path / 'cache'))
    where = cache.cache_dir()
    assert where is not None and not cache.loop_cached(where)
    assert cache.compile_note() == ('compiling the closed loop for this installation first '
                                    f'(about 20 s, once; kept in {where})')
    (where / 'sim_0123').mkdir()
    (where / 'sim_0123' / 'compiled._run_py-195.py311.nbi').write_bytes(b'')
    assert cache.loop_cached(where) and cache.compile_note() is None
    # the sweep prints it before a compiled chunk, not before numpy-only ones
    monkeypatch.setattr(runner, 'compile_note', lambda: 'compiling the closed loop (test)')
    step = ['sweep', '--scenario', 'paper_step', '--grid', 'controller.phi=0.2,0.4',
            '--duration', '6', '--window', '2', '--jobs', '1']
    assert cli.main([*step, '--seeds', '40', '--out', str(tmp_path / 'compiled')]) == 0
    assert 'auv-servo sweep: compiling the closed loop (test)' in capsys.readouterr().err
    assert cli.main([*step, '--seeds', '4', '--out', str(tmp_path / 'numpy')]) == 0
    assert 'compiling' not in capsys.readouterr().err
