"""Where the built FMUs are, and building them when any build input changed.

The FMUs are build products of ``fmu_plant/``, ``fmu_controller/`` and
``build/`` (the build script and the status shim's C source). They are
rebuilt when one is missing or older than any of those inputs.
"""
from __future__ import annotations

from pathlib import Path

from orchestrator.cosim.system import fmu_paths

REPO = Path(__file__).resolve().parent.parent
DEFAULT_BUILD = REPO / "build"
BUILD_INPUTS = (("fmu_plant", "*.py"), ("fmu_controller", "*.py"), ("build", "*.py"),
                ("build", "*.c"))


def build_inputs() -> list[Path]:
    """Every file whose change makes the built FMUs stale."""
    return sorted(p for folder, pattern in BUILD_INPUTS for p in (REPO / folder).rglob(pattern))


def ensure_built(build_dir: Path, force: bool = False) -> dict:
    """Build both FMUs unless present and newer than every build input; return their paths."""
    paths = fmu_paths(build_dir)
    newest = max((p.stat().st_mtime for p in build_inputs()), default=0.0)
    stale = force or any(not p.exists() or p.stat().st_mtime < newest for p in paths.values())
    if stale:
        from spacerobot_build.build_fmus import build_all

        build_all(build_dir)
    return paths
