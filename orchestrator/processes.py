"""Independent jobs in worker processes, stopped together by a Ctrl-C (``spacerobot paper --jobs``).

A :class:`Pool` forks its workers (they inherit what the parent has imported and read:
the FMUs' extracted folders and parsed descriptions, see
:func:`orchestrator.cosim.master.extract_once`) and hands them one job at a time, so a
worker that finishes early takes the next job. A job is a name from the pool's
``handlers`` and an argument; its return value (or exception) comes back to the parent.
A job may need others finished first (its argument made from their values) and may need
what the parent loads while the first jobs run (``spacerobot paper``: matplotlib, imported
once in the parent while the cases run): an idle worker is then replaced by one forked
from the parent as it is by then (:meth:`Pool.run`), so nothing is imported twice.

Stopping (docs/design.md, section 5: runs stop between steps, never inside an FMU call):
the workers ignore the signals :data:`orchestrator.cosim.master.INTERRUPT` catches, so a
Ctrl-C at the terminal (sent to the whole foreground process group), a SIGTERM to the
group or a hang-up reach the parent only. The parent's INTERRUPT catches it and, while
the pool waits, forwards one :data:`STOP_SIGNAL` to every worker with the number of the
signal it got: the worker's own INTERRUPT flag is set as that signal would set it
(quietly: the parent has said it), its running case stops after the current step and
comes back as ``interrupted`` (naming the signal) with the samples so far, and no further
job is handed out. A KeyboardInterrupt in the parent (INTERRUPT's forced stop) stops the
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


@dataclass(frozen=True)
class Lost:
    """The outcome of a job whose worker process ended while running it (a crash inside an
    FMU, a kill): ``how`` it ended ('killed by SIGKILL', 'exit code 3'). The other jobs go
    on (:meth:`Pool.run`)."""
    how: str

    @property
    def reason(self) -> str:
        return f"the worker process running it ended ({self.how})"


def _ended(exitcode) -> str:
    """'killed by SIGKILL' / 'exit code 3' of a process's exit code."""
    if exitcode is not None and exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


# the number of the signal the parent forwards (shared memory made before the fork)
_FORWARDED = None


def _stop(signum, frame):
    """A worker's STOP_SIGNAL: INTERRUPT set as the parent's signal set it, once."""
    from orchestrator.cosim.master import INTERRUPT

    if INTERRUPT.requested:
        return
    got = _FORWARDED.value if _FORWARDED is not None else 0
    INTERRUPT.signum = got or int(signal.SIGINT)
    INTERRUPT.count = 1


def _fork_blocked() -> set:
    """The signals blocked while a worker is forked: STOP_SIGNAL and those INTERRUPT
    catches."""
    from orchestrator.cosim.master import INTERRUPT

    return {STOP_SIGNAL, *getattr(INTERRUPT, "SIGNALS", (signal.SIGINT,))}


def _serve(conn, handlers: dict):
    """A worker's loop: run the jobs the parent sends until it sends None (or goes)."""
    from orchestrator.cosim.master import INTERRUPT

    with INTERRUPT:
        # the terminal's Ctrl-C (and what else INTERRUPT catches) is the parent's to
        # handle; it stops us with STOP_SIGNAL
        for s in getattr(INTERRUPT, "SIGNALS", (signal.SIGINT,)):
            signal.signal(s, signal.SIG_IGN)
        signal.signal(STOP_SIGNAL, _stop)
        # blocked by the parent around the fork (Pool._spawn): what came meanwhile reaches
        # these handlers now, not the parent's handlers or SIGUSR1's default (termination)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _fork_blocked())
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
    fresh: bool = False         # forked after the parent's ``refresh`` (see Pool.run)
    job: int | None = None          # index of the job it runs


@dataclass(eq=False)
class Job:
    """One job of :meth:`Pool.run`: ``handlers[name](arg)`` in a worker.

    ``needs``: indices (in the run's list) of the jobs that must have finished first;
    then ``make(*their values)``, if given, makes the argument, in the parent.
    ``fresh``: the job needs what the parent loads after the workers were forked (its
    ``refresh`` callback, e.g. an import done while the first jobs run): it runs in a
    worker forked after that (:meth:`Pool.run` replaces an idle worker by one)."""
    name: str
    arg: object = None
    needs: tuple = ()
    make: object = None
    fresh: bool = False


