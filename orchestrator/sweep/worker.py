"""What runs in a Dask worker process: the per-process FMU cache and one sweep case.

The FMUs reach a worker as bytes inside
:class:`orchestrator.sweep.plugin.FMUPlugin`, a Dask ``WorkerPlugin``
registered on the scheduler: every worker, also one that joins or is restarted later,
runs its ``setup`` once. It writes each FMU into the worker's local directory, checks
its sha256, extracts it once and parses its modelDescription once
(:func:`install_fmu`). The first case builds one FMU instance per role from that folder
(:class:`CachedSlave`); later cases reuse it with fmi2Reset, which puts every variable
back to its start value (the results are those of a fresh instance, see
tests/test_sweep_reuse.py), and instantiate afresh only after a case that did not
complete (:attr:`orchestrator.cosim.master.Slave.keep_instance`): never re-extraction.

Why one extracted folder per FMU matters beyond speed: the FMU's shared libraries are
never unloaded, so instantiating from a new folder each run would load another copy
(about 12 new memory maps per run, found by counting /proc/self/maps) until the worker
reaches the kernel's map limit. The worker uses the master's extraction cache
(:func:`orchestrator.cosim.master.extract_once`): one folder per FMU content and process.

pythonfmu runs the slave class in the worker's interpreter and all its instances share
``sys.modules`` (pythonfmu issue #228): a process that has run one build of a model
keeps that build's Python code. A worker asked to run another build of the same model
identifier refuses with a clear error (restart the workers) instead of silently running
the old code.
"""
from __future__ import annotations

import copy
import math
import os
import shutil
import socket
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, fields
from pathlib import Path

from orchestrator.cosim import memory
from orchestrator.cosim.master import Master, Slave, extract_once
from orchestrator.cosim.master import sha256 as file_sha256
from orchestrator.errors import ConfigurationError

CACHE_FOLDER = "spacerobot-fmu"

_CACHE: dict = {}            # sha256 -> _Entry
_RAN_MODELS: dict = {}       # modelIdentifier -> sha256 of the build this process has run
_LIVE: dict = {}             # (sha256, role) -> the CachedSlave whose instance cases reuse
_LOCK = threading.Lock()     # one case at a time per process (FMUs run Python: GIL)
_CACHE_LOCK = threading.Lock()


class CachedSlave(Slave):
    """A Slave cloned from a parsed prototype; it instantiates from the cache folder
    (``unzip_dir``, set on the prototype), which Slave never deletes."""

    def clone(self, name: str, parameters: dict | None = None, step_multiple: int = 1):
        if not isinstance(step_multiple, int) or step_multiple < 1:
            raise ConfigurationError(f"FMU '{name}': step multiple must be an integer >= 1, "
                                     f"got {step_multiple!r}")
        # the prototype is never instantiated, so its state is Slave.__init__'s: copy all of
        # it afresh (whatever attributes Slave has), sharing only the parsed description
        memo = {id(self.md): self.md, id(self.vars): self.vars}
        s = copy.deepcopy(self, memo)
        s.name, s.parameters, s.step_multiple = name, dict(parameters or {}), step_multiple
        s.messages = deque(maxlen=200)
        return s


def _case_slave(entry: _Entry, role: str, step_multiple: int) -> CachedSlave:
    """The slave of ``role`` for the next case: the one kept from the last case that
    completed (its instance is reset at instantiate), else a new clone."""
    key = (entry.sha256, role)
    s = _LIVE.pop(key, None)
    if s is None or s.fmu is None:          # none yet, or the last case freed it
        s = entry.proto.clone(role, step_multiple=step_multiple)
        s.keep_instance = True
    else:                                   # the multiple comes from Scenario.multiple
        s.parameters, s.step_multiple = {}, step_multiple
    _LIVE[key] = s
    return s


