"""Where ``auv-servo sweep`` computes its chunks: local processes or a Dask
distributed cluster (a ``LocalCluster`` of worker processes on loopback, or a running
scheduler). Each engine maps a pure chunk function over ``(chunk, args)`` tasks and yields
``(chunk, result)`` as they finish; with a :class:`ChunkProgress` the function also gets a
``report(fraction)`` keyword that reaches the progress bar from whatever process runs it."""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import signal
import sys
import threading
from typing import Any, Callable, Iterable, Iterator

from auv_msgs_util.errors import UserError
from auv_plant_sim.sweep.lifetime import PARENT_ENV, exit_with_parent
from auv_plant_sim.sweep.memory import batch_malloc

#: Bound on each step of a LocalCluster's shutdown [s] (closing workers, scheduler, client).
CLOSE_TIMEOUT_S = 20.0
#: Grace a worker gets to stop when the sweep is interrupted [s] (then it is terminated): an
#: interrupted chunk is not kept anyway, and a graceful close would wait for it to end.
INTERRUPT_GRACE_S = 1.0
#: Loggers of distributed that report the expected connection losses while a cluster shuts
#: down (heartbeats and batched comms to a scheduler that has just closed).
SHUTDOWN_LOGGERS = ('distributed', 'tornado')


def _loggers(prefixes: Iterable[str]) -> list[logging.Logger]:
    # the prefix loggers and every logger below them (each may have a level of its own)
    prefixes = tuple(prefixes)
    names = set(prefixes) | {n for n in logging.root.manager.loggerDict
                             if n.startswith(tuple(p + '.' for p in prefixes))}
    return [logging.getLogger(n) for n in sorted(names)]


@contextlib.contextmanager
def quiet_shutdown(prefixes: Iterable[str] = SHUTDOWN_LOGGERS) -> Iterator[None]:
    """Raise the level of the loggers under ``prefixes`` above CRITICAL for the duration (the
    known shutdown-time noise of distributed); they get their levels back afterwards."""
    loggers = _loggers(prefixes)
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


@contextlib.contextmanager
def sigint_blocked() -> Iterator[None]:
    """Block SIGINT in this thread for the duration: the threads started meanwhile (a
    LocalCluster's event loop and the threads that start its worker processes) and those
    processes inherit the mask, so a terminal's Ctrl-C, which reaches the whole process group,
    never interrupts a worker; this process's own SIGINT is delivered when the block ends.
    Outside the main thread, or without ``pthread_sigmask``, it does nothing."""
    if not hasattr(signal, 'pthread_sigmask') or \
            threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _silence_worker_logs() -> None:
    # run on each worker process right before the cluster closes: nothing of the run is left
    for lg in _loggers(SHUTDOWN_LOGGERS):
        lg.setLevel(logging.CRITICAL + 1)


#: Share of a chunk's time its simulation takes (the rest: metrics, its Parquet file); the
#: progress reported from within the simulation counts for this share of the chunk's runs.
SIMULATION_SHARE = 0.9


class ChunkProgress:
    """Runs done for a progress bar: fractions of chunks reported while they run, the rest
    when they finish. Thread-safe (reports come from an engine's threads); ``update(runs)``
    gets positive integer increments only."""

    def __init__(self, runs: dict[int, int], update: Callable[[int], None]) -> None:
        self.runs = runs
        self.update = update
        self.done = dict.fromkeys(runs, 0)
        self.lock = threading.Lock()

    def report(self, index: int, fraction: float) -> None:
        """Chunk ``index`` has simulated ``fraction`` (0..1) of its steps."""
        self._advance(index, int(SIMULATION_SHARE * min(max(fraction, 0.0), 1.0)
                                 * self.runs[index]))

    def finish(self, index: int) -> None:
        """Chunk ``index`` is written."""
        self._advance(index, self.runs[index])

    def _advance(self, index: int, done: int) -> None:
        with self.lock:
            delta = done - self.done.get(index, done)
            if delta > 0:
                self.done[index] = done
                self.update(delta)


def task_report(progress: ChunkProgress | None, index: int) -> Callable[[float], None] | None:
    """The ``report`` of chunk ``index`` run in this process."""
    return None if progress is None else functools.partial(progress.report, index)


