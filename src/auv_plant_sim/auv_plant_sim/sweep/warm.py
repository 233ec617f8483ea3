"""Imported by the ``--jobs`` pool's fork server (:class:`~auv_plant_sim.sweep.engines.
PoolEngine`): loads numba and the compiled closed loop once, so every pool process forks from
a process that has them (instead of each importing numba and loading the loop from numba's
disk cache itself, about a second per process).

The import runs one 1-vehicle, one-tick simulation of ``paper_step``. Nothing of it is kept:
a pool process's results are functions of its chunk's arguments alone.

numba's first compilation or cache load imports ``scipy.linalg`` (with ``numpy.f2py``) to
check for a BLAS for ``np.dot`` and its kin in compiled code, which the compiled loop does not
use; here that import is refused while the loop loads (:func:`without_module`), a third of
the server's start-up. numba then compiles no ``np.dot`` in the pool's processes; an
``import scipy.linalg`` there still works.
"""

from __future__ import annotations

import contextlib
import sys
from typing import Iterator

#: The module numba imports to check for a BLAS (``numba.np.linalg.ensure_blas``).
BLAS_CHECK_MODULE = 'scipy.linalg.cython_blas'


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


#: Whether the compiled loop is loaded in this process (False where that failed: the pool's
#: processes then load it themselves, as without this module).
WARM = False

with contextlib.suppress(Exception):   # a fork server that cannot warm still forks
    from auv_plant_sim.sweep.engines import load_compiled_loop
    with without_module(BLAS_CHECK_MODULE):
        load_compiled_loop()
    WARM = True
