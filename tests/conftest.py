"""Shared pytest fixtures: the project's FMUs, built once per test run (shared by the
xdist workers), and the order in which the work units run.

``built_fmus`` gives ``{"plant": Path, "controller": Path}``; ``plant_fmu`` and
``controller_fmu`` give one path each; ``fmi3_fmus`` the FMI 3.0 builds the same way
(pythonfmu3; the plant has Co-Simulation and Model Exchange), ``build_dir_both`` a folder
holding both versions as the command line expects. ``project_fmus`` is the one fixture of
the FMU-level tests written once for both versions (parametrised fmi2/fmi3), ``fmi`` what
differs between the two for it (``tests/fmi_versions.py``). A fixture fails with the build message
if its package does not build; the tests of the other FMU still run.

The build module is imported as ``spacerobot_build.build_fmus`` (the package
``spacerobot_build`` is the ``build/`` directory, see pyproject.toml); without
``pip install -e .`` this conftest maps that name onto ``build/`` itself.
"""
from __future__ import annotations

import fcntl
import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent

# The suite starts about 120 Python processes (CLI runs, FMU hosts, Dask workers) that
# import the same packages. They write and share bytecode caches even where
# PYTHONDONTWRITEBYTECODE is set (this machine sets it), so each module is compiled once, on
# its first import, not by every process; this also spares the test command compiling every
# module of every dependency at install time (26 s here). The variable is removed before the
# xdist workers start, so they and every child inherit that. FMU builds still write none
# (build/build_fmus.py sets it for pythonfmu's builder).
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False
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