class DaskReport:
    """A chunk's ``report`` on a Dask worker: an event on ``topic`` the client subscribes to."""

    def __init__(self, topic: str, index: int) -> None:
        self.topic, self.index = topic, index

    def __call__(self, fraction: float) -> None:
        from dask.distributed import get_worker
        get_worker().log_event(self.topic, (self.index, fraction))


#: The queue a pool process reports to (set by the pool's initializer in each process).
_POOL_QUEUE: Any = None
#: Whether this pool process runs with :func:`batch_malloc`'s settings (set likewise).
POOL_BATCH_MALLOC = False


def pool_process_start() -> None:
    """The start of a ``--jobs`` pool process: it ends with the fork server (a killed command
    leaves nothing) and ignores SIGINT (a Ctrl-C reaches the whole process group; the command
    then ends its pool, :func:`end_pool`)."""
    exit_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def end_pool(executor: Any, interrupted: bool) -> None:
    """Shut ``executor`` (a ``ProcessPoolExecutor`` of :func:`pool_context`) down: the tasks
    not started cancelled, then the processes waited for. After an interrupt the running
    tasks' results are not wanted: the processes are killed first, and this side of the
    pool's result pipe closed, so its manager thread, had a process died while writing a
    result, reads the end of the pipe instead of waiting for the rest of it (a pool process
    that a Ctrl-C interrupted while it wrote a result used to leave the command waiting
    forever). The processes and the pipe are ``concurrent.futures``' own attributes
    (``_processes``, ``_result_queue``); without them, the shutdown alone."""
    if interrupted:
        processes = list((getattr(executor, '_processes', None) or {}).values())
        for proc in processes:
            with contextlib.suppress(Exception):
                proc.kill()
        for proc in processes:
            with contextlib.suppress(Exception):
                proc.join(CLOSE_TIMEOUT_S)
        writer = getattr(getattr(executor, '_result_queue', None), '_writer', None)
        with contextlib.suppress(Exception):
            if writer is not None:
                writer.close()
    executor.shutdown(wait=True, cancel_futures=True)


def _pool_init(queue: Any) -> None:
    global _POOL_QUEUE, POOL_BATCH_MALLOC
    pool_process_start()
    _POOL_QUEUE = queue
    POOL_BATCH_MALLOC = batch_malloc()


def pool_batch_malloc() -> bool:
    """In a ``--jobs`` pool process: whether it runs with :func:`batch_malloc`'s settings."""
    return POOL_BATCH_MALLOC


class PoolReport:
    """A chunk's ``report`` in a pool process: put on the queue the pool was started with."""

    def __init__(self, index: int) -> None:
        self.index = index

    def __call__(self, fraction: float) -> None:
        if _POOL_QUEUE is not None:
            _POOL_QUEUE.put((self.index, fraction))


#: Dask settings of the LocalCluster ``--workers N`` starts (its scheduler and workers): no
#: statistical profiler (a thread sampling the compute thread's stack every 10 ms), and the
#: event-loop health tick, system monitor and memory monitor at 1 s, 5 s and 1 s instead of 20,
#: 500 and 100 ms. Each of these wakes a thread that needs the GIL the chunk's thread holds: with
#: the defaults a worker spent 4-5 % more CPU than its chunks' wall time, with these 0.3 %
#: (``benchmarks/bench_sweep.py``, docs/sweeps.md). Workers of a ``--scheduler`` cluster keep
#: their own settings: start them with the ``DASK_DISTRIBUTED__...`` variables of these keys.
LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    'distributed.worker.profile.enabled': False,
    'distributed.admin.tick.interval': '1s',
    'distributed.admin.system-monitor.interval': '5s',
    'distributed.worker.memory.monitor-interval': '1s',
}


def worker_config(dask_worker: Any) -> dict[str, Any]:
    """The :data:`LOCAL_CLUSTER_CONFIG` keys as ``dask_worker``'s process has them (for
    ``Client.run``)."""
    import dask
    return {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG}


