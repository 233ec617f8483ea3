"""Imported by the ``--jobs`` pool's fork server (:class:`~auv_plant_sim.sweep.engines.
PoolEngine`): loads numba and the compiled closed loop once, so every pool process forks from
a process that has them (instead of each importing numba and loading the loop from numba's
disk cache itself, about a second per process).

The import runs one 1-vehicle, one-tick simulation of ``paper_step``. Nothing of it is kept:
a pool process's results are functions of its chunk's arguments alone. First, the server asks
to be killed when the command that started it exits (:mod:`.lifetime`).

The server's start-up is on every sweep's critical path (no chunk starts before it), so it
loads only what the loop needs:

* numba's cache load first refreshes its target context: it imports numba's support modules
  (numpy, typed containers, jitclass, ``scipy.linalg`` for a BLAS check) and installs every
  typing and lowering registry, which only a compilation uses. Here the cached loop is
  loaded with only numba's runtime (NRT) initialised (:func:`lean_cache_load`), about a third
  of the server's start-up; a compilation (a cache miss, or a pool process that compiles a
  new signature) refreshes the contexts itself, as always;
* ``coverage``, which numba imports to report compiled lines to a running coverage
  measurement, is not imported unless it is already (:func:`without_module`); neither is
  ``scipy.linalg`` while the loop loads (numba's BLAS check, for ``np.dot`` and its kin,
  which the loop does not use).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from typing import Any, Iterator

from auv_plant_sim.sweep.lifetime import PARENT_ENV, exit_with_parent

# A Ctrl-C reaches the whole process group, this server too: while it loads, ignored (the
# command reports the interrupt in one line and the server ends with it; multiprocessing
# ignores SIGINT in the server only once this import is done, and a KeyboardInterrupt here
# printed the server's traceback). The server started with SIGINT blocked (engines.
# pool_context: a Ctrl-C during the interpreter's start-up); at the end a pending one is
# discarded (ignored while pending), SIGINT unblocked and the handler restored, which the
# pool processes inherit.
_main = threading.current_thread() is threading.main_thread()   # (where signals are set)
_sigint = signal.signal(signal.SIGINT, signal.SIG_IGN) if _main else None

# in the fork server: end with the command that started it (a killed sweep leaves no server)
if (_parent := os.environ.pop(PARENT_ENV, '')).isdigit():
    exit_with_parent(int(_parent))

#: The module numba imports to check for a BLAS (``numba.np.linalg.ensure_blas``).
BLAS_CHECK_MODULE = 'scipy.linalg.cython_blas'
#: The module numba imports to report compiled lines to coverage (``numba.misc.coverage_support``).
COVERAGE_MODULE = 'coverage'
#: The numba release whose cache load :func:`lean_cache_load` follows (the one
#: ``requirements/runtime.txt`` pins); with another, the loop loads as numba loads it.
LEAN_NUMBA = '0.68.'


@contextlib.contextmanager
def without_module(name: str) -> Iterator[None]:
    """Make ``import name`` raise ImportError for the duration, unless it is imported already
    (then nothing changes); it imports as usual afterwards."""
    if name in sys.modules:
        yield
        return
    sys.modules[name] = None    # type: ignore[assignment]
    try:
        yield
    finally:
        if sys.modules.get(name, 0) is None:
            del sys.modules[name]


@contextlib.contextmanager
def lean_cache_load(dispatcher: Any) -> Iterator[None]:
    """For the duration, ``dispatcher`` (a numba dispatcher with a disk cache) loads a cached
    compilation as numba's ``Cache.load_overload`` does, but with only the NRT of the target
    context initialised instead of the whole context refreshed. Nothing changes with a numba
    other than :data:`LEAN_NUMBA` or a dispatcher without that cache."""
    import numba
    cache = getattr(dispatcher, '_cache', None)
    if not numba.__version__.startswith(LEAN_NUMBA) or not all(
            hasattr(cache, a) for a in ('_load_overload', '_guard_against_spurious_io_errors')):
        yield
        return
    from numba.core.runtime import rtsys

    def load_overload(sig: Any, target_context: Any) -> Any:
        rtsys.initialize(target_context)    # the loaded code allocates arrays
        with cache._guard_against_spurious_io_errors():
            return cache._load_overload(sig, target_context)
    cache.load_overload = load_overload
    try:
        yield
    finally:
        del cache.load_overload


#: Whether the compiled loop is loaded in this process (False where that failed: the pool's
#: processes then load it themselves, as without this module).
WARM = False

try:
    with contextlib.suppress(Exception):   # a fork server that cannot warm still forks
        from auv_plant_sim.sweep.engines import load_compiled_loop
        with without_module(BLAS_CHECK_MODULE), without_module(COVERAGE_MODULE):
            from auv_plant_sim.sim import compiled
            with lean_cache_load(compiled._run):
                load_compiled_loop()
        WARM = True
finally:
    if _main:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        signal.signal(signal.SIGINT, _sigint)
