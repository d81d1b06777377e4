"""Zero set-up in C hosts: in a process without Python the FMUs' shims bring up one
themselves (build/shim_python.h; docs/design.md, "The FMI status shim").

Hosts: the project's own C hosts (tests/fmi2_c_host.c, tests/fmi3_c_host.c and the
closed loop tests/fmi2_c_loop.c), compiled here and run with the environment of
``env -i PATH=/usr/bin:/bin``; the search order (``$SPACEROBOT_PYTHON``, the Python that
built the FMU, ``python3`` on PATH) and every refusal are driven through real
interpreters, a fake one and a venv without numpy. A process that already has Python
(fmpy here, ecospy, libcosimpy) keeps its own.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
from c_host import compile_c_host, compile_c_loop, fmu_without_build_python, run_c_host
from fmpy import read_model_description

from orchestrator.cosim.master import Master
from orchestrator.interop import hosts

#: What ``env -i PATH=/usr/bin:/bin`` leaves a host.
EMPTY_ENV = {"PATH": "/usr/bin:/bin"}
FMUS = [(2, "plant"), (2, "controller"), (3, "plant"), (3, "controller")]
CANDIDATES = ("1. $SPACEROBOT_PYTHON", "2. the Python that built the FMU", "3. python3 on PATH")
INSTALL = "Install Python 3.10 or newer with numpy and a shared libpython"


def without_build_python(folder: Path) -> Path:
    """``folder`` (an unzipped FMU) with resources/build_python.txt naming a Python that
    does not exist, as on a machine other than the one that built the FMU."""
    (folder / "resources" / "build_python.txt").write_text("/nonexistent/bin/python\n")
    return folder


@pytest.fixture(scope="module")
def hosts_c(tmp_path_factory):
    d = tmp_path_factory.mktemp("c_hosts")
    return {2: compile_c_host(d, 2), 3: compile_c_host(d, 3)}


@pytest.fixture(scope="module")
def archives(built_fmus, fmi3_fmus):
    return {2: built_fmus, 3: fmi3_fmus}


def _unzip(fmu: Path, folder: Path, fmi: int) -> dict:
    zipfile.ZipFile(fmu).extractall(folder)
    md = read_model_description(str(fmu))
    model = md.coSimulation.modelIdentifier
    platform = "linux64" if fmi == 2 else "x86_64-linux"
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    return dict(binary=folder / "binaries" / platform / f"{model}.so", guid=md.guid,
                vr=outputs[0].valueReference, folder=folder,
                resources=((folder / "resources").as_uri() if fmi == 2
                           else f"{folder}/resources"))


@pytest.fixture
def unzipped(archives, tmp_path):
    """(fmi, key) -> a fresh unzipped copy of that FMU (tests may change its files)."""
    def get(fmi, key):
        return _unzip(archives[fmi][key], tmp_path / f"fmi{fmi}_{key}", fmi)
    return get


def _run(hosts_c, fmi, fmu, env, n_steps=20, n=1):
    return run_c_host(hosts_c[fmi], fmu["binary"], fmu["guid"], "inst", n_steps, fmu["vr"],
                      [fmu["resources"]] * n, env, timeout=600)


# ---------------------------------------------------------------- the FMUs find a Python
@pytest.mark.parametrize("fmi,key", FMUS)
def test_empty_environment_all_four_fmus_instantiate_step_and_free(hosts_c, unzipped, fmi,
                                                                   key):
    fmu = unzipped(fmi, key)
    run, = _run(hosts_c, fmi, fmu, EMPTY_ENV)
    assert run["instantiated"], run["log"]
    assert set(run["status"].values()) == {0}, run
    assert not run["log"], run["log"]               # no warning: the first candidate worked
    assert run["libpython"] == 1
    # the same numbers as with the environment `spacerobot env` prints (same interpreter)
    pinned, = _run(hosts_c, fmi, fmu, hosts.c_host_env())
    assert run["value"] == pinned["value"] and np.isfinite(run["value"])


def test_closed_loop_in_a_c_host_equals_the_master_gauss_seidel(built_fmus, tmp_path):
    """The two FMI 2.0 FMUs in one C process without Python (one interpreter for both),
    Gauss-Seidel as our master does it: equal to the master's run to 1e-12."""
    T, H = 1.0, 1e-3
    slaves = hosts.loop_slaves(built_fmus)
    cons = hosts.loop_connections(slaves)
    ref = Master(hosts.loop_slaves(built_fmus), base_step=H).run(
        T, output_interval=H, record=list(hosts.RECORD))
    assert ref.complete, ref.error
    by_name = {s.name: s for s in slaves}
    a, b = by_name[hosts.CONTROLLER], by_name[hosts.PLANT]
    assert a.feedthrough and not b.feedthrough      # the order fmi2_c_loop.c implements
    fmus = {name: _unzip(built_fmus[name], tmp_path / name, 2) for name in (a.name, b.name)}

    def links(src, dst):
        return ",".join(f"{src.vars[c.src_var].valueReference}:"
                        f"{dst.vars[c.dst_var].valueReference}"
                        for c in cons if c.src == src.name and c.dst == dst.name)

    record = {s.name: [r.split(".", 1)[1] for r in hosts.RECORD if r.startswith(s.name + ".")]
              for s in (a, b)}
    exe = compile_c_loop(tmp_path)
    command = [str(exe)]
    for s in (a, b):
        command += [str(fmus[s.name]["binary"]), fmus[s.name]["guid"],
                    fmus[s.name]["resources"]]
    command += [str(round(T / H)), repr(H), links(b, a), links(a, b),
                *(",".join(str(s.vars[v].valueReference) for v in record[s.name])
                  for s in (a, b))]
    proc = subprocess.run(command, capture_output=True, text=True, env=EMPTY_ENV, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert lines[-2:] == ["LIBPYTHON 1", "DONE"]
    rows = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("ROW ")])
    assert rows.shape == (round(T / H) + 1, 1 + len(hosts.RECORD))
    assert np.array_equal(rows[:, 0], ref.time)
    names = [f"{s.name}.{v}" for s in (a, b) for v in record[s.name]]
    worst = max(float(np.max(np.abs(rows[:, 1 + i] - ref.data[n]))) for i, n in enumerate(names))
    assert worst <= 1e-12, worst
    assert np.ptp(ref.data[f"{b.name}.q1"]) > 1e-3   # the loop really moved


