"""Independent jobs in worker processes, stopped together by a Ctrl-C (``spacerobot paper --jobs``).

A :class:`Pool` forks its workers once (they inherit what the parent has imported and
read: the FMUs' extracted folders and parsed descriptions, see
:func:`orchestrator.cosim.master.extract_once`) and hands them one job at a time, so a
worker that finishes early takes the next job. A job is a name from the pool's
``handlers`` and an argument; its return value (or exception) comes back to the parent.

Stopping (docs/design.md, section 5: runs stop between steps, never inside an FMU call):
the workers ignore SIGINT, so a Ctrl-C at the terminal (sent to the whole foreground
process group) reaches the parent only. The parent's
:data:`orchestrator.cosim.master.INTERRUPT` catches it -- whatever signals INTERRUPT
catches -- and while the pool waits it forwards one :data:`STOP_SIGNAL` to every worker,
which sets the worker's own INTERRUPT flag: its running case stops after the current
step and comes back as ``interrupted`` with the samples so far, and no further job is
handed out. A KeyboardInterrupt in the parent (INTERRUPT's forced stop) stops the
workers the same way and kills those that have not ended within :data:`GRACE` seconds.
"""
from __future__ import annotations

import os
import signal
import sys
from dataclasses import dataclass

# the master (numpy, fmpy) and multiprocessing load when a pool starts, not with
# default_jobs (the command line's default)

#: what the parent sends a worker to stop it between two steps (its INTERRUPT flag)
STOP_SIGNAL = signal.SIGUSR1
#: how often [s] the parent looks at its INTERRUPT flag while the workers run
POLL = 0.05
#: how long [s] workers may take to end after a forced stop before they are killed
GRACE = 2.0

#: the outcome of a job that was never started (a stop or a failure came first)
NOT_RUN = object()


def default_jobs() -> int:
    """The processors this process may run on (``os.sched_getaffinity``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:                  # not on Linux
        return max(1, os.cpu_count() or 1)


class WorkerDied(RuntimeError):
    """A worker process ended without answering (a crash inside an FMU, a kill)."""


def _stop(signum, frame):
    from orchestrator.cosim.master import INTERRUPT

    INTERRUPT.count += 1                    # the parent has said what happened


def _serve(conn, handlers: dict):
    """A worker's loop: run the jobs the parent sends until it sends None (or goes)."""
    from orchestrator.cosim.master import INTERRUPT

    with INTERRUPT:
        # the terminal's Ctrl-C is the parent's to handle; it stops us with STOP_SIGNAL
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(STOP_SIGNAL, _stop)
        while True:
            try:
                job = conn.recv()
            except (EOFError, OSError):     # the parent has gone
                return
            if job is None:
                return
            name, arg = job
            try:
                reply = (True, handlers[name](arg))
            except BaseException as exc:   # noqa: BLE001 - handed to the parent
                reply = (False, _portable(exc))
            conn.send(reply)


def _portable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling (the parent re-raises it), else a RuntimeError
    with its text (exceptions whose ``__init__`` takes other arguments than ``args``)."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001
        return RuntimeError(f"{type(exc).__name__}: {exc}")


@dataclass(eq=False)
class _Worker:
    process: object             # multiprocessing.Process
    conn: object
    job: int | None = None          # index of the job it runs


class Pool:
    """``jobs`` forked worker processes that run ``handlers[name](arg)`` (a context
    manager; the handlers are inherited by the fork, never pickled)."""

    def __init__(self, jobs: int, handlers: dict):
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        sys.stdout.flush()                  # else the children repeat what is buffered
        sys.stderr.flush()
        self.workers: list[_Worker] = []
        self.stopped = False
        for _ in range(max(1, jobs)):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_serve, args=(child, handlers), daemon=True,
                            name="spacerobot-worker")
            p.start()
            child.close()
            self.workers.append(_Worker(p, parent))

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(force=exc_type is not None)
        return False

    def stop(self):
        """Ask every worker to stop its job between two steps (once)."""
        if self.stopped:
            return
        self.stopped = True
        for w in self.workers:
            if w.process.is_alive():
                try:
                    os.kill(w.process.pid, STOP_SIGNAL)
                except ProcessLookupError:
                    pass

    def map(self, name: str, args: list, done=None, idle=None) -> list:
        """``handlers[name](arg)`` for each of ``args`` in the workers; the return values
        in the order of ``args``, :data:`NOT_RUN` for a job never started because a stop
        (INTERRUPT, forwarded to the workers) or a failure came first.

        ``done(i, value)`` is called in the parent as each job finishes. ``idle``: a job
        (name, arg) given once to each worker that finds no job of ``args`` left (a
        preparation for what comes next); its outcome is dropped. An exception raised by a
        job is raised here once the jobs already running have finished."""
        from multiprocessing.connection import wait

        from orchestrator.cosim.master import INTERRUPT

        out = [NOT_RUN] * len(args)
        todo = list(range(len(args)))
        error = None
        prepared = set()
        while True:
            if INTERRUPT.requested:
                self.stop()
            for w in self.workers:
                if w.job is not None or not w.process.is_alive():
                    continue
                if todo and not self.stopped and error is None:
                    w.job = todo.pop(0)
                    w.conn.send((name, args[w.job]))
                elif idle is not None and not todo and id(w) not in prepared \
                        and not self.stopped and error is None:
                    prepared.add(id(w))
                    w.job = -1
                    w.conn.send(idle)
            busy = [w for w in self.workers if w.job is not None]
            if not busy:
                break
            ready = wait([w.conn for w in busy], timeout=POLL)
            for w in busy:
                if w.conn not in ready:
                    continue
                i, w.job = w.job, None
                try:
                    ok, value = w.conn.recv()
                except (EOFError, OSError):
                    w.process.join(1.0)
                    what = "a preparation" if i < 0 else f"{name} {args[i]!r:.80}"
                    error = error or WorkerDied(
                        f"a worker process ended (exit code {w.process.exitcode}) while "
                        f"running {what}")
                    continue
                if i < 0:
                    continue
                if not ok:
                    error = error or value
                    continue
                out[i] = value
                if done is not None:
                    done(i, value)
            if error is not None and not any(w.job is not None for w in self.workers):
                break
        if error is not None:
            raise error
        return out

    def close(self, force: bool = False):
        """End the workers: each finishes what it runs (``force``: is stopped, and killed
        after :data:`GRACE` s)."""
        if force:
            self.stop()
        for w in self.workers:
            try:
                w.conn.send(None)
            except (OSError, ValueError):
                pass
        for w in self.workers:
            w.process.join(GRACE if force else None)
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()
