"""Where the compiled closed loop (:mod:`auv_plant_sim.sim.compiled`) is kept between
processes, numba's disk cache, and whether it is there: light (no numba import), so a command
can say before it starts that its first run compiles the loop (about 20 s, once per
installation and version)."""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import sys
import tempfile
from pathlib import Path
from typing import cast

import numpy as np

from auv_plant_sim.plant import dynamics, sonar, thruster
from auv_plant_sim.sim import lane_steps, tick
from auv_sonar_servo import (batch_ops, controller_pipeline, estimator_pipeline,
                             range_estimator, screening, sliding_mode)

#: The module of the compiled loop (hashed with the rules it compiles, not imported here).
LOOP_FILE = Path(__file__).with_name('compiled.py')
#: numba's index file of the cached loop, in a folder of :func:`cache_dir`.
LOOP_INDEX = '*/compiled._run_py-*.nbi'


def cache_dir() -> Path | None:
    """Where the compiled loop is kept between processes: ``$AUV_SERVO_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/auv_servo`` (``~/.cache/auv_servo``), in a folder named by a hash of the
    sources of every rule it compiles and of the numba and numpy versions (an edited rule is
    compiled anew, never taken stale from the cache); None when that folder cannot be made
    (then every process compiles, a few seconds)."""
    base = os.environ.get('AUV_SERVO_CACHE_DIR') or os.path.join(
        os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache'),
        'auv_servo')
    numba_version = (sys.modules['numba'].__version__ if 'numba' in sys.modules
                     else importlib.metadata.version('numba'))
    digest = hashlib.sha256(f'{numba_version} {np.__version__}'.encode())
    digest.update(LOOP_FILE.read_bytes())
    for module in (dynamics, thruster, sonar, estimator_pipeline, range_estimator,
                   controller_pipeline, sliding_mode, screening, batch_ops, tick, lane_steps):
        digest.update(Path(cast(str, module.__file__)).read_bytes())
    path = Path(base) / f'numba-{digest.hexdigest()[:16]}'
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError:
        return None
    return path


def loop_cached(where: Path | None = None) -> bool:
    """Whether the cache folder ``where`` (default :func:`cache_dir`) holds the compiled loop;
    if not, the next process that runs it compiles it (and keeps it there)."""
    where = cache_dir() if where is None else where
    return where is not None and any(where.glob(LOOP_INDEX))


def compile_note() -> str | None:
    """The line a command prints before its first compiled run when the loop is not cached
    (None when it is)."""
    where = cache_dir()
    if loop_cached(where):
        return None
    kept = f'kept in {where}' if where is not None else 'not kept: no cache folder can be made'
    return ('compiling the closed loop for this installation first (about 20 s, once; '
            f'{kept})')
