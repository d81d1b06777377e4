"""The import graph is one-way (docs/design.md, section 1).

Read from the sources with ``ast`` (every ``import`` and ``from ... import``,
including the ones inside functions):
- the FMU packages import nothing of ``orchestrator`` and the controller
  nothing of the plant; the runtime (``fmu_runtime``) imports no model package;
- no file exists twice in the tree (the runtime is staged into each FMU, not copied);
- no module outside ``orchestrator.cli`` imports the CLI;
- the project's modules import each other without cycles;
- ``import orchestrator.cli.main`` (what ``spacerobot --help`` runs) and every
  ``spacerobot COMMAND --help`` load none of the commands' dependencies (numpy, fmpy,
  Dask, matplotlib, libcosim, ...): they load when a command runs.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("fmu_plant", "fmu_controller", "fmu_runtime", "orchestrator")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Project modules imported anywhere in ``path`` (absolute names)."""
    tree = ast.parse(path.read_text(), str(path))
    here = _module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        found.update(n for n in names if n.split(".")[0] in PACKAGES)
    return found


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        targets = set()
        for imp in _imports(path):
            # 'orchestrator.cosim.master.Slave' -> the longest prefix that is a module
            while imp and imp not in modules:
                imp = imp.rpartition(".")[0]
            if imp and imp != name:
                targets.add(imp)
        graph[name] = targets
    return graph


def _without_package_inits(graph):
    """Drop edges to package __init__ modules that only hold a docstring."""
    return {m: {t for t in ts if t not in PACKAGES}
            for m, ts in graph.items()}


def test_fmu_packages_import_no_orchestrator_and_controller_no_plant():
    graph = _graph()
    for mod, targets in graph.items():
        if mod.startswith("fmu_"):
            assert not any(t.startswith("orchestrator") for t in targets), (mod, targets)
        if mod.startswith("fmu_controller"):
            assert not any(t.startswith("fmu_plant") for t in targets), (mod, targets)
        if mod.startswith("fmu_runtime"):
            assert not any(t.startswith(("fmu_plant", "fmu_controller")) for t in targets), \
                (mod, targets)


def test_no_source_file_exists_twice():
    """Every tracked source file is one of its kind: shared code lives in one package."""
    files = subprocess.run(["git", "ls-files", "*.py", "*.c", "*.h"], cwd=REPO, check=True,
                           capture_output=True, text=True).stdout.split()
    seen: dict[bytes, str] = {}
    twice = []
    for name in files:
        data = (REPO / name).read_bytes()
        if len(data.strip()) < 200:                  # empty __init__.py and the like
            continue
        if data in seen:
            twice.append((seen[data], name))
        seen[data] = name
    assert len(files) > 50 and not twice, twice


def test_nothing_below_the_cli_imports_it():
    for mod, targets in _graph().items():
        if not mod.startswith("orchestrator.cli"):
            assert not any(t.startswith("orchestrator.cli") for t in targets), (mod, targets)


def test_no_import_cycles():
    graph = _without_package_inits(_graph())
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node, stack):
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycle.extend(stack[stack.index(nxt):] + [nxt])
                return True
            if state.get(nxt) is None and visit(nxt, stack + [nxt]):
                return True
        state[node] = 2
        return False

    for node in sorted(graph):
        if state.get(node) is None and visit(node, [node]):
            break
    assert not cycle, " -> ".join(cycle)
    assert len(graph) > 30                          # the graph was really read


# what `spacerobot --help` and every `spacerobot COMMAND --help` must not load: the
# sub-commands' dependencies (numpy and fmpy included: parsing needs neither, and they are
# most of a command's start-up), imported only when a command runs (issue 13); the package
# spacerobot_build itself is stdlib-only (it says where the build folder is), its build
# script imports fmpy
HEAVY = ("numpy", "fmpy", "lxml", "pythonfmu", "dask", "distributed", "matplotlib", "pyarrow",
         "libcosimpy", "ecospy", "sympy", "spacerobot_build.build_fmus", "orchestrator.cosim.master")


def _loaded_after(code: str) -> list[str]:
    probe = (f"import sys\n{code}\n"
             f"print(','.join(k for k in {HEAVY!r} if k in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         cwd=REPO, check=True).stdout.strip()
    return [k for k in out.split(",") if k]


def test_cli_import_loads_no_heavy_dependency():
    assert _loaded_after("import orchestrator.cli.main as m; m.make_parser()") == []


def test_every_command_help_loads_no_heavy_dependency():
    from orchestrator.cli.main import make_parser

    sub = next(a for a in make_parser()._actions if a.dest == "command")
    assert len(sub.choices) >= 10
    for cmd in sub.choices:
        code = ("import contextlib, io, orchestrator.cli.main as m\n"
                "with contextlib.redirect_stdout(io.StringIO()):\n"
                "    try:\n"
                f"        m.main([{cmd!r}, '--help'])\n"
                "    except SystemExit as e:\n"
                "        assert e.code == 0, e.code")
        assert _loaded_after(code) == [], cmd


def test_serial_sweep_code_loads_no_dask():
    # a serial sweep (--workers 0), --dry-run and the worker's per-case code need no Dask:
    # only the cluster path (and the FMU plugin, orchestrator.sweep.plugin) imports it
    loaded = _loaded_after("import orchestrator.sweep.run, orchestrator.sweep.worker")
    assert not {"dask", "distributed", "matplotlib", "pyarrow"} & set(loaded), loaded


def test_reading_and_reporting_a_result_loads_no_fmi_machinery():
    # spacerobot report / plot / animate read a result from disk: numpy, not fmpy
    loaded = _loaded_after("import orchestrator.output.results, orchestrator.output.report, "
                           "orchestrator.analysis.metrics")
    assert not {"fmpy", "lxml", "pythonfmu", "orchestrator.cosim.master"} & set(loaded), loaded
