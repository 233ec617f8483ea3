"""One chunk of a sweep (:mod:`auv_plant_sim.sweep.runner`): its scenario, its simulation and
its run columns, the metrics and verdicts of every run (:func:`run_metrics`, the rule of
``auv-servo sweep``, ``tune`` and ``reproduce``'s ensembles alike). Pure functions of their
arguments: what a pool process or a Dask worker runs."""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from auv_plant_sim.metrics.step import (Setpoints, estimate_errors, min_range,
                                        saturation_fraction, step_response_metrics)
from auv_plant_sim.metrics.schema import schema_metrics
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.scenario.overrides import apply_overrides, is_vector
from auv_plant_sim.sim.engine import engine_for, simulate
from auv_plant_sim.sim.result import SimulationResult
from auv_plant_sim.sim.tick import control_ticks
from auv_plant_sim.sweep.tables import BOOL_METRICS, FLOAT_METRICS, VERDICT_METRICS
from auv_plant_sim.sweep.verdict import STABLE, VERDICT_NAMES, stability_verdict


#: The histories a chunk keeps for the metrics (at their update rates, see ``simulate``).
METRIC_HISTORIES = ('x', 'n', 'x_est')


def run_metrics(t: np.ndarray, x: np.ndarray, n: np.ndarray, x_est: np.ndarray,
                setpoint: float, initial: float, window_s: float, control_div: int,
                control_period_s: float, has_estimator: bool,
                noise_std: float = 0.0,
                setpoints: Setpoints | None = None,
                late_window_s: float | None = None,
                max_propeller_speed: Any = math.inf) -> dict[str, Any]:
    """Metrics and verdicts of one run from its histories (positions in the target frame, m;
    ``n`` in rad/s), as :mod:`auv_plant_sim.sweep.runner` documents them, by the sweep's names
    of the run-metrics schema (:func:`~auv_plant_sim.metrics.schema.schema_metrics`).

    ``window_s`` [s] is the verdict's window and, unless ``late_window_s`` [s] is given, the
    late window of ``late_p2p_m`` and ``late_propeller_std_rad_s``.

    ``saturation_fraction`` [1] is the fraction of the control ticks (every ``control_div``
    plant ticks, the first one period in, none at the final sample) at which
    ``|n| >= max_propeller_speed`` [rad/s], the controller's command limit (inf, the default:
    0; :func:`~auv_plant_sim.metrics.step.saturation_fraction`). ``estimate_rmse_m`` and
    ``estimate_max_abs_error_m`` [m] compare ``x_est`` (NaN before the first estimate) with
    ``x`` where it is finite (:func:`~auv_plant_sim.metrics.step.estimate_errors`; NaN without
    an estimator), ``min_range_m`` [m] is the smallest true range ``-x``
    (:func:`~auv_plant_sim.metrics.step.min_range`).

    ``x``, ``n`` and ``x_est`` of shape ``(..., T)`` are a batch of runs: every value is then
    an array of shape ``(...)``, equal bit for bit to the runs one at a time (each reduction
    is over the contiguous time axis, as for one run); ``max_propeller_speed`` may then be one
    per run, shape ``(...)``.
    """
    batch = np.ndim(x) > 1
    if batch:
        x, n, x_est = (np.ascontiguousarray(a, dtype=float) for a in (x, n, x_est))
    # the one settling rule (of auv-servo run): per setpoint segment (``setpoints``, default
    # ``setpoint`` throughout), band floor 2 sigma of ``noise_std``
    m = step_response_metrics(t, x, setpoint, initial, setpoints=setpoints, command=n,
                              late_window=window_s if late_window_s is None else late_window_s,
                              noise_std=noise_std)
    # the one stability rule (noise_std [m]: the position sensor noise the loop closes on)
    v = stability_verdict(t, x, setpoint, initial, noise_std, window_s)
    amps: list[Any] = [v.amplitudes[..., 0], v.amplitudes[..., -1]]   # first, last window
    verdict = v.code if batch else int(v.code)
    stable = verdict == STABLE
    shape = np.shape(x)[:-1]
    # the control ticks (sim.tick.control_due): a strided view, no copy
    control = control_ticks(t.size, control_div)
    saturation = saturation_fraction(n[..., control], max_propeller_speed)
    closest = min_range(x)
    settling = m['settling_time_s']
    if has_estimator:
        rmse, worst = estimate_errors(x, x_est)
        failsafe = np.count_nonzero(n[..., control] == 0.0, axis=-1) * control_period_s
    else:
        rmse = worst = np.full(shape, math.nan) if batch else math.nan
        failsafe = np.zeros(shape) if batch else 0.0
    if batch:
        settled = ~np.isnan(settling)
    else:
        amps = [float(a) for a in amps]
        failsafe = float(failsafe)
        settled = settling is not None
        settling = math.nan if settling is None else settling
    return schema_metrics(
        'sweep', m, settling_time_s=settling, estimate_rmse_m=rmse,
        estimate_max_abs_error_m=worst, min_range_m=closest, failsafe_time_s=failsafe,
        amplitude_first_m=amps[0], amplitude_last_m=amps[-1],
        decay_ratio=v.decay_ratio if batch else float(v.decay_ratio),
        saturation_fraction=saturation, settled=settled, stable=stable, verdict=verdict,
        period_s=v.period_s if batch else float(v.period_s),
        suggest_duration_s=v.suggest_duration_s if batch else float(v.suggest_duration_s),
        suggest_window_s=v.suggest_window_s if batch else float(v.suggest_window_s))


