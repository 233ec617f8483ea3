"""Process memory settings for batch simulation (glibc malloc thresholds), shared by the
in-process pool, the Dask workers and the ``auv-servo sweep`` process."""

from __future__ import annotations

import ctypes

#: glibc ``mallopt`` parameters (malloc.h) and the values a batch worker runs with [bytes]:
#: freed memory is returned to the system only above 256 MiB, and blocks up to 32 MiB come
#: from the heap, not from a fresh ``mmap`` each time.
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
BATCH_TRIM_THRESHOLD = 256 << 20
BATCH_MMAP_THRESHOLD = 32 << 20


def batch_malloc() -> bool:
    """Give this process glibc's malloc settings for batch simulation (see
    :data:`BATCH_TRIM_THRESHOLD`); False where there is no glibc ``mallopt`` (musl, macOS).

    Why: a Dask nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536``, so each step's
    freed numpy temporaries go back to the system and the next step's page-fault in again:
    1.5 million minor page faults per 7,824-run chunk against 3,000-12,000 in-process, the bulk of
    the Dask engine's overhead at 1e9 vehicle-steps (``benchmarks/bench_sweep.py``). With the
    compiled closed loop a chunk is mostly its metrics' temporaries: default settings fault
    in 463,000 pages per 7,824-run chunk, these 1,750, and the chunk takes 2.74 s instead of
    4.53 s. The ``--jobs`` pool processes and the ``auv-servo sweep`` process use them too."""
    try:   # the process's own symbols (libc among them); find_library would run ldconfig
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):
        return False
    return bool(mallopt(M_TRIM_THRESHOLD, BATCH_TRIM_THRESHOLD)) and bool(
        mallopt(M_MMAP_THRESHOLD, BATCH_MMAP_THRESHOLD))
