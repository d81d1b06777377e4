"""Where the built FMUs are, and building them when any build input changed.

The FMUs are build products of ``fmu_plant/``, ``fmu_controller/`` and
``build/`` (the build script and the status shims' C sources and header). They are
rebuilt when one is missing or older than any of those inputs.

Both FMI versions live in one build folder: the FMI 2.0 FMUs in it, the FMI 3.0
ones (same file names and model identifiers) in its ``fmi3`` sub-folder
(docs/design.md, section 11). :func:`ensure_built` and :func:`fmu_paths` take the
version (2, default, or 3).
"""
from __future__ import annotations

from pathlib import Path

from orchestrator.cosim import system

REPO = Path(__file__).resolve().parent.parent
DEFAULT_BUILD = REPO / "build"
BUILD_INPUTS = (("fmu_plant", "*.py"), ("fmu_controller", "*.py"), ("fmu_runtime", "*.py"),
                ("fmu_plant", "*.c"), ("fmu_controller", "*.c"), ("build", "*.py"),
                ("build", "*.c"), ("build", "*.h"))


def build_inputs() -> list[Path]:
    """Every file whose change makes the built FMUs stale."""
    return sorted(p for folder, pattern in BUILD_INPUTS for p in (REPO / folder).rglob(pattern))


def fmu_paths(build_dir: Path, fmi_version: int = 2) -> dict:
    """{"plant": Path, "controller": Path} of the FMUs of ``fmi_version`` in ``build_dir``."""
    from spacerobot_build.build_fmus import output_dir

    return system.fmu_paths(output_dir(build_dir, fmi_version))


def ensure_built(build_dir: Path, force: bool = False, fmi_version: int = 2) -> dict:
    """Build both FMUs of ``fmi_version`` unless present and newer than every build input;
    return their paths (:func:`fmu_paths`)."""
    paths = fmu_paths(build_dir, fmi_version)
    newest = max((p.stat().st_mtime for p in build_inputs()), default=0.0)
    stale = force or any(not p.exists() or p.stat().st_mtime < newest for p in paths.values())
    if stale:
        from spacerobot_build.build_fmus import build_all

        build_all(build_dir, fmi_version=fmi_version)
    return paths
