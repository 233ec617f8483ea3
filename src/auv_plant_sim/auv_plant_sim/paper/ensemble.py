"""Seed ensembles of the paper's cases for the claims of :mod:`auv_plant_sim.paper.claims`.

Pure (no rclpy). Every case of :data:`~auv_plant_sim.paper.cases.PAPER_CASES` (and the wind-up
case) runs for ``window_s`` seconds with seeds ``SEED .. SEED + seeds - 1`` (noise-free cases
are deterministic and run once). The runs of one sonar/estimator/rate configuration go in one
vectorised batch ``(seeds, points)`` of ``sim.engine.simulate`` (the sweep engine's layout:
each seed row its own sonar generator, each point column its own plant / controller values),
and each run is judged by the sweep's :func:`~auv_plant_sim.sweep.chunk.run_metrics` (stability
verdict over three late windows, the step metrics over the late window
:data:`~auv_plant_sim.metrics.schema.LATE_WINDOW_S`), in the paper's units
(:func:`~auv_plant_sim.paper.cases.to_paper_units`).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from auv_plant_sim.metrics.schema import LATE_WINDOW_S, schema_metrics
from auv_plant_sim.paper.cases import FT, NO_CLAMP_M_S, to_paper_units
from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim.engine import simulate
from auv_plant_sim.scenario.overrides import apply_overrides
# seeds per noisy case and window [s]: shown by auv-servo reproduce --help
from auv_plant_sim.paper.args import ENSEMBLE_SEEDS, ENSEMBLE_WINDOW_S
from auv_plant_sim.sweep.chunk import METRIC_HISTORIES, run_metrics
from auv_plant_sim.sim import support

__all__ = ['FT', 'ENSEMBLE_SEEDS', 'ENSEMBLE_WINDOW_S', 'LATE_WINDOW_S', 'NO_CLAMP_M_S',
           'BATCH_BYTES', 'POINT_FIELDS', 'Ens', 'is_noisy', 'run_seed_metrics', 'run_ensemble']

#: Memory budget of one batch's time histories [bytes].
BATCH_BYTES = 400 * 2 ** 20
#: Fields that may differ between the points of one batch (plant and controller columns).
POINT_FIELDS = ('plant.tau', 'controller.lambda1', 'controller.lambda2', 'controller.eta',
                'controller.phi', 'controller.z_limit', 'controller.alpha_hat',
                'controller.current_hat')
#: An ensemble's metrics: ``{case: {metric: array over seeds}}`` (:func:`run_ensemble`).
Ens = Mapping[str, Mapping[str, np.ndarray]]


def is_noisy(sc: Scenario) -> bool:
    """True when a case's runs differ by seed (sonar noise or faults feed an estimator)."""
    s = sc.sonar
    return sc.estimator is not None and (s.noise_model != 'none' or s.spike_probability > 0
                                         or s.dropout_probability > 0
                                         or s.bad_value_probability > 0)


def _point(sc: Scenario) -> tuple[float, ...]:
    return tuple(float(getattr(getattr(sc, n.split('.')[0]), n.split('.')[1]))
                 for n in POINT_FIELDS)


def _group_key(sc: Scenario) -> str:
    # Everything but the point fields: scenarios equal here share one batch.
    c = sc.controller
    return repr((sc.plant.replace(tau=0.0), sc.sonar, sc.estimator, sc.duration_s,
                 sc.plant_rate_hz, sc.sonar_rate_hz, sc.control_rate_hz, sc.truth_rate_hz,
                 sc.setpoint_m, sc.initial_position_m, sc.coast_timeout_s,
                 sc.estimate_timeout_s, sc.events, c.boundary_layer, c.beta_hat,
                 c.max_propeller_speed, c.setpoint_rate_limit, is_noisy(sc)))


#: The histories a batch keeps: the metrics' (the sliding surface's final value comes with them).
RECORD = METRIC_HISTORIES


def _engine(sc: Scenario) -> str:
    """The compiled loop for a batch it runs (the same results as the numpy path, bit for bit,
    at any batch size), else the numpy path."""
    return 'compiled' if support.unsupported(sc, RECORD) is None else 'numpy'