def _expand_held(h: np.ndarray, every: int, size: int) -> np.ndarray:
    """Rows ``h`` (runs, R) kept every ``every`` ticks as (runs, ``size``): sample ``k`` holds
    ``h[:, k // every]`` (``np.repeat`` along time, cut to ``size``, and contiguous)."""
    out = np.empty((h.shape[0], size))
    m = (size - 1) // every
    out[:, :m * every].reshape(h.shape[0], m, every)[...] = h[:, :m, None]
    out[:, m * every:] = h[:, m:m + 1]
    return out


#: Runs whose metrics are computed together (bounds the metrics' temporary memory).
METRICS_BLOCK_RUNS = 64


def run_chunk(base: Scenario, names: Sequence[str], rows: Sequence[tuple[Any, ...]],
              point_ids: Sequence[int], seeds: Sequence[int], seed_indices: Sequence[int],
              n_seeds: int, window_s: float, report: Callable[[float], None] | None = None
              ) -> dict[str, list[Any]]:
    """Simulate one chunk (batch ``(len(seeds), len(point_ids))``) and return its run columns.

    Pure function of its arguments (what a Dask worker runs); ``report(fraction)``, if given,
    is called as the simulation advances (``simulate``'s ``progress``). The simulation keeps
    only the histories the metrics need, each at its update rate
    (:func:`~auv_plant_sim.sweep.plan.history_bytes_per_run`). On the compiled engine the
    chunk runs in slices of its seed rows (:func:`seed_slices`), each simulated and its
    metrics computed before the next, so their histories reuse the same memory; a run's
    numbers do not depend on the slice (each seed row has its own generator).
    """
    sc = chunk_scenario(base, names, rows)
    engine, _ = engine_for(sc, (len(seeds), len(rows)), METRIC_HISTORIES)
    parts = []
    for s in seed_slices(len(seeds), len(rows), engine):
        part = report if report is None or s.stop - s.start == len(seeds) else _scaled(
            report, s.start / len(seeds), (s.stop - s.start) / len(seeds))
        res = simulate(sc, (s.stop - s.start, len(rows)), seed=[int(v) for v in seeds[s]],
                       record=METRIC_HISTORIES, progress=part, engine=engine)
        parts.append(chunk_metrics(res, window_s))
    per_run = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return metric_columns(per_run, names, rows, point_ids, seeds, seed_indices, n_seeds)


