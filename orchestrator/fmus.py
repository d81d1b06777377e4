"""Where the built FMUs are, and building them when any build input changed.

The FMUs are build products of ``fmu_plant/``, ``fmu_controller/`` (with their compiled
kernels' C sources), ``fmu_runtime/`` and ``build/`` (the build script and the status
shims' C sources and header). They are
rebuilt when one is missing or older than any of those inputs.

Both FMI versions live in one build folder: the FMI 2.0 FMUs in it, the FMI 3.0
ones (same file names and model identifiers) in its ``fmi3`` sub-folder
(docs/design.md, section 11). :func:`ensure_built` and :func:`fmu_paths` take the
version (2, default, or 3).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import spacerobot_build
from orchestrator.cosim import system

REPO = Path(__file__).resolve().parent.parent
#: the build folder when none is given: $SPACEROBOT_BUILD_DIR if set (the docs' test points it
#: at the session's FMUs), else spacerobot_build.default_build_dir (the repository's build/ in a
#: source checkout, ./build when installed; never site-packages)
DEFAULT_BUILD = Path(os.environ.get("SPACEROBOT_BUILD_DIR") or spacerobot_build.default_build_dir())
_SCRIPTS = spacerobot_build.HERE.name     # build/ in a checkout, spacerobot_build/ installed
# (folder, pattern): the FMU packages with their sub-folders, the build script's folder on
# its own level only (in a checkout it also holds the FMUs and whatever `pip install .`
# leaves there: setuptools' build/lib, build/bdist.*)
BUILD_INPUTS = (("fmu_plant", "**/*.py"), ("fmu_plant", "**/*.c"), ("fmu_controller", "**/*.py"),
                ("fmu_controller", "**/*.c"), ("fmu_runtime", "**/*.py"), (_SCRIPTS, "*.py"),
                (_SCRIPTS, "*.c"), (_SCRIPTS, "*.h"))


def build_inputs() -> list[Path]:
    """Every file whose change makes the built FMUs stale (the FMU packages and the build
    script with its shim sources, beside each other in a checkout and when installed)."""
    return sorted(p for folder, pattern in BUILD_INPUTS for p in (REPO / folder).glob(pattern))


def fmu_paths(build_dir: Path, fmi_version: int = 2) -> dict:
    """{"plant": Path, "controller": Path} of the FMUs of ``fmi_version`` in ``build_dir``."""
    from spacerobot_build.build_fmus import output_dir

    return system.fmu_paths(output_dir(build_dir, fmi_version))


def ensure_built(build_dir: Path, force: bool = False, fmi_version: int = 2, log=None) -> dict:
    """Build both FMUs of ``fmi_version`` unless present and newer than every build input;
    return their paths (:func:`fmu_paths`). ``log(text)`` hears of a build before it starts
    and of each FMU it wrote (the command line prints them on stderr)."""
    paths = fmu_paths(build_dir, fmi_version)
    newest = max((p.stat().st_mtime for p in build_inputs()), default=0.0)
    missing = [p for p in paths.values() if not p.exists()]
    stale = force or missing or any(p.stat().st_mtime < newest for p in paths.values())
    if stale:
        from spacerobot_build.build_fmus import build_all

        why = "as asked" if force else "missing" if missing else "older than their sources"
        if log:
            log(f"building the FMI {fmi_version}.0 FMUs into {paths['plant'].parent} ({why})")
        t0 = time.perf_counter()
        built = build_all(build_dir, fmi_version=fmi_version)
        if log:
            log(f"built {' and '.join(map(str, built or []))} "
                f"({time.perf_counter() - t0:.0f} s)")
    return paths
