"""What every job of the FMU build shares: its folders, its error, the project's packages,
reading a package (its interface table, its files) and the runtime's modules. See
build_fmus.py for the jobs and the modules that do them."""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from types import ModuleType

BUILD_DIR = Path(__file__).resolve().parent
REPO_ROOT = BUILD_DIR.parent

#: FMU packages of the project, by the short names of the ``--only`` option.
PACKAGES = {"plant": "fmu_plant", "controller": "fmu_controller"}

#: The runtime package staged into every FMU beside its model package (docs/design.md,
#: section 9): the life cycle, the pythonfmu work-arounds, the kernels' loading.
RUNTIME_DIR = REPO_ROOT / "fmu_runtime"


def runtime_module(name: str, alias: str) -> ModuleType:
    """The runtime's module ``fmu_runtime/<name>.py``, loaded by path as ``alias`` (the
    runtime of this checkout, whichever ``fmu_runtime`` the interpreter has installed)."""
    spec = importlib.util.spec_from_file_location(alias, RUNTIME_DIR / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: The runtime's native module: the compile time limit, the checks of compiled files.
NATIVE = runtime_module("native", "_native_of_the_build")
_EXPERIMENT = runtime_module("experiment", "_experiment_of_the_build")
#: Attributes of the ``DefaultExperiment`` element of every FMU (fmu_runtime/experiment.py).
DEFAULT_EXPERIMENT = {"startTime": _EXPERIMENT.START_TIME, "stopTime": _EXPERIMENT.STOP_TIME,
                      "stepSize": _EXPERIMENT.STEP_SIZE}


class BuildError(RuntimeError):
    """The FMU cannot be built; the message says why."""


def package_dir(package: str | os.PathLike) -> Path:
    """Directory of an FMU package: a path, or a package name in the repository."""
    if isinstance(package, os.PathLike) or "/" in package or os.sep in package:
        return Path(package).resolve()
    return REPO_ROOT / package


def load_interface(package: str | os.PathLike) -> ModuleType:
    """Load ``<package>/interface.py`` by path (it is pure data)."""
    path = package_dir(package) / "interface.py"
    if not path.is_file():
        raise BuildError(f"{path} does not exist")
    spec = importlib.util.spec_from_file_location(f"_interface_of_{path.parent.name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def is_junk(member: str) -> bool:
    """True for what never goes into an FMU: caches, compiled bytecode, hidden files."""
    parts = member.split("/")
    return ("__pycache__" in parts or member.endswith((".pyc", ".pyo"))
            or any(part.startswith(".") for part in parts))


def package_files(pkg_dir: Path) -> list[Path]:
    """The files of a package that go into the FMU, sorted (no caches, no hidden files)."""
    return sorted(f for f in pkg_dir.rglob("*")
                  if f.is_file() and not is_junk(f.relative_to(pkg_dir).as_posix()))
