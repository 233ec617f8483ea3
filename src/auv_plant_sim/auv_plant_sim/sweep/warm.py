"""Imported by the ``--jobs`` pool's fork server (:class:`~auv_plant_sim.sweep.engines.
PoolEngine`): loads numba and the compiled closed loop once, so every pool process forks from
a process that has them (instead of each importing numba and loading the loop from numba's
disk cache itself, about a second per process).

The import runs one 1-vehicle, one-tick simulation of ``paper_step``. Nothing of it is kept:
a pool process's results are functions of its chunk's arguments alone.
"""

from __future__ import annotations

import contextlib

#: Whether the compiled loop is loaded in this process (False where that failed: the pool's
#: processes then load it themselves, as without this module).
WARM = False

with contextlib.suppress(Exception):   # a fork server that cannot warm still forks
    from auv_plant_sim.sweep.engines import load_compiled_loop
    load_compiled_loop()
    WARM = True
