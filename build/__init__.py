"""The FMU build (``build_fmus.py``), installed as the package ``spacerobot_build``.

:func:`default_build_dir` is the one place that says where the FMUs go when no folder is
given (README "Install"; docs/design.md, section 4).
"""
from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent


def is_source_checkout() -> bool:
    """True when this package is the repository's ``build/`` folder (a source checkout or
    an editable install), False when installed (``site-packages/spacerobot_build``)."""
    return HERE.name == "build" and (HERE.parent / "pyproject.toml").is_file()


def default_build_dir() -> Path:
    """Where the FMUs are built and looked for by default: the repository's ``build/`` in
    a source checkout; installed, ``build/`` in the working folder (user-writable, never
    site-packages). Every command takes another with ``--build-dir``."""
    return HERE if is_source_checkout() else Path("build")
