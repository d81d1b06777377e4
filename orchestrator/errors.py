"""The orchestrator's exception types, in one module (docs/design.md, section 6).

* :class:`ConfigurationError`: bad input found before anything runs (a value,
  a path, an FMU that is not usable). The CLI prints it on one line, exit 2.
* :class:`SimulationFailure`: an FMU failed during a run; :class:`Divergence`:
  the run's own results left their bounds. The CLI reports both as an
  incomplete run, exit 3, with the results computed so far kept.
* :class:`WorkersLost`: a sweep's own Dask cluster has had no worker for too long; the
  CLI reports an incomplete sweep, exit 3, with the finished rows kept (a rerun resumes).
"""
from __future__ import annotations


class ConfigurationError(ValueError):
    """A bad FMU file, parameter, connection or step configuration (nothing was run)."""


class SimulationFailure(RuntimeError):
    """An FMU failed during the run; carries where and when."""

    def __init__(self, fmu: str, time: float, call: str, detail: str):
        self.fmu, self.time, self.call, self.detail = fmu, time, call, detail
        super().__init__(f"FMU '{fmu}' failed at t = {time:.6g} s in {call}: {detail}")


class Divergence(SimulationFailure):
    """A recorded signal left its bound: the run is stopped, no FMU failed."""

    def __str__(self):
        return f"diverged at t = {self.time:.6g} s: {self.detail}"


class Stopped(SimulationFailure):
    """The run was stopped between two steps from outside (no FMU failed).

    ``reason`` is the Result status it gives: 'interrupted' (SIGINT) or 'timeout'
    (the wall-time limit)."""

    reason = "stopped"

    def __init__(self, time: float, detail: str):
        super().__init__("", time, "between steps", detail)

    def __str__(self):
        return f"{self.reason} at t = {self.time:.6g} s: {self.detail}"


class Interrupted(Stopped):
    reason = "interrupted"


class TimedOut(Stopped):
    reason = "timeout"


class WorkersLost(RuntimeError):
    """The sweep's own LocalCluster has had no worker process for too long (they died and
    were not replaced): its cases would wait forever."""


class StopSignal(KeyboardInterrupt):
    """SIGTERM or SIGHUP outside a run: ends the command like a Ctrl-C there does
    (orchestrator.cli.main; inside a run they only set the flag of
    orchestrator.cosim.master.INTERRUPT). The exit code is 128 + ``signum``."""

    def __init__(self, signum: int):
        import signal

        self.signum = int(signum)
        try:
            self.name = signal.Signals(signum).name
        except ValueError:
            self.name = f"signal {signum}"
        super().__init__(self.name)
