"""Command line ``spacerobot``: the parser and the one place that turns errors into exit codes.

Sub-commands live in the modules of :data:`COMMANDS`, each with a
``register(subparsers)``; they import what they run (Dask, matplotlib, libcosim)
only when they run, so ``spacerobot --help`` loads none of it.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from orchestrator.cli.common import EXIT_CONFIG, EXIT_INTERNAL, EXIT_INTERRUPTED, Parser
from orchestrator.errors import ConfigurationError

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


def main(argv=None) -> int:
    """Run a command. Bad input ends with a one-line message and exit 2 (argparse's own
    errors too); no traceback reaches the user unless SPACEROBOT_TRACEBACK=1."""
    args = make_parser().parse_args(argv)
    try:
        return args.fn(args)
    except (ConfigurationError, *_build_errors()) as exc:
        print(f"spacerobot {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_CONFIG
    except OSError as exc:         # a file or folder that cannot be read or written
        print(f"spacerobot {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:      # outside a run (runs stop between steps, see INTERRUPT)
        print(f"spacerobot {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:       # a bug: say so in one line (the traceback on request)
        if os.environ.get("SPACEROBOT_TRACEBACK"):
            raise
        print(f"spacerobot {args.command}: internal error: {type(exc).__name__}: "
              f"{_one_line(exc)} (set SPACEROBOT_TRACEBACK=1 for the traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
