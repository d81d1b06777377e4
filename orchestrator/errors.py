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


def close_matches(word: str, choices, n: int = 3) -> list[str]:
    """Up to ``n`` of ``choices`` close to ``word`` (difflib's ratio >= 0.6, ignoring case),
    closest first, equally close ones in the order given."""
    import difflib

    choices = list(dict.fromkeys(str(c) for c in choices))
    by_lower: dict[str, list[str]] = {}
    for c in choices:
        by_lower.setdefault(c.lower(), []).append(c)
    key, order = str(word).lower(), list(by_lower)
    hits = difflib.get_close_matches(key, order, n=n, cutoff=0.6)
    hits.sort(key=lambda h: (-round(difflib.SequenceMatcher(None, key, h).ratio(), 9),
                             order.index(h)))
    return [c for h in hits for c in by_lower[h]][:n]


def did_you_mean(word: str, choices, n: int = 3, shown=None) -> str:
    """The hint for a name that is not one of ``choices``: `` (did you mean 'a' or 'b'?)``,
    or '' when none is close (:func:`close_matches`). ``shown`` maps a choice to the text
    to suggest (e.g. a bare parameter name to 'controller.NAME'). The one place the command
    line and the orchestrator suggest names (sub-commands, options, parameters, recorded
    signals, sweep axes, plot metrics)."""
    names = close_matches(word, choices, n)
    if shown is not None:
        names = list(dict.fromkeys(s for c in names for s in (
            shown[c] if isinstance(shown[c], (list, tuple)) else [shown[c]])))[:n]
    if not names:
        return ""
    return " (did you mean " + " or ".join(f"'{c}'" for c in names) + "?)"


class StopSignal(KeyboardInterrupt):
    """SIGTERM or SIGHUP outside a run: ends the command like a Ctrl-C there does
    (orchestrator.cli.main; inside a run they only set the flag of
    orchestrator.cosim.master.INTERRUPT). The exit code is 128 + ``signum``."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.name = signal_name(signum)
        super().__init__(self.name)


def signal_name(signum) -> str:
    """'SIGTERM' for 15, ... ('signal N' for a number without a name)."""
    import signal

    try:
        return signal.Signals(signum).name
    except (ValueError, TypeError):
        return f"signal {signum}"
