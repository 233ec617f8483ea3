"""The choice of engine for a simulated run: the numpy batch loop
(:mod:`auv_plant_sim.sim.numpy_loop`)
or the compiled loop (:mod:`auv_plant_sim.sim.compiled`), which give the same results."""

from __future__ import annotations

from typing import Callable, Collection, Sequence

import numpy as np

from auv_plant_sim.scenario.model import Scenario
from auv_plant_sim.sim import numpy_loop, support
from auv_plant_sim.sim.result import SimulationResult

#: Engines of :func:`simulate`.
ENGINES = ('auto', 'numpy', 'compiled')
#: Vehicles from which ``engine='auto'`` compiles a batch (a smaller one is not worth the
#: compilation, a few seconds once per process without numba's disk cache).
AUTO_COMPILED_VEHICLES = 64


def simulate(scenario: Scenario, batch_shape: tuple[int, ...] = (), *,
             record: bool | Collection[str] = True,
             seed: int | Sequence[int] | None = None,
             progress: Callable[[float], None] | None = None,
             engine: str = 'auto') -> SimulationResult:
    """Run ``scenario`` for ``duration_s`` on a batch of identical vehicles.

    Parameters
    ----------
    scenario : Scenario
        What to run.
    batch_shape : tuple of int
        Independent copies (different noise draws from one seeded generator).
    record : bool or collection of str
        Keep full time histories; False keeps only the final sample. A collection of names
        keeps only those histories (the others hold the final sample, one row), each at its
        update rate: sonar-rate variables (:data:`SONAR_RATE`) one row per sonar period,
        control-rate ones (:data:`CONTROL_RATE`) one per control period, held in between;
        :meth:`SimulationResult.history` expands them exactly (a sweep's compact memory).
    seed : int or sequence of int, optional
        Overrides ``scenario.seed`` (one per batch row:
        :class:`~auv_plant_sim.plant.sonar.SonarModel`).
    progress : callable, optional
        Called with the fraction of the steps done (0 to 1, :data:`PROGRESS_CALLS` times per
        run); it does not change the results.
    engine : {'auto', 'numpy', 'compiled'}
        ``numpy`` steps the batch with the cores' array code; ``compiled`` runs each vehicle
        through the cores' scalar rules compiled with numba (:mod:`auv_plant_sim.sim.compiled`: the
        same results, several times faster; not for every scenario, see
        :func:`auv_plant_sim.sim.support.unsupported`); ``auto`` compiles batches of at least
        :data:`AUTO_COMPILED_VEHICLES` vehicles that it can run.
    """
    if engine_for(scenario, batch_shape, record, engine)[0] == 'compiled':
        from auv_plant_sim.sim import compiled   # imports numba: only when it is used
        return compiled.simulate(scenario, batch_shape, record=record, seed=seed,
                                 progress=progress)
    return numpy_loop.simulate(scenario, batch_shape, record=record, seed=seed, progress=progress)


def engine_for(scenario: Scenario, batch_shape: tuple[int, ...] = (),
               record: bool | Collection[str] = True, engine: str = 'auto'
               ) -> tuple[str, str | None]:
    """The engine :func:`simulate` runs with these arguments, ``'compiled'`` or ``'numpy'``,
    and for ``'numpy'`` under ``engine='auto'`` why (a few words: what the compiled engine
    does not run, :func:`~auv_plant_sim.sim.support.unsupported`, or a batch too small to be
    worth compiling); None otherwise. Light: no numba import."""
    if engine not in ENGINES:
        raise ValueError(f'engine = {engine!r} is not allowed: one of ' + ', '.join(ENGINES))
    if engine != 'auto':
        return engine, None
    why = support.unsupported(scenario, record)
    if why is not None:
        return 'numpy', f'the compiled engine does not run {why}'
    vehicles = int(np.prod(batch_shape, dtype=np.int64))
    if vehicles < AUTO_COMPILED_VEHICLES:
        return 'numpy', (f'a batch of {vehicles} vehicles (< {AUTO_COMPILED_VEHICLES}) is not '
                         'worth compiling')
    return 'compiled', None
