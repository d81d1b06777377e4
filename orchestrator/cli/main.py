"""Command line ``spacerobot``: the parser and the one place that turns errors into exit codes.

Sub-commands live in the modules of :data:`COMMANDS`, each with a
``register(subparsers)``; they import what they run (Dask, matplotlib, libcosim)
only when they run, so ``spacerobot --help`` loads none of it.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading

from orchestrator.cli.common import EXIT_CONFIG, EXIT_INTERNAL, Parser, interrupted_exit
from orchestrator.errors import ConfigurationError, StopSignal

# the modules that add sub-commands, in the order of `spacerobot --help`
COMMANDS = ("orchestrator.cli.run", "orchestrator.cli.sweep", "orchestrator.cli.interop")


def version() -> str:
    """The installed distribution's version (importlib.metadata); in a source tree that was
    not installed, pyproject.toml's with '+source'; else 'unknown'."""
    from importlib import metadata

    try:
        return metadata.version("spacerobot")
    except metadata.PackageNotFoundError:
        import re
        from pathlib import Path

        pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
        try:
            m = re.search(r'^version\s*=\s*"([^"]+)"', pyproject.read_text(), re.M)
        except OSError:
            m = None
        return f"{m.group(1)}+source" if m else "unknown"


def make_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="spacerobot", description=(
        "Co-simulation of a free-floating flexible-joint space robot (SpaceRobotPlant.fmu) "
        "and its adaptive RBF-NN vibration-suppression controller (FlexJointController.fmu)."))
    ap.add_argument("--version", action="version", version=f"spacerobot {version()}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for mod in COMMANDS:
        importlib.import_module(mod).register(sub)
    return ap


def _one_line(text) -> str:
    return " | ".join(line.strip() for line in str(text).splitlines() if line.strip())


def _build_errors() -> tuple:
    """The build script's BuildError if a command loaded the build script (a command
    that never built cannot raise it; importing the script would cost every command
    fmpy's import)."""
    mod = sys.modules.get("spacerobot_build.build_fmus")
    return (mod.BuildError,) if mod is not None else ()


class _ClosedPipeSafe:
    """A text stream (stdout, stderr) whose reader may go away (``spacerobot paper | head
    -1``, a terminal that hung up): the first write or flush that meets a closed pipe (or
    EIO) points the file descriptor at
    /dev/null, and the command goes on to its normal end (its results are files; what it
    would still have printed is dropped), with no 'Broken pipe' message and the exit code
    it would have had (docs/errors.md)."""

    def __init__(self, stream):
        self._stream = stream
        self.closed_pipe = False

    def _drop(self):
        self.closed_pipe = True
        try:
            fd = self._stream.fileno()
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, fd)
            os.close(devnull)
        except (OSError, ValueError, AttributeError):
            pass

    def write(self, text):
        try:
            return self._stream.write(text)
        except OSError as exc:
            if not _gone(exc):
                raise
            self._drop()
            return len(text)

    def flush(self):
        try:
            self._stream.flush()
        except OSError as exc:
            if not _gone(exc):
                raise
            self._drop()
            with contextlib.suppress(OSError, ValueError):
                self._stream.flush()         # the buffer now goes to /dev/null

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _gone(exc: OSError) -> bool:
    """The reader went away: a closed pipe, or a terminal that hung up (EIO after SIGHUP)."""
    import errno

    return isinstance(exc, BrokenPipeError) or exc.errno in (errno.EPIPE, errno.EIO)


def _raise_stop_signal(signum, frame):
    raise StopSignal(signum)


@contextlib.contextmanager
def _process_guards():
    """Outside a run (``orchestrator.cosim.master.INTERRUPT`` handles them inside one),
    SIGTERM and SIGHUP end the command like a Ctrl-C does (KeyboardInterrupt, here as
    :class:`StopSignal`, exit 128 + signal); stdout and stderr survive a closed pipe.
    Restored on exit (``main`` also runs inside test processes)."""
    old_streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = (None if s is None else _ClosedPipeSafe(s) for s in old_streams)
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        for name in ("SIGTERM", "SIGHUP"):
            if hasattr(signal, name):
                sig = getattr(signal, name)
                old_handlers[sig] = signal.signal(sig, _raise_stop_signal)
    master = sys.modules.get("orchestrator.cosim.master")
    if master is not None and not master.INTERRUPT._depth:   # a fresh command
        master.INTERRUPT.count, master.INTERRUPT.signum = 0, None
    try:
        yield
    finally:
        for sig, old in old_handlers.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        sys.stdout, sys.stderr = old_streams


def main(argv=None) -> int:
    """Run a command. Bad input ends with a one-line message and exit 2 (argparse's own
    errors too); no traceback reaches the user unless SPACEROBOT_TRACEBACK=1. SIGINT,
    SIGTERM and SIGHUP end it with 128 + signal (docs/errors.md)."""
    with _process_guards():
        try:
            args = make_parser().parse_args(argv)
        except KeyboardInterrupt as exc:
            print("spacerobot: interrupted", file=sys.stderr)
            return interrupted_exit(exc)
        return _run(args)


def _run(args) -> int:
    try:
        return args.fn(args)
    except (ConfigurationError, *_build_errors()) as exc:
        print(f"spacerobot {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_CONFIG
    except OSError as exc:         # a file or folder that cannot be read or written
        print(f"spacerobot {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt as exc:   # outside a run (runs stop between steps, INTERRUPT)
        print(f"spacerobot {args.command}: interrupted"
              + (f" ({exc.name})" if isinstance(exc, StopSignal) else ""), file=sys.stderr)
        return interrupted_exit(exc)
    except Exception as exc:       # a bug: say so in one line (the traceback on request)
        if os.environ.get("SPACEROBOT_TRACEBACK"):
            raise
        print(f"spacerobot {args.command}: internal error: {type(exc).__name__}: "
              f"{_one_line(exc)} (set SPACEROBOT_TRACEBACK=1 for the traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL


def console() -> int:
    """The ``spacerobot`` console script (and ``python -m orchestrator.cli``): :func:`main`,
    then the objects left are frozen (``gc.freeze``), so that the collections of the
    interpreter's shutdown do not walk them: with numpy, fmpy and matplotlib loaded that
    walk took about a quarter of a second of every command. Nothing is lost by it: the
    command's files are closed, atexit handlers (the FMUs' extraction folders) still run,
    and the process ends right after. Not in :func:`main`, which also runs inside other
    processes (the tests)."""
    import gc

    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    sys.exit(console())