@dataclass
class _Entry:
    sha256: str
    path: Path
    proto: CachedSlave

    @property
    def model(self) -> str:
        return self.proto.md.coSimulation.modelIdentifier


def install_fmu(sha256: str, filename: str, root, data: bytes | None = None,
                source=None) -> _Entry:
    """Put one FMU into this process's cache (idempotent): from ``data`` or a ``source`` path."""
    with _CACHE_LOCK:
        e = _CACHE.get(sha256)
        if e is not None and e.path.is_file():
            return e
        folder = Path(root) / sha256[:16]
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / Path(filename).name
        if data is not None:
            tmp = path.with_suffix(".part")
            tmp.write_bytes(data)
            os.replace(tmp, path)
        elif source is not None:
            shutil.copyfile(source, path)
        got = file_sha256(path)
        if got != sha256:
            raise ConfigurationError(f"FMU {filename}: sha256 {got} does not match {sha256}")
        proto = CachedSlave("proto", path)
        # the master's one extraction per FMU content and process
        proto.unzip_dir = extract_once(path, sha256)
        e = _CACHE[sha256] = _Entry(sha256, path, proto)
        return e


def cached(sha256: str) -> _Entry:
    e = _CACHE.get(sha256)
    if e is None:
        raise ConfigurationError(f"FMU sha256 {sha256[:16]} is not installed in this worker "
                                 f"(pid {os.getpid()}); the sweep registers FMUPlugin on the "
                                 f"cluster, which installs it")
    return e


def cached_shas() -> list[str]:
    return sorted(_CACHE)


def _dask_worker():
    """The Dask worker this code runs in, or None. A process that has not imported
    ``distributed`` runs in none (a serial sweep), and does not import it here."""
    dist = sys.modules.get("distributed")
    if dist is None:
        return None
    try:
        return dist.get_worker()
    except (ValueError, AttributeError):
        return None


def _local_root() -> Path:
    """The cache folder: the Dask worker's local directory, else a process temp folder."""
    global _TMP_ROOT
    w = _dask_worker()
    if w is not None:
        return Path(w.local_directory) / CACHE_FOLDER
    if _TMP_ROOT is None:
        _TMP_ROOT = tempfile.mkdtemp(prefix="spacerobot_sweep_fmu_")
        import atexit

        atexit.register(shutil.rmtree, _TMP_ROOT, True)
    return Path(_TMP_ROOT)


_TMP_ROOT = None


def worker_info() -> dict:
    """Diagnostics of the calling process (for client.run)."""
    return dict(pid=os.getpid(), cached=cached_shas(), ran=dict(_RAN_MODELS))


# ---------------------------------------------------------------- one case
def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def metric_columns(t_from=None) -> list[str]:
    """Flattened names of orchestrator.analysis.metrics.compute, found by computing it on zeros."""
    import numpy as np

    from orchestrator.analysis import metrics
    from orchestrator.cosim.result import Result

    class _Zeros(dict):
        def __missing__(self, key):
            return np.zeros(3)

    r = Result(time=np.array([0.0, 1.0, 2.0]), data=_Zeros(), units={}, complete=True)
    m = metrics.compute(r, **({} if t_from is None else {"t_from": t_from}))
    for k in metrics.NOT_COLUMNS:
        m.pop(k, None)
    return list(_flatten(m))


def status_of(result) -> str:
    return result.status


START_TOPIC = "spacerobot-case-start"
#: how often [s] a worker tells the client which case it runs (:func:`announce_running`)
ANNOUNCE_INTERVAL = 0.25
#: the name of that periodic callback in the worker (``Worker.periodic_callbacks``)
ANNOUNCE_CALLBACK = "spacerobot-case-start"

# the case this process runs now: (task key, index in its batch, time.monotonic() at its
# start), or None; and the (key, index) last announced. Written by the case's thread, read
# by the worker's event loop (announce_running): whole tuples, so either sees one case.
_RUNNING: list = [None]
_ANNOUNCED: list = [None]