# ---------------------------------------------------------------- no usable Python
def _fake_old_python(folder: Path) -> Path:
    folder.mkdir()
    fake = folder / "python3"
    fake.write_text("#!/bin/sh\necho version=3.9.18\necho implementation=cpython\n")
    fake.chmod(0o755)
    return folder


def _venv_without_numpy(folder: Path) -> Path:
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True,
                   capture_output=True, timeout=300)
    return folder / "bin" / "python"


@pytest.fixture(scope="module")
def venv_without_numpy(tmp_path_factory):
    return _venv_without_numpy(tmp_path_factory.mktemp("nonumpy") / "venv")


def _refusal_case(case, tmp_path, venv_without_numpy):
    """(environment, the reason expected in the log for the candidate that case breaks)."""
    nothing = tmp_path / "empty_bin"
    nothing.mkdir()
    if case == "too old":                       # the python3 on PATH is a Python 3.9
        return ({"PATH": str(_fake_old_python(tmp_path / "old_bin"))},
                "3. python3 on PATH {}/python3: refused: is Python 3.9.18; this FMU needs "
                "CPython 3.10 or newer".format(tmp_path / "old_bin"))
    if case == "no numpy":
        return ({"PATH": str(nothing), "SPACEROBOT_PYTHON": str(venv_without_numpy)},
                f"1. $SPACEROBOT_PYTHON {venv_without_numpy}: refused: is Python "
                f"{sys.version_info.major}.{sys.version_info.minor}.{sys.version_info.micro} "
                "without numpy (ModuleNotFoundError: No module named 'numpy')")
    if case == "broken override":
        return ({"PATH": str(nothing), "SPACEROBOT_PYTHON": "/nonexistent/python3"},
                "1. $SPACEROBOT_PYTHON /nonexistent/python3: refused: not an executable file "
                "(No such file or directory)")
    assert case == "none on PATH"
    return {"PATH": str(nothing)}, f"3. python3 on PATH: none (PATH={nothing})"


