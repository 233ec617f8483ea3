"""The sonar's random draws of a compiled run, made before the run (pure numpy, no numba):
the same values, in the same order, as :class:`~auv_plant_sim.plant.sonar.SonarModel` draws
them ping by ping in the numpy engine (:mod:`auv_plant_sim.sim.compiled` reads them).
"""

from __future__ import annotations

from typing import Any, Sequence, cast

import numpy as np

__all__ = ['draw_noise']


def draw_noise(scenario: Any, shape: tuple[int, ...], seed: int | Sequence[int],
               pings: int) -> tuple[np.ndarray, ...]:
    """The sonar's random draws of every ping, drawn as
    :class:`~auv_plant_sim.plant.sonar.SonarModel` draws them: ``(noise, spike_u, spike_offset,
    dropout_u, row)``, each ``[row[b], i]`` for vehicle ``b`` (C order over ``shape``) at ping
    ``i``: the noise [m], the spike's uniform draw and offset [m], the dropout's uniform draw
    (zero width where that fault is off).

    One seed per batch row (:class:`~auv_plant_sim.plant.sonar.RowStreams`): each row's generator
    draws its values of a ping (the noise, then the faults' draws), shared by the row's
    vehicles. One seed for the batch: one
    generator draws the whole batch each ping. Uniform and Gaussian draws of one generator are
    the same values whether drawn one at a time or as a block; with spikes or random dropouts
    the uniform noise and the faults' draws interleave, each one 64-bit word, so they are one
    block of ``random`` values, a uniform ``low + (high - low) d`` as numpy's is.
    """
    p = scenario.sonar
    size = int(np.prod(shape, dtype=np.int64))
    per_row = not isinstance(seed, (int, np.integer))
    if per_row:
        gens = [np.random.default_rng(int(s)) for s in seed]   # type: ignore[union-attr]
        shape_rows, block = (len(gens), pings), None
    else:
        gens = [np.random.default_rng(int(cast(int, seed)))]
        shape_rows, block = (size, pings), (pings,) + tuple(shape)
    rows = np.repeat(np.arange(len(gens)), size // max(len(gens), 1)) if per_row else \
        np.arange(size)
    faults = (p.spike_probability > 0.0, p.dropout_probability > 0.0)
    if any(faults):
        if p.noise_model not in ('uniform', 'none'):    # a normal draw's length varies
            raise ValueError(f'noise_model {p.noise_model!r} with spikes or random dropouts is '
                             'not allowed here: only uniform or none interleave as one block')
        noisy = p.noise_model == 'uniform'
        k = int(noisy) + 2 * int(faults[0]) + int(faults[1])
        if per_row:
            d = np.stack([g.random(pings * k).reshape(pings, k) for g in gens])  # (R, P, k)
        else:
            d = gens[0].random(pings * k * size).reshape(pings, k, size).transpose(2, 0, 1)
        a = p.noise_amplitude
        noise = -a + (a - -a) * d[..., 0] if noisy else np.zeros(shape_rows)
        col = int(noisy)
        empty = np.zeros(shape_rows[:1] + (0,))
        spike_u = spike_off = drop_u = empty
        if faults[0]:
            spike_u = np.ascontiguousarray(d[..., col])
            spike_off = p.spike_min + (p.spike_max - p.spike_min) * d[..., col + 1]
            col += 2
        if faults[1]:
            drop_u = np.ascontiguousarray(d[..., col])
        return (np.ascontiguousarray(noise), spike_u, np.ascontiguousarray(spike_off), drop_u,
                rows)
    if p.noise_model == 'none':
        noise = np.zeros(shape_rows)
    else:
        a = p.noise_amplitude

        def draw(g: np.random.Generator, n: Any) -> np.ndarray:
            return g.uniform(-a, a, n) if p.noise_model == 'uniform' else g.normal(0.0, a, n)
        if per_row:
            noise = np.array([draw(g, pings) for g in gens]).reshape(shape_rows)
        else:
            noise = np.ascontiguousarray(draw(gens[0], block).reshape(pings, size).T)
    empty = np.zeros(shape_rows[:1] + (0,))
    return noise, empty, empty, empty, rows