def _mark_start(index: int = 0):
    """Note which case (``index`` in its task's batch) starts now, for
    :func:`announce_running`; nothing outside a Dask worker (a serial sweep)."""
    w = _dask_worker()
    if w is None:
        return
    try:
        key = w.get_current_task()
    except (ValueError, AttributeError):
        return
    _RUNNING[0] = (key, index, time.monotonic())


def announce_running(worker):
    """Tell the client (Dask event topic ``START_TOPIC``) which case of which task runs on
    this worker and since when: ``elapsed`` [s] before the message, so the client's hard
    wall-time limit counts from the case's start, not from submission or from this message.

    The worker's periodic callback ``ANNOUNCE_CALLBACK`` (registered by
    :class:`orchestrator.sweep.plugin.FMUPlugin`), every ``ANNOUNCE_INTERVAL``, in the
    worker's event loop: a case is announced at most that late, once, and only if it is
    still running then. Announcing every start from the case's thread instead cost about
    0.5 ms per case in the worker (waking the event loop, which then takes the GIL) and as
    many messages through the scheduler to the client as cases (docs/design.md, section 6).
    A case stuck inside one FMU call is still announced: the call holds no GIL (an FMU's
    Python gives it up every few milliseconds, a C call that waits releases it)."""
    cur = _RUNNING[0]
    if cur is None or cur[:2] == _ANNOUNCED[0]:
        return
    key, index, t0 = cur
    _ANNOUNCED[0] = (key, index)
    try:
        worker.log_event(START_TOPIC, {"key": key, "index": index, "worker": worker.address,
                                       "elapsed": max(0.0, time.monotonic() - t0)})
    except (ValueError, AttributeError, TypeError):
        pass


def run_cases(cases: list[dict], settings: dict, shas: dict,
              wall_time_limit: float | None = None) -> list[dict]:
    """Run a batch of cases (their ``parameters``), one after another: one Dask task.

    Dask's own cost per task (about 4 ms on a 2-core machine, docs/history.md, as much as
    9 % of a 2 s case) is then paid once per batch. Returns the outcomes of
    :func:`run_case` in order; it stops early, after the outcome that says so, when a
    SIGINT interrupted a case or when this process should be recycled (``recycle``): the
    client runs the cases it did not reach again.
    """
    out = []
    for i, parameters in enumerate(cases):
        o = run_case(parameters, settings, shas, wall_time_limit, index=i)
        out.append(o)
        if o["status"] == "interrupted" or o["recycle"]:
            break
    return out


def run_case(parameters: dict, settings: dict, shas: dict,
             wall_time_limit: float | None = None, index: int = 0) -> dict:
    """Run one case; never raises for case failures. Returns the outcome columns.

    ``parameters``: 'plant.NAME' / 'controller.NAME' -> value; ``settings``: the
    Settings fields; ``shas``: role ('plant', 'controller') -> sha256 of the FMU;
    ``wall_time_limit`` [s]: the run stops at the first step boundary past it (status
    timeout); ``index``: the case's place in its task's batch (:func:`run_cases`).
    Outcome: status (ok / diverged / failed / error / timeout / interrupted:
    a SIGINT stopped it, never recorded), error, metrics (flattened
    orchestrator.analysis.metrics.compute), wall_time [s] of the whole case, sim_wall_time [s]
    of Master.run, worker ('host:pid'); not a table column: timing, the wall and CPU seconds
    of the case ('case', 'case_cpu') and of its stepping loop ('stepping', 'stepping_cpu',
    :attr:`orchestrator.cosim.result.Result.timing`), what benchmarks/bench_sweep.py reads;
    recycle: True when this process should be replaced, then recycle_worker: the Dask
    address of this worker (None outside Dask).
    """
    t0, c0 = time.perf_counter(), time.thread_time()
    timing = {}
    out = dict(status="error", error=None, metrics={}, sim_wall_time=math.nan,
               worker=f"{socket.gethostname()}:{os.getpid()}")
    with _LOCK:
        _mark_start(index)              # running from here (not while waiting for the lock)
        try:
            result = _simulate(parameters, settings, shas, wall_time_limit)
            out["status"] = status_of(result)
            out["error"] = result.error
            out["sim_wall_time"] = result.wall_time
            out["metrics"] = _metrics(result, settings.get("t_from"))
            timing = dict(result.timing)
        except ConfigurationError as exc:
            out["error"] = f"ConfigurationError: {exc}"
        except Exception as exc:  # a bug or an unexpected failure: recorded, not raised
            out["error"] = f"{type(exc).__name__}: {exc}"
        finally:
            _RUNNING[0] = None
    out["wall_time"] = time.perf_counter() - t0
    out["timing"] = dict(timing, case=out["wall_time"], case_cpu=time.thread_time() - c0)
    out["recycle"] = _count_case()
    if out["recycle"]:                  # the address the client restarts (not announced if short)
        w = _dask_worker()
        out["recycle_worker"] = getattr(w, "address", None)
    return out


