"""The sweep's tables: the per-run columns (the sweep's names of the run-metrics schema), a
chunk's Arrow table, the per-point aggregates, and atomic Parquet writes."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from auv_plant_sim.metrics.schema import reported
from auv_plant_sim.sweep.verdict import UNDETERMINED, UNSTABLE, VERDICT_NAMES

__all__ = ['VERDICT_METRICS', 'FLOAT_METRICS', 'BOOL_METRICS', 'arrow_table', 'write_atomic',
           'points_table']

#: Per-run columns of the stability verdict (:mod:`auv_plant_sim.sweep.verdict`) that the
#: points table does not average: the verdict's name and what would decide an undetermined run.
VERDICT_METRICS = ('verdict', 'period_s', 'suggest_duration_s', 'suggest_window_s')
#: Per-run metric columns the points table averages (``<name>_mean``, ``<name>_sd``) and those
#: it counts (``fraction_<name>``): the sweep's names of the run-metrics schema
#: (:mod:`auv_plant_sim.metrics.schema`).
FLOAT_METRICS = tuple(n for n in reported('sweep', 'float') if n not in VERDICT_METRICS)
BOOL_METRICS = reported('sweep', 'bool')


def arrow_table(cols: dict[str, list[Any]], names: Sequence[str]) -> Any:
    """A chunk's run columns as an Arrow table (ids int64, verdicts bool / string, metrics
    float64)."""
    import pyarrow as pa
    arrays = {}
    for key, values in cols.items():
        if key in ('run_id', 'point_id', 'seed', 'n_seeds'):
            arrays[key] = pa.array(values, type=pa.int64())
        elif key in BOOL_METRICS:
            arrays[key] = pa.array(values, type=pa.bool_())
        elif key == 'verdict' or (key in names and values and isinstance(values[0], str)):
            arrays[key] = pa.array(values, type=pa.string())
        else:
            arrays[key] = pa.array(np.asarray(values, dtype=float), type=pa.float64())
    return pa.table(arrays)


def write_atomic(table: Any, path: Path) -> None:
    """Write ``table`` to the Parquet file ``path`` atomically (a temporary file, fsync, rename)."""
    import pyarrow.parquet as pq
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    pq.write_table(table, tmp)
    with open(tmp, 'rb') as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def points_table(runs: Any, names: Sequence[str]) -> Any:
    """Per-point aggregates of the runs table: mean and sd (ddof=1) of each metric over seeds,
    settling time over the runs that settle, fractions settled and stable."""
    import pyarrow as pa
    point_ids = np.asarray(runs.column('point_id').to_numpy())
    order = np.unique(point_ids)
    first = {int(p): int(np.flatnonzero(point_ids == p)[0]) for p in order}
    cols: dict[str, Any] = {'point_id': pa.array(order, type=pa.int64())}
    for name in names:
        col = runs.column(name).to_pylist()
        cols[name] = pa.array([col[first[int(p)]] for p in order],
                              type=runs.schema.field(name).type)
    groups = [np.flatnonzero(point_ids == p) for p in order]
    cols['n_seeds'] = pa.array([len(g) for g in groups], type=pa.int64())
    for metric in FLOAT_METRICS:
        v = runs.column(metric).to_numpy()
        means, sds = [], []
        for g in groups:
            vals = v[g]
            vals = vals[np.isfinite(vals)] if metric == 'settling_time_s' else vals
            means.append(float(np.mean(vals)) if vals.size else math.nan)
            sds.append(float(np.std(vals, ddof=1)) if vals.size > 1 else math.nan)
        cols[f'{metric}_mean'] = pa.array(means, type=pa.float64())
        cols[f'{metric}_sd'] = pa.array(sds, type=pa.float64())
    for metric in BOOL_METRICS:
        v = runs.column(metric).to_numpy(zero_copy_only=False).astype(float)
        cols[f'fraction_{metric}'] = pa.array([float(np.mean(v[g])) for g in groups],
                                              type=pa.float64())
    verdicts = np.asarray(runs.column('verdict').to_pylist())
    for code in (UNSTABLE, UNDETERMINED):
        name = VERDICT_NAMES[code]
        cols[f'fraction_{name}'] = pa.array([float(np.mean(verdicts[g] == name))
                                             for g in groups], type=pa.float64())
    return pa.table(cols)
