"""Benchmarks of the pure cores, ratios measured side by side in one run.

(a) Closed loop vectorised over a batch of scenarios versus the same scalar loop in plain
    Python, in vehicle-steps per second (one vehicle-step = one plant tick of one scenario).
    Two variants: perfect state (plant + controller) and full (plant + sonar + estimator +
    controller). The scalar run is shorter and scaled by its step count.
(c) The full closed loop: ``simulate`` on the numpy path and compiled (auv_plant_sim.sim.compiled,
    1 and 2 processes), and as ``auv-servo sweep`` runs it (1 and 2 processes), with the
    largest difference in final position from the numpy path.
(b) One RangeEstimator step (predict+update) versus filterpy's KalmanFilter predict()+update() on
    the same measurements, with the results compared.

Usage: ``.venv/bin/python benchmarks/bench_cores.py [--quick]``.
Targets: (a) >= 1e7 vehicle-steps/s and >= 100x the scalar loop; (b) <= 1/3 of filterpy;
(c) >= 5e7 vehicle-steps/s (issue 9), the same results to 1e-9 m.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np


def _best_of(fn, repeat):
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_closed_loop(quick: bool) -> list[dict]:
    from auv_plant_sim.scenario.model import Scenario
    from auv_plant_sim.sim.engine import simulate

    batch = 1000 if quick else 10_000
    duration = 6.0 if quick else 60.0
    scalar_duration = 2.0 if quick else 5.0
    rows = []
    for variant, estimator in (('perfect state', None), ('full (sonar+KF)', 'default')):
        kw = {} if estimator else {'estimator': None}
        sc = Scenario(duration_s=duration, **kw)
        sc_scalar = Scenario(duration_s=scalar_duration, **kw)
        steps = int(round(sc.duration_s * sc.plant_rate_hz))
        steps_scalar = int(round(sc_scalar.duration_s * sc_scalar.plant_rate_hz))
        t_batch = _best_of(lambda: simulate(sc, batch_shape=(batch,), record=False,
                                            engine='numpy'), 1)
        t_scalar = _best_of(lambda: simulate(sc_scalar, batch_shape=(), record=False),
                            1 if quick else 2)
        vb = batch * steps / t_batch
        vs = steps_scalar / t_scalar
        rows.append(dict(case=f'closed loop, {variant}', batch=batch, duration_s=duration,
                         batch_time_s=t_batch, batch_vehicle_steps_per_s=vb,
                         scalar_vehicle_steps_per_s=vs, ratio=vb / vs,
                         meets_1e7=vb >= 1e7, meets_100x=vb / vs >= 100.0))
    return rows


def _engine_case(quick: bool) -> tuple:
    from auv_plant_sim.scenario.model import load_scenario
    from auv_plant_sim.scenario.overrides import apply_overrides

    duration = 6.0 if quick else 60.0
    etas = (0.1524, 0.3048, 0.6096, 0.9144)
    seeds = 250 if quick else 2500                  # 4 points x seeds = 1000 / 10000 runs
    base = load_scenario('paper_step').replace(duration_s=duration)
    seed_list = [base.seed + j for j in range(seeds)]
    return base, etas, seed_list, apply_overrides(base, {'controller.eta': np.array(etas)})


def _warm(quick: bool) -> None:
    # a worker process: import and load (or compile) the compiled loop before the clock runs
    from auv_plant_sim.sim import compiled as fused
    base = _engine_case(quick)[0]
    fused.simulate(base.replace(duration_s=0.1), (2,), record=False, seed=[1, 2])


def _half(quick: bool, part: int) -> tuple:
    from auv_plant_sim.sim.engine import simulate
    _, etas, seed_list, sc = _engine_case(quick)
    half = seed_list[part * len(seed_list) // 2:(part + 1) * len(seed_list) // 2]
    t0 = time.perf_counter()
    res = simulate(sc, (len(half), len(etas)), record=False, seed=half, engine='compiled')
    return time.perf_counter() - t0, res.x[-1] - res.setpoint[-1]


def _wait(_: int) -> int:
    time.sleep(1.0)     # holds a worker, so that each of the two takes one
    return os.getpid()


def bench_engine(quick: bool) -> dict:
    """The full closed loop (sonar + estimator + controller + plant): ``simulate`` on one batch
    on the numpy path and compiled (:mod:`auv_plant_sim.sim.compiled`) in this process, compiled
    on 2
    processes (half the seeds each, started and warmed before the clock), and as
    ``auv-servo sweep`` runs it (one run per (point, seed), the metrics computed in the chunk)
    on 1 and 2 processes; the largest difference of the final position [m] from the numpy
    path over the same (point, seed) runs."""
    import multiprocessing
    import shutil
    import tempfile
    from pathlib import Path

    import pyarrow.parquet as pq

    from auv_plant_sim.sim.engine import simulate
    from auv_plant_sim.sweep.runner import SweepSpec, sweep

    base, etas, seed_list, sc = _engine_case(quick)
    seeds, duration = len(seed_list), base.duration_s
    steps = int(round(duration * base.plant_rate_hz))
    spec = SweepSpec(scenario='paper_step', grid=(('controller.eta', etas),),   # 2 chunks,
                     seeds=seeds, duration_s=duration, window_s=duration / 6,  # one per core
                     chunk_runs=len(etas) * seeds // 2)
    rows: dict[str, dict] = {}
    diffs: dict[str, float] = {}
    t0 = time.perf_counter()
    res = simulate(sc, (seeds, len(etas)), record=False, seed=seed_list, engine='numpy')
    rows['simulate, numpy path, 1 process'] = dict(wall_s=time.perf_counter() - t0, chunks=1)
    final = res.x[-1] - res.setpoint[-1]            # (seeds, points)
    _warm(quick)
    t0 = time.perf_counter()
    res = simulate(sc, (seeds, len(etas)), record=False, seed=seed_list, engine='compiled')
    name = 'simulate, compiled, 1 process'
    rows[name] = dict(wall_s=time.perf_counter() - t0, chunks=1)
    diffs[name] = float(np.max(np.abs(res.x[-1] - res.setpoint[-1] - final)))
    ctx = multiprocessing.get_context('spawn')
    with ctx.Pool(2, initializer=_warm, initargs=(quick,)) as pool:
        assert len(set(pool.map(_wait, range(2), chunksize=1))) == 2
        t0 = time.perf_counter()
        halves = pool.starmap(_half, [(quick, 0), (quick, 1)], chunksize=1)
        wall = time.perf_counter() - t0
    name = 'simulate, compiled, 2 processes'
    rows[name] = dict(wall_s=wall, chunks=2)
    diffs[name] = float(np.max(np.abs(np.concatenate([h[1] for h in halves]) - final)))
    tmp = Path(tempfile.mkdtemp(prefix='bench_cores_'))
    try:
        for jobs in (1, 2):
            s = sweep(spec, tmp / f'j{jobs}', plots=False, jobs=jobs)
            runs = pq.read_table(tmp / f'j{jobs}' / 'runs.parquet').to_pydict()
            got = np.array(runs['final_error_m']).reshape(len(etas), seeds).T
            name = f'sweep engine, {jobs} process{"es" if jobs > 1 else ""}'
            diffs[name] = float(np.max(np.abs(got - final)))
            rows[name] = dict(wall_s=s['wall_time_s'], chunks=s['chunks'])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    ref = rows['simulate, numpy path, 1 process']['wall_s']
    for name, r in rows.items():
        r['vehicle_steps_per_s'] = len(etas) * seeds * steps / r['wall_s']
        r['ratio'] = ref / r['wall_s']
        if name in diffs:
            r['max_abs_diff_m'] = diffs[name]
    best = max(r['vehicle_steps_per_s'] for n, r in rows.items() if n.startswith('simulate'))
    return dict(case='full closed loop, paper_step x 4 eta', runs=len(etas) * seeds,
                duration_s=duration, rows=rows, max_abs_diff_m=max(diffs.values()),
                meets_5e7=best >= 5e7, meets_1e_9=max(diffs.values()) <= 1e-9)


def bench_estimator(quick: bool) -> dict:
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter

    from auv_sonar_servo.range_estimator import (
        RangeEstimator, RangeEstimatorParams, transition_matrix)

    n = 2000 if quick else 20_000
    dt, q, r = 0.05, 1.0, 0.01
    t = np.arange(n) * dt
    zs = 10.0 - 0.3 * t + 0.01 * t * t / 2 + np.random.default_rng(0).normal(0, 0.1, n)
    zs = [float(z) for z in zs]
    x0 = np.array([10.0, 0.0, 0.0])
    P0 = np.eye(3)

    def run_ours():
        est = RangeEstimator(RangeEstimatorParams(process_noise=q, measurement_noise=r,
                                                  gate_threshold=math.inf,
                                                  max_variance=(math.inf,) * 3),
                             x0=x0, P0=P0)
        xs = np.empty((n, 3))
        for i, z in enumerate(zs):
            est.step(z, dt)          # predict + update, as the range_estimator node calls it
            xs[i] = est.x
        return est, xs

    def run_filterpy():
        kf = KalmanFilter(dim_x=3, dim_z=1)
        kf.F = transition_matrix(dt)
        kf.H = np.array([[1.0, 0.0, 0.0]])
        kf.Q = Q_continuous_white_noise(3, dt, q)
        kf.R = np.array([[r]])
        kf.x = x0.reshape(3, 1).copy()
        kf.P = P0.copy()
        xs = np.empty((n, 3))
        for i, z in enumerate(zs):
            kf.predict()
            kf.update(z)
            xs[i] = kf.x[:, 0]
        return kf, xs

    results = {}
    times = {'ours': math.inf, 'filterpy': math.inf}
    for _ in range(3):                          # interleaved, best of 3
        for name, fn in (('ours', run_ours), ('filterpy', run_filterpy)):
            t0 = time.perf_counter()
            results[name] = fn()
            times[name] = min(times[name], time.perf_counter() - t0)
    (est, xs_ours), (kf, xs_fp) = results['ours'], results['filterpy']
    max_dx = float(np.max(np.abs(xs_ours - xs_fp)))
    max_dP = float(np.max(np.abs(est.P - kf.P)))
    us_ours = times['ours'] / n * 1e6
    us_fp = times['filterpy'] / n * 1e6
    return dict(case='RangeEstimator predict+update vs filterpy', updates=n,
                ours_us_per_update=us_ours, filterpy_us_per_update=us_fp,
                ratio_ours_over_filterpy=us_ours / us_fp, meets_one_third=us_ours <= us_fp / 3,
                max_abs_dx=max_dx, max_abs_dP=max_dP, results_equal_1e9=max(max_dx, max_dP) < 1e-9)


def format_table(result: dict) -> str:
    lines = [f"$ {result['command']}", '',
             '| case | batch | batch veh-steps/s | scalar veh-steps/s | ratio | >=1e7 | >=100x |',
             '|---|---|---|---|---|---|---|']
    for row in result['closed_loop']:
        lines.append(f"| {row['case']} | {row['batch']} x {row['duration_s']:g} s | "
                     f"{row['batch_vehicle_steps_per_s']:.3g} | "
                     f"{row['scalar_vehicle_steps_per_s']:.3g} | {row['ratio']:.0f}x | "
                     f"{'yes' if row['meets_1e7'] else 'NO'} | "
                     f"{'yes' if row['meets_100x'] else 'NO'} |")
    g = result['engine']
    lines += ['', f"{g['case']}: {g['runs']} runs x {g['duration_s']:g} s (metrics included "
              'in the sweep engine)', '',
              '| engine | chunks | wall s | vehicle-steps/s | vs numpy path | max abs diff m |',
              '|---|---|---|---|---|---|']
    for name, r in g['rows'].items():
        diff = r.get('max_abs_diff_m')
        lines.append(f"| {name} | {r['chunks']} | {r['wall_s']:.2f} | "
                     f"{r['vehicle_steps_per_s']:.3g} | {r['ratio']:.2f}x | "
                     f"{'-' if diff is None else f'{diff:.1e}'} |")
    lines.append(f"target >= 5e7 vehicle-steps/s: {'yes' if g['meets_5e7'] else 'NO'}, "
                 f"the same results to 1e-9 m: {'yes' if g['meets_1e_9'] else 'NO'}; "
                 f'1-min load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores '
                 '(compare ratios on a loaded machine)')
    e = result['estimator']
    lines += ['', '| case | updates | ours us/update | filterpy us/update | ours/filterpy | '
              '<=1/3 | max abs diff x, P |', '|---|---|---|---|---|---|---|',
              f"| {e['case']} | {e['updates']} | {e['ours_us_per_update']:.2f} | "
              f"{e['filterpy_us_per_update']:.2f} | {e['ratio_ours_over_filterpy']:.3f} | "
              f"{'yes' if e['meets_one_third'] else 'NO'} | "
              f"{e['max_abs_dx']:.1e}, {e['max_abs_dP']:.1e} |"]
    return '\n'.join(lines)


def run(quick: bool = False) -> dict:
    """Run the core benchmarks; return a JSON-serialisable dict with a ``table`` string."""
    cmd = 'python benchmarks/bench_cores.py' + (' --quick' if quick else '')
    result = dict(name='cores', quick=quick, command=cmd,
                  closed_loop=bench_closed_loop(quick), engine=bench_engine(quick),
                  estimator=bench_estimator(quick))
    result['table'] = format_table(result)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='small sizes, for a smoke test')
    args = ap.parse_args(argv)
    print(run(quick=args.quick)['table'])
    return 0


if __name__ == '__main__':
    sys.exit(main())