class DaskEngine:
    """A Dask distributed client: a LocalCluster of ``workers`` processes (with
    :data:`LOCAL_CLUSTER_CONFIG`) or ``scheduler``."""

    def __init__(self, workers: int | None, scheduler: str | None) -> None:
        from dask.distributed import Client, LocalCluster
        self.cluster: Any = None
        self.client: Any = None
        try:
            if scheduler:
                try:
                    self.client = Client(scheduler, timeout='5s')
                except (OSError, TimeoutError, ValueError) as exc:
                    reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                    raise UserError(f'--scheduler {scheduler!r}: cannot connect ({reason})'
                                    ) from None
            else:
                import dask
                # SIGINT is this process's: it closes the cluster, the workers never see it
                with sigint_blocked():
                    with dask.config.set(LOCAL_CLUSTER_CONFIG):   # the nannies pass it on
                        self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                                    processes=True, host='127.0.0.1',
                                                    dashboard_address=':0',
                                                    silence_logs=logging.ERROR)
                    self.client = Client(self.cluster)
            from auv_plant_sim.sweep.dask_worker import BatchMallocPlugin, IgnoreSigintPlugin
            self.client.register_plugin(BatchMallocPlugin())
            if self.cluster is not None:    # our own workers (and those a nanny restarts)
                self.client.register_plugin(IgnoreSigintPlugin())
        except BaseException:   # e.g. the Ctrl-C held back while the cluster started
            with quiet_shutdown(), contextlib.suppress(Exception):
                if self.client is not None:
                    self.client.close(timeout=CLOSE_TIMEOUT_S)
                if self.cluster is not None:
                    self.cluster.close(timeout=CLOSE_TIMEOUT_S)
            raise

    def batch_malloc(self) -> dict[str, bool]:
        """Per worker address: whether it runs with :func:`batch_malloc`'s settings."""
        from auv_plant_sim.sweep.dask_worker import worker_batch_malloc
        return {k: bool(v) for k, v in self.client.run(worker_batch_malloc).items()}

    @property
    def workers(self) -> int:
        """Workers the scheduler knows now."""
        return len(self.client.scheduler_info().get('workers', {}))

    @property
    def address(self) -> str:
        """The scheduler's address."""
        return str(self.client.scheduler.address)

    def map(self, fn: Callable[..., Any], tasks: list[tuple[Any, tuple[Any, ...]]],
            progress: ChunkProgress | None = None) -> Iterable[tuple[Any, Any]]:
        """``fn(*args)`` of every task on the cluster, yielded as they finish."""
        from dask.distributed import as_completed
        topic = f'auv-sweep-progress-{id(self)}'
        if progress is not None:
            self.client.subscribe_topic(topic, lambda event: progress.report(*event[1]))
        try:
            futures = {self.client.submit(fn, *args, pure=False,
                                          report=None if progress is None else
                                          DaskReport(topic, c.index)): c for c, args in tasks}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
                fut.release()
        finally:
            if progress is not None:
                with contextlib.suppress(Exception):   # the client may be closed already
                    self.client.unsubscribe_topic(topic)

    def close(self) -> None:
        """Close the client and, for a LocalCluster, the cluster (which retires its workers
        before it closes the scheduler), each step bounded by :data:`CLOSE_TIMEOUT_S`.
        distributed's loggers, here (scheduler, nannies, client) and on the workers, are
        silenced for the shutdown only: a worker slow to stop on a loaded machine logs a
        ``CommClosedError`` heartbeat traceback against the closed scheduler. Called while
        an interrupt (``KeyboardInterrupt``, :class:`~auv_msgs_util.stop_signals.Terminated`)
        propagates, the LocalCluster's workers get :data:`INTERRUPT_GRACE_S` to stop instead
        of the time their running chunks take."""
        interrupted = isinstance(sys.exc_info()[1], KeyboardInterrupt)
        if self.cluster is None:
            # a cluster we only visit: workers that join later do not get our malloc settings
            from auv_plant_sim.sweep.dask_worker import BatchMallocPlugin
            with contextlib.suppress(Exception):   # the scheduler may be gone already
                self.client.unregister_worker_plugin(BatchMallocPlugin.name)
            self.client.close(timeout=CLOSE_TIMEOUT_S)
            return
        with quiet_shutdown():
            with contextlib.suppress(Exception):   # a dead worker must not stop the shutdown
                self.client.run(_silence_worker_logs)
            if interrupted:
                with contextlib.suppress(Exception):
                    self.cluster.sync(self._stop_workers, INTERRUPT_GRACE_S)
            self.client.close(timeout=CLOSE_TIMEOUT_S)
            self.cluster.close(timeout=CLOSE_TIMEOUT_S)

    async def _stop_workers(self, grace_s: float) -> None:
        import asyncio
        await asyncio.gather(*(w.close(timeout=grace_s, reason='auv-servo sweep interrupted')
                               for w in list(self.cluster.workers.values())),
                             return_exceptions=True)


