"""What the sub-commands share: argparse types, exit codes, the end-of-run report.

The argparse types are thin adapters over :mod:`orchestrator.values` (the one
place that reads a value) and :mod:`orchestrator.checks`: a bad value gives the
same message on the command line as through the library, as argparse's one-line
error (exit 2).
"""
from __future__ import annotations

import argparse
import sys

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


def finish_run(res, name: str) -> int:
    """The exit code of a finished run, with its one-line status on stderr (shared by
    simulate and run-ssp): 0 ok, 3 failed or diverged (the FMU's or the check's message),
    130 interrupted."""
    if res.complete:
        return EXIT_OK
    if res.status == "interrupted":
        print(f"INTERRUPTED: {name}: {res.error}", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"INCOMPLETE: {res.error}", file=sys.stderr)
    return EXIT_INCOMPLETE