def _build_project_fmus(out_dir: Path, fmi_version: int) -> dict[str, tuple[str, str]]:
    """Build each project FMU into out_dir: key -> ("built", path) | ("failed", why).

    The packages are built one by one with ``build_fmu`` (which is all that
    ``build_all`` does), so that a broken package does not block the tests of
    the other one. FMI 3.0 builds go into ``out_dir/fmi3/``, as ``spacerobot build``
    writes them.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {}
    for key, package in build_fmus.PACKAGES.items():
        try:
            results[key] = ("built", str(build_fmus.build_fmu(package, out_dir,
                                                              fmi_version=fmi_version)))
        except build_fmus.BuildError as exc:
            results[key] = ("failed", f"building {package} (FMI {fmi_version}) failed: {exc}")
    return results


def _shared_build(tmp_path_factory, fmi_version: int) -> dict[str, tuple[str, Path | str]]:
    """The project FMUs of one FMI version, built once per test run into one folder that
    holds both versions: key -> ("built", path) | ("failed", why).

    Under pytest-xdist the workers of one run share them: the first worker to take the
    lock builds into the run's common temporary folder and records the outcome, the others
    wait for it and read the record. The tests only read the FMUs.
    """
    base = tmp_path_factory.getbasetemp()
    root = base if os.environ.get("PYTEST_XDIST_WORKER") is None else base.parent
    record = root / f"project_fmus_fmi{fmi_version}.json"
    with open(root / "project_fmus.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not record.exists():
            record.write_text(json.dumps(_build_project_fmus(root / "project_fmus", fmi_version)))
        results = json.loads(record.read_text())
    return {key: (status, Path(value) if status == "built" else value)
            for key, (status, value) in results.items()}


@pytest.fixture(scope="session")
def _project_fmus(tmp_path_factory) -> dict[str, tuple[str, Path | str]]:
    """The FMI 2.0 project FMUs (see :func:`_shared_build`)."""
    return _shared_build(tmp_path_factory, 2)


@pytest.fixture(scope="session")
def _project_fmus3(tmp_path_factory) -> dict[str, tuple[str, Path | str]]:
    """The FMI 3.0 builds, like ``_project_fmus`` (into ``<folder>/fmi3/``)."""
    return _shared_build(tmp_path_factory, 3)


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


@pytest.fixture(scope="session", params=[2, 3], ids=["fmi2", "fmi3"])
def project_fmus(request) -> dict[str, Path]:
    """The plant and controller FMUs of one FMI version, parametrised over FMI 2.0 and 3.0
    (Co-Simulation): the one fixture of the FMU-level tests that hold for both versions."""
    return request.getfixturevalue("built_fmus" if request.param == 2 else "fmi3_fmus")


@pytest.fixture(scope="session")
def fmi(project_fmus):
    """What differs between FMI 2.0 and 3.0 (names, calls), for the version of
    ``project_fmus``: a ``tests/fmi_versions.py`` FmiVersion."""
    import fmi_versions

    return fmi_versions.of(project_fmus["plant"])


@pytest.fixture(scope="session")
def other_version_fmus(request, fmi) -> dict[str, Path]:
    """The FMUs of the other FMI version than ``project_fmus`` (for foreign states)."""
    return request.getfixturevalue("fmi3_fmus" if fmi.version == 2 else "built_fmus")


@pytest.fixture(scope="session")
def build_dir_both(built_fmus, fmi3_fmus) -> Path:
    """A build folder as ``spacerobot build --fmi all`` leaves it: the FMI 2.0 FMUs at the
    top, the FMI 3.0 ones in ``fmi3/`` (for the command-line tests)."""
    root = built_fmus["plant"].parent
    assert all(p.parent == root / "fmi3" for p in fmi3_fmus.values()), fmi3_fmus
    return root


@pytest.fixture
def batch_sizes(monkeypatch) -> list[int]:
    """The sizes of the batches a sweep submits, in order (a spy on
    ``orchestrator.sweep.run._BatchSizer.take``)."""
    import orchestrator.sweep.run as sweep

    sizes = []
    real = sweep._BatchSizer.take

    def spy(self, queue):
        batch = real(self, queue)
        sizes.append(len(batch))
        return batch

    monkeypatch.setattr(sweep._BatchSizer, "take", spy)
    return sizes


# --------------------------------------------------------------------------- scheduling
# pytest-xdist runs the work units (an xdist_group, or one test) in collection order
# (pyproject: --dist loadgroup --no-loadscope-reorder). The longest units go first, so that
# the two workers finish together instead of one waiting for the other's long tail.
# tests/durations.json holds measured CPU seconds per test (tests of 1 s or more, from a
# full run); a test not listed counts as DEFAULT_COST. It only orders the tests: a stale
# entry makes the run less balanced, never different.
DEFAULT_COST = 0.5


def _unit_of(item) -> str:
    group = item.get_closest_marker("xdist_group")
    if group is not None:
        return "group:" + (group.args[0] if group.args else group.kwargs.get("name", ""))
    return item.nodeid


def pytest_collection_modifyitems(config, items):
    path = Path(__file__).with_name("durations.json")
    costs = json.loads(path.read_text()) if path.exists() else {}
    unit_cost: dict[str, float] = {}
    for item in items:
        unit = _unit_of(item)
        unit_cost[unit] = unit_cost.get(unit, 0.0) + costs.get(item.nodeid, DEFAULT_COST)
    order = {id(item): k for k, item in enumerate(items)}
    first = {}
    for item in items:
        first.setdefault(_unit_of(item), order[id(item)])
    # longest unit first; a unit's tests stay together and in their own order
    items.sort(key=lambda it: (-unit_cost[_unit_of(it)], first[_unit_of(it)], order[id(it)]))


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """The documentation blocks tests/test_docs.py does not run, each with its reason (a
    block is never skipped silently), when the session includes that file."""
    args = [str(a) for a in config.args]
    if not any(a.rstrip("/").endswith(("tests", "test_docs.py")) or "test_docs.py::" in a
               or a in (".", str(REPO_ROOT)) for a in args):
        return
    import test_docs

    terminalreporter.section("documentation blocks not run")
    for line in test_docs.not_run():
        terminalreporter.write_line(line)