def load_compiled_loop() -> None:
    """Import numba and load the compiled closed loop in this process (from numba's disk
    cache, or compile it): one 1-vehicle, one-tick run."""
    from auv_plant_sim.scenario.model import load_scenario
    from auv_plant_sim.sim import compiled
    sc = load_scenario('paper_step')
    compiled.simulate(sc.replace(duration_s=1.0 / sc.plant_rate_hz), (1,), record=('x',),
                      seed=[0])


#: Module the fork server imports before it forks pool processes (:mod:`.warm`).
WARM_MODULE = 'auv_plant_sim.sweep.warm'


def pool_context() -> Any:
    """The multiprocessing context of :class:`PoolEngine`: ``forkserver`` where there is one
    (POSIX), its server started now with :data:`WARM_MODULE` preloaded, so it loads the
    compiled loop while this process goes on (e.g. plans the sweep); else ``spawn``. Either
    way no state of this process is inherited: a pool process starts from a fresh interpreter
    (the fork server's) and its results are functions of its tasks' arguments."""
    import multiprocessing
    if 'forkserver' not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context('spawn')
    ctx = multiprocessing.get_context('forkserver')
    ctx.set_forkserver_preload([WARM_MODULE])
    from multiprocessing import forkserver
    # the server ends with this process (lifetime.exit_with_parent), when the thread that
    # starts it lives as long: the main thread. It starts with SIGINT blocked: a Ctrl-C
    # reaches the whole process group, and the server, still importing, would print a
    # KeyboardInterrupt traceback (warm unblocks it once loaded). Blocked, not ignored: a
    # Ctrl-C meanwhile reaches this process when its mask is restored.
    main = threading.current_thread() is threading.main_thread()
    mask = None
    if main:
        os.environ[PARENT_ENV] = str(os.getpid())
        # (multiprocessing's resource tracker first: starting it unblocks SIGINT)
        from multiprocessing import resource_tracker
        resource_tracker.ensure_running()
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        forkserver.ensure_running()
    finally:
        os.environ.pop(PARENT_ENV, None)
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    return ctx


class PoolEngine:
    """The in-process engine on ``jobs`` local processes (:func:`pool_context`: forked from a
    fresh server process that has loaded the compiled loop, or ``spawn``; no state of this
    process is inherited, a chunk's result is a function of its arguments alone, whatever
    process runs it)."""

    def __init__(self, jobs: int) -> None:
        from concurrent.futures import ProcessPoolExecutor
        ctx = pool_context()
        self.queue = ctx.Queue()
        self.executor = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx,
                                            initializer=_pool_init, initargs=(self.queue,))
        self.reader: threading.Thread | None = None

    def map(self, fn: Callable[..., Any], tasks: list[tuple[Any, tuple[Any, ...]]],
            progress: ChunkProgress | None = None) -> Iterable[tuple[Any, Any]]:
        """``fn(*args)`` of every task on the pool, yielded as they finish."""
        from concurrent.futures import as_completed
        if progress is not None:
            self.reader = threading.Thread(target=self._read, args=(progress,), daemon=True,
                                           name='sweep-progress')
            self.reader.start()
        futures = {self.executor.submit(fn, *args, report=None if progress is None else
                                        PoolReport(c.index)): c for c, args in tasks}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()

    def _read(self, progress: ChunkProgress) -> None:
        while (item := self.queue.get()) is not None:
            progress.report(*item)

    def close(self) -> None:
        """Cancel what has not started, wait for the processes and the progress reader; called
        while an interrupt propagates, the processes are ended at once (:func:`end_pool`)."""
        end_pool(self.executor, isinstance(sys.exc_info()[1], KeyboardInterrupt))
        self.queue.put(None)
        if self.reader is not None:
            self.reader.join(timeout=CLOSE_TIMEOUT_S)
        self.queue.close()
        self.queue.join_thread()