def batch_seed_metrics(t: np.ndarray, x: np.ndarray, n: np.ndarray, x_est: np.ndarray,
                       sigma_end: np.ndarray, sc: Scenario,
                       window_s: float) -> list[dict[str, float]]:
    """:func:`run_seed_metrics` of a batch of runs of ``sc`` (histories ``(runs, T)``, each
    at every plant tick; ``sigma_end`` of shape ``(runs,)``), one dict per run, equal bit for
    bit to the runs one at a time (:func:`~auv_plant_sim.sweep.chunk.run_metrics` on a
    batch)."""
    initial = sc.initial_position_m - sc.sonar.target_position
    v = run_metrics(t, x, n, x_est, sc.setpoint_m, initial, window_s, sc.control_div,
                    1.0 / sc.control_rate_hz, sc.estimator is not None,
                    noise_std=sc.position_noise_std, setpoints=sc.setpoint_history,
                    late_window_s=LATE_WINDOW_S)
    out = []
    for j in range(np.shape(x)[0]):
        one = {k: (val[j] if np.ndim(val) else val) for k, val in v.items()}
        m = schema_metrics('ensemble', one, stable=float(one['stable']),
                           verdict=float(one['verdict']), sigma_end_m_s=float(sigma_end[j]))
        out.append(to_paper_units(m))
    return out


def run_seed_metrics(t: np.ndarray, x: np.ndarray, n: np.ndarray, x_est: np.ndarray,
                     sigma_end: float, sc: Scenario, window_s: float) -> dict[str, float]:
    """Per-run metrics of the ensemble: the sweep's (:func:`~auv_plant_sim.sweep.chunk.
    run_metrics`, SI, ``settling_time_s`` NaN if never) by the ensemble names of the
    run-metrics schema, in the paper's units (ft, rpm; ``stable`` and ``verdict`` as floats).

    ``window_s`` is the verdict window of :func:`~auv_plant_sim.sweep.chunk.run_metrics` [s];
    ``sigma_end`` the sliding surface at the end [m/s].
    """
    initial = sc.initial_position_m - sc.sonar.target_position
    control_div = sc.control_div
    v = run_metrics(t, x, n, x_est, sc.setpoint_m, initial, window_s, control_div,
                    1.0 / sc.control_rate_hz, sc.estimator is not None,
                    noise_std=sc.position_noise_std, setpoints=sc.setpoint_history,
                    late_window_s=LATE_WINDOW_S)
    m = schema_metrics('ensemble', v, stable=float(v['stable']), verdict=float(v['verdict']),
                       sigma_end_m_s=sigma_end)
    return to_paper_units(m)


def run_ensemble(cases: Mapping[str, Scenario], seeds: Sequence[int],
                 window_s: float) -> dict[str, dict[str, np.ndarray]]:
    """Run every case for ``window_s`` s over ``seeds`` (once if noise-free).

    Returns ``{case: {metric: array over seeds}}``. Cases sharing a sonar / estimator / rate
    configuration run in one batch ``(seeds, points)``.
    """
    verdict_window = max(10.0, window_s / 15.0)
    cases = {k: sc.replace(duration_s=window_s) for k, sc in cases.items()}
    groups: dict[str, list[str]] = {}
    for name, sc in cases.items():
        groups.setdefault(_group_key(sc), []).append(name)
    out: dict[str, dict[str, list[float]]] = {}
    for names in groups.values():
        base = cases[names[0]]
        run_seeds = [int(s) for s in seeds] if is_noisy(base) else [int(seeds[0])]
        points = sorted({_point(cases[n]) for n in names})
        rows = int(round(window_s * base.plant_rate_hz)) + 1
        max_runs = max(1, BATCH_BYTES // (15 * 8 * rows))
        per_points = max(1, min(len(points), max_runs))
        for i in range(0, len(points), per_points):
            block = points[i:i + per_points]
            per_seeds = max(1, max_runs // len(block))
            values = {f: np.array([p[j] for p in block]) for j, f in enumerate(POINT_FIELDS)}
            sc = apply_overrides(base, values, where='ensemble')
            engine = _engine(sc)
            for s0 in range(0, len(run_seeds), per_seeds):
                block_seeds = run_seeds[s0:s0 + per_seeds]
                res = simulate(sc, (len(block_seeds), len(block)), seed=block_seeds,
                               record=RECORD, engine=engine)
                # (seeds, points, T) at every plant tick: each point's seeds one batch of runs
                hist = {k: np.moveaxis(res.history(k), 0, -1) for k in RECORD}
                for name in names:
                    if _point(cases[name]) not in block:
                        continue
                    p = block.index(_point(cases[name]))
                    acc = out.setdefault(name, {})
                    runs = [np.ascontiguousarray(hist[k][:, p]) for k in RECORD]
                    for m in batch_seed_metrics(res.t, *runs, res.sigma[-1, :, p],
                                                cases[name], verdict_window):
                        for key, value in m.items():
                            acc.setdefault(key, []).append(value)
    return {name: {k: np.asarray(v, dtype=float) for k, v in out[name].items()}
            for name in cases}