#: Runs a compiled chunk simulates at once (:func:`seed_slices`): their histories, about
#: 64 KiB a run for 60 s at the shipped rates, stay on the heap that the next slice reuses
#: (``sweep.memory.batch_malloc``) instead of a chunk's whole, first touched page by page.
SIM_SLICE_RUNS = 512


def seed_slices(n_seeds: int, n_points: int, engine: str) -> list[slice]:
    """The slices of a chunk's seed rows that :func:`run_chunk` simulates in turn: whole seed
    rows of at most :data:`SIM_SLICE_RUNS` runs (one row at least) on the compiled engine;
    the whole chunk on the numpy engine (its batch is its speed, and its RK4 sub-step count
    is the batch's)."""
    per = n_seeds if engine != 'compiled' else max(1, SIM_SLICE_RUNS // max(1, n_points))
    return [slice(s, min(s + per, n_seeds)) for s in range(0, n_seeds, per)]


def _scaled(report: Callable[[float], None], start: float, span: float
            ) -> Callable[[float], None]:
    # a slice's progress as the chunk's
    return lambda f: report(start + f * span)


def simulate_chunk(base: Scenario, names: Sequence[str], rows: Sequence[tuple[Any, ...]],
                   seeds: Sequence[int], report: Callable[[float], None] | None = None
                   ) -> SimulationResult:
    """The chunk of :func:`run_chunk` simulated as one batch (``(len(seeds), len(rows))``, the
    :data:`METRIC_HISTORIES` at their update rates)."""
    sc = chunk_scenario(base, names, rows)
    return simulate(sc, (len(seeds), len(rows)), seed=[int(s) for s in seeds],
                    record=METRIC_HISTORIES, progress=report)


def chunk_scenario(base: Scenario, names: Sequence[str],
                   rows: Sequence[tuple[Any, ...]]) -> Scenario:
    """The scenario a chunk of the points ``rows`` simulates: ``base`` with the swept fields,
    a vector field one value per point (the batch's second axis), any other the first row's
    (the rows of a chunk share it: :func:`~auv_plant_sim.sweep.plan.point_groups`)."""
    overrides: dict[str, Any] = {}
    for i, name in enumerate(names):
        values = [row[i] for row in rows]
        overrides[name] = (np.array(values, dtype=float) if is_vector(name, values[0])
                           else values[0])
    return apply_overrides(base, overrides, where='--grid')


def chunk_columns(res: SimulationResult, names: Sequence[str],
                  rows: Sequence[tuple[Any, ...]], point_ids: Sequence[int],
                  seeds: Sequence[int], seed_indices: Sequence[int], n_seeds: int,
                  window_s: float) -> dict[str, list[Any]]:
    """The run columns of :func:`run_chunk` from its simulation as one batch
    (:func:`simulate_chunk`)."""
    return metric_columns(chunk_metrics(res, window_s), names, rows, point_ids, seeds,
                          seed_indices, n_seeds)


def chunk_metrics(res: SimulationResult, window_s: float) -> dict[str, np.ndarray]:
    """Every metric of the runs of ``res`` (a chunk's simulation, batch ``(seeds, points)``),
    each an array of that shape (:func:`run_metrics` on blocks of at most
    :data:`METRICS_BLOCK_RUNS` runs)."""
    sc = res.scenario
    shape = res.x.shape[1:]
    control_div = sc.control_div
    initial = sc.initial_position_m - sc.sonar.target_position
    setpoint = float(res.setpoint[-1].flat[0])   # scenario-wide: np.full over the batch
    noise_std = sc.position_noise_std    # the verdict's noise floor (0 on perfect state)
    n_s, n_p = shape
    # the histories in vehicle order, (seeds, points, T) (the compiled engine's memory: views,
    # no copy); blocks of at most METRICS_BLOCK_RUNS runs that are contiguous rows there:
    # several seed rows with all their points, or one seed row's points in slices. Every
    # metric reduces over each run's contiguous time axis, so a run's values do not depend
    # on its block; they are put back in (point, seed) order at the end.
    if n_p <= METRICS_BLOCK_RUNS:
        per_seed = max(1, METRICS_BLOCK_RUNS // n_p)
        blocks = [(slice(j0, min(j0 + per_seed, n_s)), slice(0, n_p))
                  for j0 in range(0, n_s, per_seed)]
    else:
        blocks = [(slice(j, j + 1), slice(p0, min(p0 + METRICS_BLOCK_RUNS, n_p)))
                  for j in range(n_s) for p0 in range(0, n_p, METRICS_BLOCK_RUNS)]
    t_size = res.t.size
    # the controller's command limit per run (a swept controller field is one per point)
    limit = np.broadcast_to(np.asarray(sc.controller.max_propeller_speed, dtype=float), shape)
    vehicle = {name: np.moveaxis(getattr(res, name), 0, -1) for name in METRIC_HISTORIES}
    held = {name: d for name in METRIC_HISTORIES if (d := res.every.get(name, 1)) != 1}
    per_run: dict[str, np.ndarray] = {}
    for js, ps in blocks:

        def runs(name: str) -> np.ndarray:
            # (runs, T), runs in (seed, point) order; a history kept at its update rate
            # expanded to every plant tick (the value held in between)
            h = vehicle[name][js, ps].reshape(-1, vehicle[name].shape[-1])
            return h if name not in held else _expand_held(h, held[name], t_size)

        m = run_metrics(res.t, runs('x'), runs('n'), runs('x_est'), setpoint, initial,
                        window_s, control_div, 1.0 / sc.control_rate_hz,
                        sc.estimator is not None, noise_std=noise_std,
                        setpoints=sc.setpoint_history,
                        max_propeller_speed=limit[js, ps].reshape(-1))
        for key, value in m.items():
            if key not in per_run:
                per_run[key] = np.empty(shape, dtype=np.asarray(value).dtype)
            per_run[key][js, ps] = np.asarray(value).reshape(js.stop - js.start,
                                                            ps.stop - ps.start)
    return per_run


def metric_columns(per_run: dict[str, np.ndarray], names: Sequence[str],
                   rows: Sequence[tuple[Any, ...]], point_ids: Sequence[int],
                   seeds: Sequence[int], seed_indices: Sequence[int], n_seeds: int
                   ) -> dict[str, list[Any]]:
    """A chunk's run columns from its metrics (:func:`chunk_metrics`, ``(seeds, points)``),
    runs in (point, seed) order."""
    n_s, n_p = len(seeds), len(point_ids)
    size = n_s * n_p
    # (point, seed) order: point p's seeds in turn
    point_of = np.repeat(np.asarray(point_ids, dtype=np.int64), n_s)
    seed_index = np.tile(np.asarray(seed_indices, dtype=np.int64), n_p)
    cols: dict[str, list[Any]] = {
        'run_id': (point_of * n_seeds + seed_index).tolist(), 'point_id': point_of.tolist(),
        'seed': np.tile(np.asarray([int(s) for s in seeds], dtype=np.int64), n_p).tolist()}
    for i, name in enumerate(names):
        cols[name] = [rows[p][i] for p in range(n_p) for _ in range(n_s)]
    for key in FLOAT_METRICS + BOOL_METRICS + VERDICT_METRICS:
        flat = per_run[key].T.reshape(size) if size else np.empty(0)
        cols[key] = ([VERDICT_NAMES[int(v)] for v in flat] if key == 'verdict'
                     else [bool(v) for v in flat] if key in BOOL_METRICS
                     else flat.tolist())
    return cols