class Pool:
    """``jobs`` forked worker processes that run ``handlers[name](arg)`` (a context
    manager; the handlers are inherited by the fork, never pickled)."""

    def __init__(self, jobs: int, handlers: dict):
        import multiprocessing

        global _FORWARDED
        self._ctx = multiprocessing.get_context("fork")
        if _FORWARDED is None:
            _FORWARDED = self._ctx.RawValue("i", 0)
        self.handlers = handlers
        self.workers: list[_Worker] = []
        self.retired: list[_Worker] = []
        self.stopped = False
        for _ in range(max(1, jobs)):
            self.workers.append(self._spawn(fresh=False))

    def _spawn(self, fresh: bool) -> _Worker:
        sys.stdout.flush()                  # else the children repeat what is buffered
        sys.stderr.flush()
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_serve, args=(child, self.handlers), daemon=True,
                              name="spacerobot-worker")
        # the child starts with the stop signals blocked until it has its own handlers
        # (_serve); here they wait until the fork is done
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _fork_blocked())
        try:
            p.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        child.close()
        return _Worker(p, parent, fresh=fresh)

    def _replace(self, w: _Worker) -> _Worker:
        """An idle worker ends (it is joined at :meth:`close`); a fresh one, forked from
        the parent as it is now, takes its place."""
        try:
            w.conn.send(None)
        except (OSError, ValueError):
            pass
        self.retired.append(w)
        new = self._spawn(fresh=True)
        self.workers[self.workers.index(w)] = new
        return new

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(force=exc_type is not None)
        return False

    def stop(self):
        """Ask every worker to stop its job between two steps (once)."""
        if self.stopped:
            return
        from orchestrator.cosim.master import INTERRUPT

        self.stopped = True
        _FORWARDED.value = int(getattr(INTERRUPT, "signum", None) or signal.SIGINT)
        for w in self.workers:
            if w.process.is_alive():
                try:
                    os.kill(w.process.pid, STOP_SIGNAL)
                except ProcessLookupError:
                    pass

    def run(self, jobs: list[Job], done=None, refresh=None) -> list:
        """Run ``jobs`` in the workers, each as soon as what it ``needs`` has finished and
        a worker is free (the first such in list order); return their values in the
        order of ``jobs``, :data:`NOT_RUN` for a job never started because a stop
        (INTERRUPT, forwarded to the workers) or a failure came first.

        ``done(i, value)`` is called in the parent as each job finishes. ``refresh()`` is
        called in the parent once, before the first worker for a ``fresh`` job is forked
        (after it, the parent has what those jobs need; it must leave no other thread
        running). An exception raised by a job is raised here once the jobs already
        running have finished. A job whose worker process ends while running it (a crash
        inside an FMU, a kill) gets a :class:`Lost` value: the worker is replaced (by a
        fresh one), the other jobs go on, and the jobs that need it are not run."""
        from multiprocessing.connection import wait

        from orchestrator.cosim.master import INTERRUPT

        out = [NOT_RUN] * len(jobs)
        finished: set[int] = set()
        todo = list(range(len(jobs)))
        error = None
        refreshed = False

        def fork_fresh(w: _Worker) -> _Worker:
            """``w`` replaced by a worker forked now, after ``refresh`` (called once: no
            thread of the parent may run while it forks)."""
            nonlocal refreshed
            if not refreshed:
                refreshed = True
                if refresh is not None:
                    refresh()
            return self._replace(w)

        def ready(fresh_worker: bool):
            for i in todo:
                j = jobs[i]
                if (fresh_worker or not j.fresh) and all(n in finished for n in j.needs):
                    return i
            return None

        while True:
            if INTERRUPT.requested:
                self.stop()
            for w in list(self.workers):
                if w.job is not None or not w.process.is_alive() or self.stopped \
                        or error is not None:
                    continue
                i = ready(w.fresh)
                if i is None:
                    i = ready(True)     # a fresh job it cannot run: a fresh worker can
                    if i is None:
                        continue
                    w = fork_fresh(w)
                    if INTERRUPT.requested:     # came while refresh() ran: start nothing
                        self.stop()
                        break
                todo.remove(i)
                j = jobs[i]
                arg = j.make(*(out[n] for n in j.needs)) if j.make is not None else j.arg
                w.job = i
                w.conn.send((j.name, arg))
            busy = [w for w in self.workers if w.job is not None]
            if not busy:
                break
            got = wait([w.conn for w in busy], timeout=POLL)
            for w in busy:
                if w.conn not in got:
                    continue
                i, w.job = w.job, None
                try:
                    ok, value = w.conn.recv()
                except (EOFError, OSError):
                    w.process.join(1.0)
                    out[i] = Lost(_ended(w.process.exitcode))
                    fork_fresh(w)
                    continue
                if not ok:
                    error = error or value
                    continue
                out[i] = value
                finished.add(i)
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
        for w in self.retired + self.workers:
            w.process.join(GRACE if force else None)
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()
