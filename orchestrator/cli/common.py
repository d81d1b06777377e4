"""What the sub-commands share: argparse types, exit codes, the end-of-run report.

The argparse types are thin adapters over :mod:`orchestrator.values` (the one
place that reads a value) and :mod:`orchestrator.checks`: a bad value gives the
same message on the command line as through the library, as argparse's one-line
error (exit 2).
"""
from __future__ import annotations

import argparse
import sys
import time

from orchestrator import values
from orchestrator.errors import ConfigurationError

# exit codes (README "Command line" and "What happens when things go wrong")
EXIT_OK, EXIT_INTERNAL, EXIT_CONFIG, EXIT_INCOMPLETE, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


def arg(check, *a, **kw):
    """An argparse ``type=`` from a checker: its ConfigurationError becomes argparse's
    one-line error (exit 2)."""
    def convert(text):
        try:
            return check(text, *a, **kw)
        except ConfigurationError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    convert.__name__ = getattr(check, "__name__", "value")
    return convert


def seconds(what: str, **kw):
    """argparse type: a finite time [s] (see :func:`orchestrator.values.finite_time`)."""
    return arg(values.finite_time, what, **kw)


def on_off(what: str):
    """argparse type: a Boolean word (on/off, true/false, yes/no, 1/0)."""
    return arg(values.to_bool, what)


def integer(what: str, minimum: int):
    """argparse type: an integer >= ``minimum``."""
    def check(text, name):
        n = values.to_int(text, name)
        if n < minimum:
            raise ConfigurationError(f"{name}: expected an integer >= {minimum}, got {text!r}")
        return n
    return arg(check, what)


def assignment(what: str = "--set"):
    """argparse type: NAME=VALUE; the value is typed later, by the parameter's FMI type."""
    def convert(text):
        name, sep, value = text.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise argparse.ArgumentTypeError(f"{what} expects NAME=VALUE, got {text!r}")
        return name.strip(), values.parse_text(value)
    return convert


def interrupted_exit(exc: BaseException | None = None) -> int:
    """The exit code of a command stopped by a signal: 128 + its number (130 SIGINT,
    143 SIGTERM, 129 SIGHUP; docs/errors.md): the signal ``exc`` (a StopSignal) carries,
    else the first one the run's INTERRUPT flag saw, else SIGINT's."""
    from orchestrator.errors import StopSignal

    if isinstance(exc, StopSignal):
        return 128 + exc.signum
    master = sys.modules.get("orchestrator.cosim.master")
    if master is not None and master.INTERRUPT.signum:
        return master.INTERRUPT.exit_code()
    return EXIT_INTERRUPTED


def signal_requested() -> bool:
    """True when a stop signal (SIGINT, SIGTERM, SIGHUP) came inside the command's last
    ``with INTERRUPT:`` block, also after its run had ended (while writing the results)."""
    import sys as _sys

    master = _sys.modules.get("orchestrator.cosim.master")
    return master is not None and master.INTERRUPT.requested


def finish_run(res, name: str) -> int:
    """The exit code of a finished run, with its one-line status on stderr (shared by
    simulate and run-ssp): 0 ok, 3 failed or diverged (the FMU's or the check's message),
    128 + signal interrupted (130 for Ctrl-C; also when the signal came after the run's
    last step, while its results were written: they are complete, the command was still
    stopped)."""
    if res.status == "interrupted":
        print(f"INTERRUPTED: {name}: {res.error}", file=sys.stderr)
        return interrupted_exit()
    if signal_requested():
        from orchestrator.cosim.master import INTERRUPT

        print(f"INTERRUPTED: {name}: {INTERRUPT.name} after the run's last step; its "
              f"results are written in full (status {res.status})", file=sys.stderr)
        return interrupted_exit()
    if res.complete:
        return EXIT_OK
    print(f"INCOMPLETE: {res.error}", file=sys.stderr)
    return EXIT_INCOMPLETE


class RunProgress:
    """``--progress``: one line on stderr each time a run passes another 5 % of its
    simulated time, e.g. ``simulate: t = 15 s of 300 s (5 %), 1.8 s wall`` (t: the
    recorded sample that passed it; wall: since the command set the run up). Called
    with the time of each recorded sample (the runners' ``progress`` argument), so a
    line means the FMUs are stepping and the samples up to t are kept."""

    PERCENT = 5

    def __init__(self, label: str, stop_time: float, stream=None):
        self.label, self.stop_time = label, float(stop_time)
        self.stream = sys.stderr if stream is None else stream
        self.t0 = time.perf_counter()
        self.next = 1                       # the next multiple of PERCENT to report

    def __call__(self, t: float):
        share = 100.0 * t / self.stop_time if self.stop_time > 0 else 100.0
        if share + 1e-9 < self.next * self.PERCENT:
            return
        self.next = int((share + 1e-9) // self.PERCENT) + 1
        self.stream.write(f"{self.label}: t = {t:g} s of {self.stop_time:g} s "
                          f"({(self.next - 1) * self.PERCENT} %), "
                          f"{time.perf_counter() - self.t0:.1f} s wall\n")
        self.stream.flush()


def add_progress_argument(parser, what: str = "the run") -> None:
    """The ``--progress`` option (:class:`RunProgress`) of a command that runs simulations."""
    parser.add_argument("--progress", action="store_true",
                        help=f"print a line on stderr each time {what} passes another "
                             f"{RunProgress.PERCENT} %% of its stop time")