@pytest.mark.parametrize("case", ["too old", "no numpy", "broken override", "none on PATH"])
@pytest.mark.parametrize("fmi,key", FMUS)
def test_no_usable_python_gives_null_and_says_what_was_tried(hosts_c, unzipped, fmi, key, case,
                                                             tmp_path, venv_without_numpy):
    fmu = unzipped(fmi, key)
    without_build_python(fmu["folder"])
    env, reason = _refusal_case(case, tmp_path, venv_without_numpy)
    runs = _run(hosts_c, fmi, fmu, env, n=2)        # the host exits normally (run_c_host)
    for run in runs:                                # every instantiate answers the same
        assert run["instantiated"] is False and not run["status"], run
        (status, category, message), = run["log"]
        assert (status, category) == (3, "logStatusError")
        assert reason in message, message
        positions = [message.index(c) for c in CANDIDATES]
        assert positions == sorted(positions), message          # tried in this order
        assert "2. the Python that built the FMU /nonexistent/bin/python: refused: not an " \
               "executable file (No such file or directory)" in message
        assert INSTALL in message and "requirements.txt" in message
        assert run["libpython"] == 0                # nothing was loaded into the host


@pytest.mark.parametrize("fmi", [2, 3])
def test_a_refused_override_is_reported_once_and_the_next_candidate_used(hosts_c, unzipped,
                                                                         fmi):
    fmu = unzipped(fmi, "plant")
    first, second = _run(hosts_c, fmi, fmu, dict(EMPTY_ENV, SPACEROBOT_PYTHON="/no/python"),
                         n=2)
    assert first["instantiated"] and second["instantiated"]
    (status, _, message), = first["log"]
    assert status == 1 and "/no/python: refused" in message, message
    assert f"2. the Python that built the FMU {sys.executable}: used" in message
    assert not second["log"]


@pytest.mark.parametrize("fmi", [2, 3])
def test_override_names_the_python_to_use(hosts_c, unzipped, fmi, tmp_path):
    """$SPACEROBOT_PYTHON wins over the Python that built the FMU: a venv with numpy made
    here (its site-packages honoured: numpy comes from this project's environment
    through a .pth file)."""
    fmu = unzipped(fmi, "controller")
    without_build_python(fmu["folder"])
    venv = tmp_path / "venv"
    python = _venv_without_numpy(venv)
    import numpy
    site = next(venv.glob("lib/python*/site-packages"))
    (site / "project.pth").write_text(str(Path(numpy.__file__).parent.parent) + "\n")
    run, = _run(hosts_c, fmi, fmu, {"PATH": "/nonexistent", "SPACEROBOT_PYTHON": str(python)})
    assert run["instantiated"] and set(run["status"].values()) == {0}, run
    pinned, = _run(hosts_c, fmi, fmu, hosts.c_host_env())
    assert run["value"] == pinned["value"]


def _shared_python39() -> Path | None:
    """The libpython of a Python 3.9 on PATH or installed beside this one (pyenv-style)."""
    pythons = [shutil.which("python3.9"),
               *map(str, sorted(Path(sys.base_prefix).parent.glob("3.9*/bin/python3.9")))]
    for python in filter(None, pythons):
        proc = subprocess.run([python, "-c", "import os, sysconfig; print(os.path.join("
                               "sysconfig.get_config_var('LIBDIR'), "
                               "sysconfig.get_config_var('INSTSONAME')))"],
                              capture_output=True, text=True)
        lib = Path(proc.stdout.strip())
        if proc.returncode == 0 and lib.name.startswith("libpython3.9.so") and lib.is_file():
            return lib
    return None


