"""Set-up of the Dask workers ``auv-servo sweep`` runs its chunks on (imported only when the
Dask engine is used: it imports distributed)."""

from __future__ import annotations

import signal
import threading
from typing import Any

from distributed import WorkerPlugin

from auv_plant_sim.sweep.memory import batch_malloc


class BatchMallocPlugin(WorkerPlugin):
    """:func:`~auv_plant_sim.sweep.memory.batch_malloc` on every worker of the cluster, those
    that join later included (registered with ``Client.register_plugin``)."""

    name = 'auv-sweep-batch-malloc'
    idempotent = True

    def setup(self, worker: Any) -> None:
        """Called by distributed on each worker as it starts (or when registered)."""
        worker.auv_batch_malloc = batch_malloc()


class IgnoreSigintPlugin(WorkerPlugin):
    """SIGINT ignored on every worker of a LocalCluster ``auv-servo sweep`` started: a
    terminal's Ctrl-C reaches the whole process group, and the sweep's process, not the
    workers, handles it (it closes the cluster). Workers start with SIGINT blocked
    (:func:`~auv_plant_sim.sweep.engines.sigint_blocked`); this covers any that would not."""

    name = 'auv-sweep-ignore-sigint'
    idempotent = True

    def setup(self, worker: Any) -> None:
        """Called by distributed on each worker (in its process's main thread)."""
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def worker_batch_malloc(dask_worker: Any) -> bool:
    """Whether ``dask_worker`` runs with the batch malloc settings (for ``Client.run``)."""
    return bool(getattr(dask_worker, 'auv_batch_malloc', False))