_DONE = {"cases": 0, "rss_at_start": None}     # this process's cases, for recycling


def _count_case() -> bool:
    """Count a finished case; True when this process should be replaced by a fresh one
    (:func:`orchestrator.cosim.memory.should_recycle`: what pythonfmu's C++ leaks per
    instance adds up). The sweep then restarts this Dask worker once the case is recorded."""
    _DONE["cases"] += 1
    if _DONE["rss_at_start"] is None:          # after the first case: the warm-up is done
        _DONE["rss_at_start"] = memory.rss_bytes()
        return False
    return memory.should_recycle(_DONE["cases"], _DONE["rss_at_start"])


def _metrics(result, t_from) -> dict:
    from orchestrator.analysis import metrics

    try:
        m = metrics.compute(result, **({} if t_from is None else {"t_from": t_from}))
    except Exception:           # e.g. a run that failed before its first sample
        return {}
    for k in metrics.NOT_COLUMNS:
        m.pop(k, None)
    return _flatten(m)


def _simulate(parameters: dict, settings: dict, shas: dict, wall_time_limit=None):
    from orchestrator.cosim.system import (
        CONTROLLER,
        PLANT,
        RunSettings,
        Scenario,
        route_parameters,
        variable_catalogue,
    )

    entries = {role: cached(sha) for role, sha in shas.items()}
    for e in entries.values():
        prev = _RAN_MODELS.get(e.model)
        if prev is not None and prev != e.sha256:
            raise ConfigurationError(
                f"this worker process (pid {os.getpid()}) already ran model {e.model} from "
                f"another FMU build (sha256 {prev[:16]}); pythonfmu keeps a model's Python "
                f"modules per process, so it would run the old code. Restart the workers "
                f"(client.restart() or restart 'dask worker') to run build {e.sha256[:16]}")
    run = {f.name: settings[f.name] for f in fields(RunSettings) if f.name in settings}
    sc = Scenario(name="case", parameters=dict(parameters), **run)
    plant = _case_slave(entries[PLANT], PLANT, sc.multiple(sc.plant_step, "plant"))
    ctrl = _case_slave(entries[CONTROLLER], CONTROLLER,
                       sc.multiple(sc.controller_step, "controller"))
    slaves = [plant, ctrl]
    routed = route_parameters(sc.parameters, variable_catalogue(slaves))
    for s in slaves:                                # as orchestrator.cosim.system.build_master
        s.parameters.update(routed[s.name])
    master = Master(slaves, algorithm=sc.algorithm, base_step=sc.base_step)
    for e in entries.values():
        _RAN_MODELS[e.model] = e.sha256
    return master.run(sc.stop_time, output_interval=sc.output_interval, bounds=sc.bounds,
                      wall_time_limit=wall_time_limit)
