"""Shared pytest fixtures: the project's FMUs, built once per test session.

``built_fmus`` gives ``{"plant": Path, "controller": Path}``; ``plant_fmu`` and
``controller_fmu`` give one path each; ``fmi3_fmus`` the FMI 3.0 builds the same way
(pythonfmu3; the plant has Co-Simulation and Model Exchange), ``build_dir_both`` a folder
holding both versions as the command line expects. A fixture fails with the build message
if its package does not build; the tests of the other FMU still run.

The build module is imported as ``spacerobot_build.build_fmus`` (the package
``spacerobot_build`` is the ``build/`` directory, see pyproject.toml); without
``pip install -e .`` this conftest maps that name onto ``build/`` itself.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

try:
    import spacerobot_build  # noqa: F401  (installed with pip install -e .)
except ImportError:
    _spec = importlib.util.spec_from_file_location(
        "spacerobot_build", REPO_ROOT / "build" / "__init__.py",
        submodule_search_locations=[str(REPO_ROOT / "build")])
    sys.modules["spacerobot_build"] = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(sys.modules["spacerobot_build"])

from spacerobot_build import build_fmus  # noqa: E402


def _build_each(out_dir, fmi_version=2) -> dict[str, tuple[str, Path | str]]:
    results = {}
    for key, package in build_fmus.PACKAGES.items():
        try:
            results[key] = ("built", build_fmus.build_fmu(package, out_dir, fmi_version=fmi_version))
        except build_fmus.BuildError as exc:
            results[key] = ("failed", f"building {package} (FMI {fmi_version}) failed: {exc}")
    return results


@pytest.fixture(scope="session")
def _project_fmus(tmp_path_factory) -> dict[str, tuple[str, Path | str]]:
    """Build each project FMU once: key -> ("built", path) | ("failed", why).

    The packages are built one by one with ``build_fmu`` (which is all that
    ``build_all`` does), so that a broken package does not block the tests of
    the other one.
    """
    return _build_each(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def _project_fmus3(tmp_path_factory) -> dict[str, tuple[str, Path | str]]:
    """The FMI 3.0 builds, like ``_project_fmus`` (into ``<tmp>/fmi3/``)."""
    return _build_each(tmp_path_factory.mktemp("fmus3"), fmi_version=3)


@pytest.fixture(scope="session")
def fmi3_fmus(_project_fmus3) -> dict[str, Path]:
    """Both FMI 3.0 FMUs, built into a temporary folder: {"plant": Path, "controller": Path}."""
    return {key: _project_fmu(_project_fmus3, key) for key in build_fmus.PACKAGES}


def _project_fmu(results, key: str) -> Path:
    """The FMU of ``key``; the test fails with the build message if it did not build."""
    status, value = results[key]
    if status == "failed":
        pytest.fail(value, pytrace=False)
    return value


@pytest.fixture(scope="session")
def built_fmus(_project_fmus) -> dict[str, Path]:
    """Both FMUs, built into a temporary folder: {"plant": Path, "controller": Path}."""
    return {key: _project_fmu(_project_fmus, key) for key in build_fmus.PACKAGES}


@pytest.fixture(scope="session")
def plant_fmu(_project_fmus) -> Path:
    """The SpaceRobotPlant FMU."""
    return _project_fmu(_project_fmus, "plant")


@pytest.fixture(scope="session")
def controller_fmu(_project_fmus) -> Path:
    """The FlexJointController FMU."""
    return _project_fmu(_project_fmus, "controller")


@pytest.fixture(scope="session")
def build_dir_both(built_fmus, fmi3_fmus) -> Path:
    """A build folder as ``spacerobot build --fmi all`` leaves it: the FMI 2.0 FMUs at the
    top, the FMI 3.0 ones in ``fmi3/`` (for the command-line tests)."""
    import shutil

    root = fmi3_fmus["plant"].parent.parent
    for p in built_fmus.values():
        if not (root / p.name).exists():
            shutil.copy2(p, root / p.name)          # keeps the mtime: not stale
    return root
