"""Builds of the real FMUs that a stranger can trust (issue 9).

* Two builds that differ in a default (or in code) run side by side in one
  process, each with its own code: results identical to running alone.
* The GUID is derived from the content (same sources, same GUID) and a wrong
  GUID is refused.
* Archive entries are regular files, 0644 (0755 for shared libraries), and the
  FMU unzipped by root runs for another user.
* The shim needs no glibc symbol newer than 2.17.
* The FMU says what it needs (externalDependencies.txt, requirements.txt,
  index.html), and ``pythonfmu deploy`` works with it.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import stat
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from html.parser import HTMLParser
from pathlib import Path

import pytest
from c_host import compile_c_host, run_c_host
from fmpy import extract, read_model_description
from fmpy.validation import validate_fmu
from fmu_host import FmuHost

from orchestrator.interop.hosts import c_host_env
from spacerobot_build import build_fmus, docs, stage, table

REPO = Path(__file__).resolve().parent.parent

# package -> (file, text in the default table, text of the variant, variable, default, variant)
VARIANTS = {
    "plant": ("fmu_plant", '_par("Jm1", "kg.m2", "Rotor 1 inertia (Jtheta)", 0.5, gt=0.0)',
              '_par("Jm1", "kg.m2", "Rotor 1 inertia (Jtheta)", 0.8, gt=0.0)', "Jm1", 0.5, 0.8),
    "controller": ("fmu_controller", '"(docs/design.md, section 8)", 3.0, ge=0.0)',
                   '"(docs/design.md, section 8)", 5.0, ge=0.0)', "K1", 3.0, 5.0),
}


# pytest-xdist (--dist loadgroup): the variant FMUs (module fixture) are built once.
pytestmark = pytest.mark.xdist_group("fmu_builds")


@pytest.fixture(scope="module")
def variants(tmp_path_factory):
    """Per FMU: a build of a copy of the package with one default changed."""
    out = {}
    for key, (package, old, new, *_rest) in VARIANTS.items():
        src = tmp_path_factory.mktemp(f"variant_{key}") / package
        shutil.copytree(REPO / package, src, ignore=shutil.ignore_patterns("__pycache__"))
        table = (src / "interface.py").read_text()
        assert table.count(old) == 1, f"{package}/interface.py changed: update VARIANTS"
        (src / "interface.py").write_text(table.replace(old, new))
        out[key] = build_fmus.build_fmu(src, tmp_path_factory.mktemp(f"variant_{key}_fmu"))
    return out


# A Python host that runs several FMUs in one process, interleaved step by step.
RUN_TOGETHER = textwrap.dedent('''
    import json, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    n_steps, fmus = int(sys.argv[1]), sys.argv[2:]
    slaves = []
    for i, path in enumerate(fmus):
        md = read_model_description(path)
        vrs = {v.name: v.valueReference for v in md.modelVariables}
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"i{i}")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        outs = [v.name for v in md.modelVariables if v.causality == "output"]
        slaves.append((s, vrs, outs))
    rows = [[] for _ in fmus]
    for k in range(n_steps):
        for (s, vrs, outs), row in zip(slaves, rows):
            if "tau1" in vrs and "q1" in outs:                  # the plant: drive it
                s.setReal([vrs["tau1"], vrs["tau2"]], [1.0, -0.5])
            s.doStep(k * 1e-3, 1e-3)
            row.append(s.getReal([vrs[n] for n in outs]))
    for s, _, _ in slaves:
        s.terminate()
        s.freeInstance()
    print(json.dumps(rows))
''')


def _run_together(*fmus, n_steps=200):
    proc = subprocess.run([sys.executable, "-c", RUN_TOGETHER, str(n_steps),
                           *map(str, fmus)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_two_builds_run_side_by_side_with_their_own_code(built_fmus, variants, key):
    default, variant = built_fmus[key], variants[key]
    _, _, _, name, start, changed = VARIANTS[key]
    starts = {}
    for fmu in (default, variant):
        md = read_model_description(str(fmu))
        starts[fmu] = float(next(v.start for v in md.modelVariables if v.name == name))
    assert starts == {default: start, variant: changed}
    alone_default, = _run_together(default)
    alone_variant, = _run_together(variant)
    assert alone_default != alone_variant                 # the variant really differs
    together = _run_together(default, variant)
    assert together == [alone_default, alone_variant]     # bit-identical to running alone
    reverse = _run_together(variant, default)
    assert reverse == [alone_variant, alone_default]


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_guid_and_module_names_derive_from_the_content(built_fmus, variants, key, tmp_path):
    package = VARIANTS[key][0]
    digest = build_fmus.content_digest(package)
    assert build_fmus.content_digest(package) == digest
    md = read_model_description(str(built_fmus[key]))
    again = build_fmus.build_fmu(package, tmp_path)             # same sources, same options
    assert read_model_description(str(again)).guid == md.guid
    other = read_model_description(str(variants[key])).guid
    assert other != md.guid
    with zipfile.ZipFile(built_fmus[key]) as z, zipfile.ZipFile(variants[key]) as zv:
        module = z.read("resources/slavemodule.txt").decode()
        module_variant = zv.read("resources/slavemodule.txt").decode()
        names = z.namelist()
    model = md.coSimulation.modelIdentifier
    assert module == f"{model}_{digest[:12]}" and module_variant != module
    assert f"resources/{package}_{digest[:12]}/interface.py" in names
    assert not [n for n in names if n.startswith(f"resources/{package}/")]
    assert build_fmus.content_digest(package, shim=False) != digest
    assert validate_fmu(str(variants[key])) == []


def test_rename_package_rewrites_names_not_strings():
    source = ('"""Uses fmu_x."""\nimport fmu_x.a as a\nfrom fmu_x import b  # fmu_x\n'
              'from fmu_x.c import d\nimport fmu_xy\nprint("fmu_x", fmu_x.a, my_fmu_x)\n')
    assert stage.rename_package(source, "fmu_x", "fmu_x_1", "t") == (
        '"""Uses fmu_x."""\nimport fmu_x_1.a as a\nfrom fmu_x_1 import b  # fmu_x\n'
        'from fmu_x_1.c import d\nimport fmu_xy\nprint("fmu_x", fmu_x_1.a, my_fmu_x)\n')


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_wrong_guid_is_refused_by_fmpy_host(built_fmus, variants, key, tmp_path):
    md = read_model_description(str(built_fmus[key]))
    other = read_model_description(str(variants[key])).guid
    host = FmuHost(built_fmus[key], tmp_path, "x", guid=other, instantiate=False)
    with pytest.raises(Exception, match="instantiate"):
        host.instantiate()
    messages = [text for _, text in host.messages]
    assert len(messages) == 1 and other in messages[0] and md.guid in messages[0]


# ------------------------------------------------------------------ archive modes

@pytest.mark.parametrize("key", ["plant", "controller"])
def test_archive_entries_are_regular_files_0644_or_0755(built_fmus, key):
    with zipfile.ZipFile(built_fmus[key]) as z:
        for info in z.infolist():
            mode = info.external_attr >> 16
            assert info.create_system == 3 and stat.S_ISREG(mode), info.filename
            expected = 0o755 if info.filename.endswith((".so", ".dll")) else 0o644
            assert stat.S_IMODE(mode) == expected, (info.filename, oct(mode))


def _nobody_env() -> tuple[list[str], dict] | None:
    """A command prefix that runs as user nobody and a C-host environment it can read."""
    setpriv = shutil.which("setpriv")
    if os.geteuid() != 0 or setpriv is None:
        return None
    user = [setpriv, "--reuid=nobody", "--regid=nogroup", "--clear-groups"]

    def readable(env):
        files = [env["LD_PRELOAD"], str(Path(env["PYTHONHOME"]) / "lib"),
                 *env["PYTHONPATH"].split(os.pathsep)]
        return subprocess.run([*user, "sh", "-c", 'for f; do test -r "$f" || exit 1; done',
                               "-", *files]).returncode == 0

    candidates = [c_host_env()]
    # The project's Python may live under /root; a system Python of the same version
    # (with numpy from the project's site-packages, same ABI) is readable by everyone.
    system = shutil.which("python3", path="/usr/bin")
    if system:
        info = subprocess.run([system, "-c", "import sys, sysconfig; print(sys.version_info[:2] "
                               "== tuple(map(int, sys.argv[1].split('.'))), sys.base_prefix, "
                               "sysconfig.get_config_var('LIBDIR'), "
                               "sysconfig.get_config_var('INSTSONAME'))",
                               "{}.{}".format(*sys.version_info[:2])], capture_output=True, text=True)
        same, prefix, libdir, soname = info.stdout.split()
        if same == "True" and Path(libdir, soname).is_file():
            candidates.append(dict(LD_PRELOAD=str(Path(libdir, soname)), PYTHONHOME=prefix,
                                   PYTHONPATH=c_host_env()["PYTHONPATH"]))
    for env in candidates:
        if readable(env):
            return user, env
    return None


def test_fmus_unzipped_by_root_run_as_another_user(built_fmus, tmp_path):
    found = _nobody_env()
    if found is None:
        pytest.skip("needs root, setpriv and a Python (libpython, standard library, numpy) "
                    "that user nobody can read")
    user, env = found
    unzip = shutil.which("unzip")
    if unzip is None:
        pytest.skip("needs the unzip command (it applies the modes stored in the archive)")
    root = Path(tempfile.mkdtemp(prefix="fmu_nobody_"))      # not under root's 0700 tmp
    try:
        root.chmod(0o755)
        exe = compile_c_host(root)
        for key, fmu in built_fmus.items():
            folder = root / key
            subprocess.run([unzip, "-q", str(fmu), "-d", str(folder)], check=True)
            md = read_model_description(str(fmu))
            model = md.coSimulation.modelIdentifier
            vr = next(v.valueReference for v in md.modelVariables if v.causality == "output")
            run, = run_c_host(exe, folder / "binaries" / "linux64" / f"{model}.so", md.guid,
                              "inst", 10, vr, [(folder / "resources").as_uri()],
                              dict(env, TMPDIR=str(root)), user=user)
            assert run["instantiated"], run["log"]
            assert set(run["status"].values()) == {0}, run
            shim = (folder / "binaries" / "linux64" / f"{model}.so").stat()
            assert stat.S_IMODE(shim.st_mode) == 0o755 and shim.st_uid == 0
    finally:
        shutil.rmtree(root)


# ------------------------------------------------------------------ glibc

def _max_versions(library: Path, prefix: str) -> tuple[int, ...]:
    out = subprocess.run(["objdump", "-T", str(library)], capture_output=True, text=True,
                         check=True).stdout
    versions = [tuple(map(int, v.split("."))) for v in re.findall(rf"\b{prefix}_([0-9.]+)", out)]
    return max(versions)


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_shim_needs_at_most_glibc_2_17(built_fmus, key, tmp_path):
    if shutil.which("objdump") is None:
        pytest.skip("needs objdump (binutils)")
    md = read_model_description(str(built_fmus[key]))
    model = md.coSimulation.modelIdentifier
    shim = tmp_path / f"{model}.so"
    inner = tmp_path / f"{model}_pythonfmu.so"
    with zipfile.ZipFile(built_fmus[key]) as z:
        shim.write_bytes(z.read(f"binaries/linux64/{model}.so"))
        inner.write_bytes(z.read(f"binaries/linux64/{model}_pythonfmu.so"))
    assert _max_versions(shim, "GLIBC") <= (2, 17)
    assert "GLIBCXX" not in subprocess.run(["objdump", "-T", str(shim)], capture_output=True,
                                           text=True).stdout
    # What the README and externalDependencies.txt state about pythonfmu's own library
    needs = build_fmus.PYTHONFMU_LIBRARY_NEEDS
    for prefix in ("GLIBC", "GLIBCXX"):
        assert ".".join(map(str, _max_versions(inner, prefix))) == needs[prefix]
    readme = (REPO / "README.md").read_text()
    assert f"glibc {needs['GLIBC']}" in readme and f"GLIBCXX_{needs['GLIBCXX']}" in readme


# ------------------------------------------------------------------ what the FMU needs

class _Tables(HTMLParser):
    """Rows of the tables and the text of <pre> blocks of an HTML page."""

    def __init__(self):
        super().__init__()
        self.rows, self.pre, self._row, self._cell, self._in_pre = [], [], None, None, False

    def handle_starttag(self, tag, attrs):
        if tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = ""
        elif tag == "pre":
            self._in_pre, self.pre = True, [*self.pre, ""]

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self._row.append(self._cell)
            self._cell = None
        elif tag == "tr":
            self.rows.append(self._row)
        elif tag == "pre":
            self._in_pre = False

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data
        if self._in_pre:
            self.pre[-1] += data


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_documentation_lists_every_variable_equation_and_a_working_example(built_fmus, key,
                                                                           tmp_path):
    package = build_fmus.PACKAGES[key]
    interface = build_fmus.load_interface(package)
    with zipfile.ZipFile(built_fmus[key]) as z:
        page = z.read("documentation/index.html").decode()
    parsed = _Tables()
    parsed.feed(page)
    rows = {row[0]: row for row in parsed.rows if len(row) == 7}
    for var in interface.VARIABLES:
        start = table.format_start(var) if "start" in var else ""
        assert rows[var["name"]] == [var["name"], var["causality"], var["variability"],
                                     var["type"], var.get("unit") or "", start,
                                     var["description"]]
    assert len(rows) == len(interface.VARIABLES) + 1                 # + the header
    equations = {row[0]: row[1] for row in parsed.rows if len(row) == 2}
    cited = set().union(*(docs.cited_equations(v["description"])
                          for v in interface.VARIABLES))
    assert cited and {f"({n})" for n in cited} <= set(equations)
    assert equations == {f"({n})": text for n, text in interface.EQUATIONS}
    assert interface.MODEL_DESCRIPTION in page
    example, = parsed.pre
    shutil.copy(built_fmus[key], tmp_path)
    proc = subprocess.run([sys.executable, "-c", example], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().startswith("(1.0")                    # the row at t = 1 s


def test_runtime_requirements_match_pyproject():
    pyproject = (REPO / "pyproject.toml").read_text()
    dependencies = re.search(r"dependencies = \[(.*?)\]", pyproject, re.S).group(1)
    numpy = re.search(r'"(numpy[^"]*)"', dependencies).group(1)
    assert build_fmus.RUNTIME_REQUIREMENTS == (numpy,)
    assert f'requires-python = "{build_fmus.PYTHON_REQUIREMENT}"' in pyproject


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_external_dependencies_and_requirements(built_fmus, key, tmp_path):
    md = read_model_description(str(built_fmus[key]))
    model = md.coSimulation.modelIdentifier
    with zipfile.ZipFile(built_fmus[key]) as z:
        text = z.read("documentation/externalDependencies.txt").decode()
        requirements = z.read("resources/requirements.txt").decode()
    assert requirements.split() == list(build_fmus.RUNTIME_REQUIREMENTS)
    for needed in ("CPython >=3.10", "numpy>=1.24", "LD_PRELOAD", "PYTHONHOME", "PYTHONPATH",
                   "glibc 2.17", f"glibc {build_fmus.PYTHONFMU_LIBRARY_NEEDS['GLIBC']}",
                   f"pythonfmu deploy -f {model}.fmu"):
        assert needed in text, needed
    # The environment lines, run as written, set up a C host that runs the FMU.
    lines = [line.strip() for line in text.splitlines() if line.strip().startswith("export ")]
    assert lines == list(build_fmus.C_HOST_ENVIRONMENT)
    python_dir = str(Path(sys.base_prefix) / "bin")
    shell = subprocess.run(["bash", "-c", "\n".join(lines) + "\nenv -0"], capture_output=True,
                           env={"PATH": f"{python_dir}:/usr/bin:/bin"}, check=True)
    env = dict(item.split("=", 1) for item in shell.stdout.decode().split("\0") if "=" in item)
    folder = Path(extract(str(built_fmus[key]), str(tmp_path / "x")))
    exe = compile_c_host(tmp_path)
    vr = next(v.valueReference for v in md.modelVariables if v.causality == "output")
    run, = run_c_host(exe, folder / "binaries" / "linux64" / f"{model}.so", md.guid, "inst", 5,
                      vr, [(folder / "resources").as_uri()],
                      {k: env[k] for k in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")})
    assert run["instantiated"] and set(run["status"].values()) == {0}, run


def test_pythonfmu_deploy_installs_from_the_fmu(built_fmus):
    """``pythonfmu deploy`` finds resources/requirements.txt (numpy is already installed,
    so pip only checks it and needs no network)."""
    for fmu in built_fmus.values():
        proc = subprocess.run([sys.executable, "-m", "pythonfmu", "deploy", "-f", str(fmu)],
                              capture_output=True, text=True, timeout=300,
                              env=dict(os.environ, PIP_NO_INDEX="1"))
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "Requirement already satisfied: numpy" in proc.stdout
