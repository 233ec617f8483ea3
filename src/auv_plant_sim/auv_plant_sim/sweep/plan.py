"""The chunk plan of ``auv-servo sweep``: which runs each vectorised chunk computes.

A chunk is a block of points (of one *group*: points whose non-batched fields are equal) times
a block of seeds. Every run's numbers are independent of the chunk it lands in (see
:mod:`auv_plant_sim.sweep.runner`), so the plan only sets memory and load balance. The plan is a
function of the sweep and of the ``parallel`` count it was balanced for; a sweep stores that
count (``plan.json``) so a resume plans the same chunks whatever its engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.scenario.overrides import is_vector

#: Memory budget of one chunk's time histories [bytes] (sets the default chunk size): about
#: 8,000 runs of 60 s at 67 kB each (numpy's per-call overhead makes a batch of 1,250 about
#: 3.7x slower per vehicle-step than one of 10,000).
CHUNK_BYTES = 512 * 2 ** 20
#: Default chunks hold at least this many runs (numpy's per-call overhead is amortised over
#: the batch) ...
MIN_CHUNK_RUNS = 4096
#: ... and a sweep is cut in at least this many chunks when they stay that large (balances
#: the load over worker processes when their number is not known).
TARGET_CHUNKS = 8
#: A balanced plan takes more chunks than the fewest that balance the count only when that
#: cuts the busiest worker's runs by more than this fraction.
MAKESPAN_TOLERANCE = 0.05
#: Extra multiples of the parallel count a balanced plan tries beyond the fewest.
EXTRA_MULTIPLES = 4


@dataclass(frozen=True)
class Chunk:
    """A block of runs computed in one vectorised simulation."""

    index: int
    points: tuple[int, ...]
    seed_indices: tuple[int, ...]

    @property
    def runs(self) -> int:
        """Number of runs in the chunk."""
        return len(self.points) * len(self.seed_indices)


def history_bytes_per_run(scenario: Scenario) -> int:
    """Bytes of the histories one run of a chunk keeps: the position at every plant tick, the
    propeller command per control period and the estimate per sonar period (float64)."""
    steps = int(round(scenario.duration_s * scenario.plant_rate_hz))
    sonar_div, control_div = scenario.sonar_div, scenario.control_div
    return 8 * (steps + 1 + steps // sonar_div + 1 + steps // control_div + 1)


def memory_chunk_runs(scenario: Scenario) -> int:
    """The most runs whose histories fit :data:`CHUNK_BYTES`."""
    return max(1, CHUNK_BYTES // history_bytes_per_run(scenario))


def default_chunk_runs(scenario: Scenario, total_runs: int | None = None) -> int:
    """Runs per chunk: what fits :data:`CHUNK_BYTES` of histories, and, for ``total_runs``,
    no more than ``total_runs / TARGET_CHUNKS`` unless that is below :data:`MIN_CHUNK_RUNS`
    (a function of the sweep alone, so the plan is the same for every engine and on resume)."""
    cap = memory_chunk_runs(scenario)
    if total_runs is None:
        return cap
    return min(cap, max(MIN_CHUNK_RUNS, -(-total_runs // TARGET_CHUNKS)))


def point_groups(fields: Sequence[str], rows: Sequence[tuple[Any, ...]]) -> list[list[int]]:
    """Point indices grouped by their non-batched field values (first-seen order)."""
    vector = [is_vector(n, rows[0][i]) for i, n in enumerate(fields)]
    groups: dict[tuple[Any, ...], list[int]] = {}
    for p, row in enumerate(rows):
        groups.setdefault(tuple(v for v, vec in zip(row, vector) if not vec), []).append(p)
    return list(groups.values())


def _fixed_plan(groups: list[list[int]], seeds: int, max_runs: int) -> list[Chunk]:
    # full blocks of ``max_runs // seeds_per`` points x ``seeds_per`` seeds, the rest last
    seeds_per = min(seeds, max_runs)
    points_per = max(1, max_runs // seeds_per)
    seed_blocks = [tuple(range(s, min(s + seeds_per, seeds))) for s in range(0, seeds, seeds_per)]
    chunks: list[Chunk] = []
    for points in groups:
        for i in range(0, len(points), points_per):
            for block in seed_blocks:
                chunks.append(Chunk(len(chunks), tuple(points[i:i + points_per]), block))
    return chunks


def _even_blocks(items: Sequence[int], n: int) -> list[tuple[int, ...]]:
    # n consecutive blocks whose sizes differ by at most one, the larger first
    q, r = divmod(len(items), n)
    out, start = [], 0
    for b in range(n):
        size = q + (b < r)
        out.append(tuple(items[start:start + size]))
        start += size
    return out


def makespan(sizes: Sequence[int], parallel: int) -> int:
    """Runs of the busiest of ``parallel`` workers that each take the next chunk, largest
    first, when they become free (chunk time proportional to its runs)."""
    loads = [0] * parallel
    for s in sorted(sizes, reverse=True):
        loads[loads.index(min(loads))] += s
    return max(loads)


def _balanced_candidates(groups: list[list[int]], seeds: int, max_runs: int,
                         parallel: int) -> list[tuple[int, int, list[int]]]:
    # (seed blocks, point blocks per group) plans with a multiple of ``parallel`` chunks, none
    # over max_runs: a few seed-block counts from the fewest, each with the fewest point blocks
    # that make the count a multiple (extra blocks where the chunks are largest) and a few more
    sizes = [len(g) for g in groups]
    fewest_seed_blocks = -(-seeds // min(seeds, max_runs))
    out = []
    for n_seed in range(fewest_seed_blocks, min(seeds, fewest_seed_blocks + parallel) + 1):
        seeds_per = -(-seeds // n_seed)
        points_per = max_runs // seeds_per
        if points_per < 1:
            continue
        blocks = [-(-s // points_per) for s in sizes]
        step = parallel // math.gcd(parallel, n_seed)
        target = -(-sum(blocks) // step) * step
        for _ in range(EXTRA_MULTIPLES + 1):
            if target > sum(sizes):
                break
            while sum(blocks) < target:   # at most ``step`` * EXTRA_MULTIPLES + step rounds
                g = max((g for g in range(len(sizes)) if blocks[g] < sizes[g]),
                        key=lambda g: -(-sizes[g] // blocks[g]))
                blocks[g] += 1
            out.append((n_seed, target, list(blocks)))
            target += step
    return out


def plan_chunks(spec: Any, rows: Sequence[tuple[Any, ...]], max_runs: int,
                parallel: int = 1) -> list[Chunk]:
    """Deterministic chunks of at most ``max_runs`` runs of ``spec`` (a
    :class:`~auv_plant_sim.sweep.runner.SweepSpec`: ``fields`` and ``seeds``) over the points
    ``rows``.

    ``parallel <= 1``, or a sweep that fits one chunk: full blocks of points x seeds (the plan
    before the balancing). Otherwise the fewest chunks, a multiple of ``parallel``, of nearly
    equal size (points and seeds in even blocks), more only when they cut the busiest worker's
    runs (:func:`makespan`) by more than :data:`MAKESPAN_TOLERANCE`.
    """
    groups = point_groups(spec.fields, rows)
    fixed = _fixed_plan(groups, spec.seeds, max_runs)
    if parallel <= 1 or len(fixed) <= 1:
        return fixed
    seed_list = list(range(spec.seeds))
    plans = []
    for n_seed, _, blocks in _balanced_candidates(groups, spec.seeds, max_runs, parallel):
        chunks: list[Chunk] = []
        for points, n_points in zip(groups, blocks):
            for pblock in _even_blocks(points, n_points):
                for sblock in _even_blocks(seed_list, n_seed):
                    chunks.append(Chunk(len(chunks), pblock, sblock))
        plans.append((makespan([c.runs for c in chunks], parallel), len(chunks), chunks))
    if not plans:
        return fixed
    best = min(m for m, _, _ in plans)
    return min((p for p in plans if p[0] <= best * (1 + MAKESPAN_TOLERANCE)),
               key=lambda p: (p[1], p[0]))[2]
