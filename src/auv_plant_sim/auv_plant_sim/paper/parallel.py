"""The independent runs of ``auv-servo reproduce`` on local processes (``--jobs``).

Pure (no rclpy). A :class:`TaskPool` runs functions of picklable arguments: with one job each
one in this process when its result is asked for (the order of a plain loop), else on a
process pool forked from the sweep's warm fork server
(:func:`~auv_plant_sim.sweep.engines.pool_context`: no state of this process is inherited).
Every result is a function of its task's arguments alone and the callers assemble them in a
fixed order, so ``summary.json`` is the same whatever the number of jobs.
"""

from __future__ import annotations

import functools
import sys
import time
from typing import Any, Callable, Generic, TypeVar, cast

from auv_msgs_util.errors import UserError

__all__ = ['Task', 'TaskPool', 'resolve_jobs']

R = TypeVar('R')


def resolve_jobs(jobs: int | None) -> int:
    """The processes of ``--jobs`` (None or 0: one per usable core; 1: this process only);
    a value that is not an integer >= 0 raises :class:`~auv_msgs_util.errors.UserError`."""
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 0):
        raise UserError(f'--jobs = {jobs} is not allowed: must be an integer >= 0 '
                        '(0: one per core)')
    if jobs:
        return jobs
    from auv_plant_sim.sweep.runner import usable_cores
    return usable_cores()


def _timed(fn: Callable[..., Any], args: tuple[Any, ...],
           kwargs: dict[str, Any]) -> tuple[Any, float]:
    # in a pool process: the result and the CPU time it took [s]
    cpu = time.process_time()
    out = fn(*args, **kwargs)
    return out, time.process_time() - cpu


class Task(Generic[R]):
    """A submitted task: :meth:`result` waits for (or, with one job, computes) its value."""

    def __init__(self, pool: 'TaskPool', call: Callable[[], R] | None, future: Any) -> None:
        self._pool, self._call, self._future = pool, call, future
        self._done = False
        self._value: Any = None

    def result(self) -> R:
        """The task's value (computed once)."""
        if not self._done:
            if self._call is not None:
                self._value = self._call()
            else:
                self._value, cpu = self._future.result()
                self._pool.worker_cpu_s += cpu
            self._done, self._call, self._future = True, None, None
        return cast(R, self._value)


class TaskPool:
    """``jobs`` processes for :meth:`submit`'s tasks (1: none, each task runs in this process
    when its result is asked for). ``worker_cpu_s`` is the CPU time [s] of the pool's tasks
    collected so far (0 with one job: their time is this process's)."""

    def __init__(self, jobs: int = 1) -> None:
        self.jobs = resolve_jobs(jobs)
        self.worker_cpu_s = 0.0
        self._executor: Any = None
        if self.jobs > 1:
            from concurrent.futures import ProcessPoolExecutor
            from auv_plant_sim.sweep.engines import pool_context, pool_process_start
            # its processes end with the fork server, which ends with this process
            self._executor = ProcessPoolExecutor(max_workers=self.jobs,
                                                 mp_context=pool_context(),
                                                 initializer=pool_process_start)

    def submit(self, fn: Callable[..., R], *args: Any, **kwargs: Any) -> Task[R]:
        """Queue ``fn(*args, **kwargs)`` (a module-level function, picklable arguments); pool
        processes start the tasks in the order submitted."""
        if self._executor is None:
            return Task(self, functools.partial(fn, *args, **kwargs), None)
        return Task(self, None, self._executor.submit(_timed, fn, args, kwargs))

    def close(self) -> None:
        """Cancel what has not started and wait for the processes; called while an interrupt
        propagates, the processes are ended at once
        (:func:`~auv_plant_sim.sweep.engines.end_pool`)."""
        if self._executor is not None:
            from auv_plant_sim.sweep.engines import end_pool
            end_pool(self._executor, isinstance(sys.exc_info()[1], KeyboardInterrupt))
            self._executor = None

    def __enter__(self) -> 'TaskPool':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
