"""The Dask worker plugin that carries the FMUs to every worker of a sweep.

Its own module because it subclasses ``distributed``'s ``WorkerPlugin``: the sweep
imports it only to register it on a cluster, so a serial sweep (``--workers 0``),
``--dry-run`` and the worker's per-case code load no Dask (orchestrator/sweep/worker.py).
"""
from __future__ import annotations

from functools import partial
from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin
from tornado.ioloop import PeriodicCallback

from orchestrator.sweep.worker import (
    ANNOUNCE_CALLBACK,
    ANNOUNCE_INTERVAL,
    CACHE_FOLDER,
    announce_running,
    install_fmu,
)


class FMUPlugin(WorkerPlugin):
    """Carries the FMU bytes to every worker (also restarted ones) and installs them once;
    starts the worker's periodic announcement of the case it runs
    (:func:`orchestrator.sweep.worker.announce_running`), which the worker stops when it
    closes."""

    idempotent = True

    def __init__(self, fmus: dict):
        # fmus: role -> (sha256, file name, bytes)
        self.fmus = dict(fmus)

    def setup(self, worker):
        root = Path(worker.local_directory) / CACHE_FOLDER
        for sha, name, data in self.fmus.values():
            install_fmu(sha, name, root, data=data)
        if ANNOUNCE_CALLBACK not in worker.periodic_callbacks:
            pc = PeriodicCallback(partial(announce_running, worker), ANNOUNCE_INTERVAL * 1e3)
            worker.periodic_callbacks[ANNOUNCE_CALLBACK] = pc
            pc.start()