@pytest.mark.parametrize("fmi", [2, 3])
def test_python_too_old_in_the_process_gives_null_not_a_crash(hosts_c, unzipped, fmi):
    """A libpython already in the process (here LD_PRELOAD) is used as it is; if the FMU's
    code cannot be imported there (a Python 3.9), instantiate returns NULL with the Python
    error (pythonfmu3 alone crashed the host). Needs a shared Python 3.9 (pyenv's here)."""
    lib = _shared_python39()
    if lib is None:
        pytest.skip("no shared Python 3.9 on this machine")
    fmu = unzipped(fmi, "plant")
    env = dict(EMPTY_ENV, LD_PRELOAD=str(lib), PYTHONHOME=str(lib.parent.parent),
               PYTHONPATH=hosts.c_host_env()["PYTHONPATH"])
    run, = _run(hosts_c, fmi, fmu, env)
    assert run["instantiated"] is False
    assert any(s >= 3 and ("3.9" in m or "numpy" in m) for s, _, m in run["log"]), run["log"]


# ---------------------------------------------------------------- one interpreter, no leak
def test_several_fmus_in_one_c_process_share_one_interpreter(built_fmus, tmp_path):
    """The FMI 2.0 loop loads plant and controller (two shims, each bringing up a Python
    if none runs): one libpython in the process (test_closed_loop_... checks the numbers)."""
    slaves = hosts.loop_slaves(built_fmus)
    fmus = {s.name: _unzip(built_fmus[s.name], tmp_path / s.name, 2) for s in slaves}
    exe = compile_c_loop(tmp_path)
    a, b = fmus[hosts.CONTROLLER], fmus[hosts.PLANT]
    proc = subprocess.run([str(exe), str(a["binary"]), a["guid"], a["resources"],
                           str(b["binary"]), b["guid"], b["resources"], "3", "1e-3", "", "",
                           str(a["vr"]), str(b["vr"])], capture_output=True, text=True,
                          env=EMPTY_ENV, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert proc.stdout.splitlines()[-2:] == ["LIBPYTHON 1", "DONE"]


@pytest.mark.parametrize("fmi", [2, 3])
def test_a_thousand_instantiate_free_cycles_grow_memory_by_less_than_5_mb(hosts_c, unzipped,
                                                                          fmi):
    fmu = unzipped(fmi, "plant")
    runs = _run(hosts_c, fmi, fmu, EMPTY_ENV, n_steps=1, n=1000)
    assert all(r["instantiated"] and set(r["status"].values()) == {0} for r in runs)
    growth_mb = (runs[-1]["rss_kb"] - runs[0]["rss_kb"]) / 1024
    assert growth_mb < 5, [r["rss_kb"] for r in runs[::100]]


@pytest.mark.parametrize("fmi", [2, 3])
def test_process_exit_is_clean_under_valgrind_with_no_environment(hosts_c, archives, fmi,
                                                                  tmp_path):
    """As tests/test_build.py's exit-time check, with the interpreter the shim brought up:
    valgrind reports no invalid access in the shims' or pythonfmu's exit path."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind is not installed")
    import compileall
    fmu = _unzip(archives[fmi]["plant"], tmp_path / "fmu", fmi)
    assert compileall.compile_dir(str(fmu["folder"] / "resources"), quiet=1)
    report = tmp_path / "valgrind.txt"
    run, = run_c_host(hosts_c[fmi], fmu["binary"], fmu["guid"], "plant", 10, fmu["vr"],
                      [fmu["resources"]], EMPTY_ENV,
                      user=[valgrind, "--error-limit=no", "--undef-value-errors=no",
                            "--vex-guest-chase=no", "--leak-check=no",
                            f"--log-file={report}"], timeout=900)
    assert run["instantiated"] and set(run["status"].values()) == {0}, run
    text = report.read_text()
    assert "ERROR SUMMARY" in text
    for frame in ("finalizePythonInterpreter", "shim_python", "status_shim", "fmi2Instantiate",
                  "fmi3Instantiate", "fmi3InstantiateCoSimulation"):
        assert frame not in text, text[-4000:]


# ---------------------------------------------------------------- hosts with Python
def _tripwire_env(tmp_path: Path) -> tuple[dict, Path]:
    """An environment in which every candidate the shim could try is a script that leaves
    a mark when run ($SPACEROBOT_PYTHON and the first python3 on PATH), and the mark."""
    mark = tmp_path / "a_candidate_was_run"
    folder = tmp_path / "tripwire_bin"
    folder.mkdir()
    script = folder / "python3"
    script.write_text(f"#!/bin/sh\ntouch '{mark}'\n")
    script.chmod(0o755)
    return (dict(os.environ, PATH=f"{folder}{os.pathsep}{os.environ.get('PATH', '')}",
                 SPACEROBOT_PYTHON=str(script)), mark)


def test_a_python_host_keeps_its_own_interpreter(built_fmus, fmi3_fmus, hosts_c, tmp_path):
    """fmpy in a Python process: the FMUs run in that interpreter; the shim tries no
    candidate (each would leave a mark; the build Python does not exist) and no second
    libpython is loaded."""
    poisoned = {}
    for fmi, fmus in ((2, built_fmus), (3, fmi3_fmus)):
        for key, fmu in fmus.items():
            poisoned[f"{fmi}{key}"] = str(fmu_without_build_python(
                fmu, tmp_path / f"{fmi}_{fmu.name}"))
    script = textwrap.dedent("""
        import json, sys
        from fmpy import simulate_fmu
        def libpythons():
            with open("/proc/self/maps") as f:
                return sorted({ln.split()[-1] for ln in f if "/libpython" in ln})
        before = libpythons()
        out = {}
        for name, path in json.loads(sys.argv[1]).items():
            r = simulate_fmu(path, stop_time=0.01, step_size=1e-3, output_interval=1e-3)
            out[name] = len(r)
        out["before"], out["after"] = before, libpythons()
        print(json.dumps(out))
    """)
    env, mark = _tripwire_env(tmp_path)
    import json
    proc = subprocess.run([sys.executable, "-c", script, json.dumps(poisoned)],
                          capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.splitlines()[-1])
    assert all(out[name] == 11 for name in poisoned), out
    assert out["after"] == out["before"], out
    assert not mark.exists()
    # the control: a C host in that environment does try them
    fmu = _unzip(Path(poisoned["2plant"]), tmp_path / "control", 2)
    run, = _run(hosts_c, 2, fmu, env)
    assert run["instantiated"] is False and mark.exists()


@pytest.mark.parametrize("tool", ["ecos", "libcosim"])
def test_python_hosts_ecospy_and_libcosimpy_keep_their_interpreter(built_fmus, tmp_path, tool):
    """The same through ecospy and libcosimpy (from an SSP of FMUs whose build Python does
    not exist; every other candidate leaves a mark when run)."""
    from orchestrator.interop import ssp
    fmus = {k: fmu_without_build_python(f, tmp_path / f.name) for k, f in built_fmus.items()}
    archive = ssp.export_ssp(tmp_path / "loop.ssp", None, stop_time=0.05, step=1e-3, fmus=fmus)
    call = ("hosts.run_ecos(ssp=sys.argv[1], stop_time=0.05, step=1e-3)" if tool == "ecos"
            else "hosts.run_libcosim(ssp=sys.argv[1], stop_time=0.05, step=1e-3)")
    script = ("import sys\nfrom orchestrator.interop import hosts\n"
              f"r = {call}\nprint('ROWS', len(r.time), r.complete)\n")
    env, mark = _tripwire_env(tmp_path)
    proc = subprocess.run([sys.executable, "-c", script, str(archive)], capture_output=True,
                          text=True, timeout=600, cwd=Path(__file__).resolve().parent.parent,
                          env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows, complete = proc.stdout.split()[-2:]
    assert complete == "True" and int(rows) >= 50, proc.stdout[-2000:]
    assert not mark.exists()
