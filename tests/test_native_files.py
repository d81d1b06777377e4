"""No native file is trusted blindly (issue 25): kernels, the master's stepping loop, the
status shims, and the compilers that make them.

Every compiled file carries its SHA-256 (an FMU: ``resources/native.sha256``; the kernel
cache: ``<entry>.sha256``) and is checked before it is loaded (``fmu_runtime.native``);
compiles have a time limit and their output is verified (a whole ELF shared object of
this machine, exporting what it is for, loading in a child process); the FMU is written
under a name of its own and renamed into place. The cases are those a hostile user meets:
truncated, emptied, altered and foreign files, compilers that hang, write garbage, write
a truncated or an empty library or one that crashes when loaded, and two builds at once.
They run ``spacerobot`` as child processes (tests/test_bad_input.py style), each with its
own kernel cache (``XDG_CACHE_HOME``).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from fmu_runtime import native

SPACEROBOT = str(Path(sys.executable).with_name("spacerobot"))
KERNEL = f"_kernel{native.EXT_SUFFIX}"


def run(*args, env=None, timeout=600):
    r = subprocess.run([SPACEROBOT, *map(str, args)], capture_output=True, text=True,
                       timeout=timeout, env={**os.environ, **(env or {})})
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr[-3000:]
    assert r.returncode >= 0, f"killed by signal {-r.returncode}: {r.stderr[-2000:]}"
    return r


def simulate(build_dir, out, name, *extra, env=None):
    return run("simulate", "--stop-time", "0.2", "--build-dir", build_dir, "--out", out,
               "--name", name, *extra, env=env)


def warnings_of(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "warning" in line.lower()]


@pytest.fixture(scope="module")
def reference(built_fmus, tmp_path_factory):
    """The CSV of the 0.2 s run with the good FMUs (the compiled loop, a fresh cache)."""
    out = tmp_path_factory.mktemp("reference")
    r = simulate(built_fmus["plant"].parent, out, "ref",
                 env={"XDG_CACHE_HOME": str(out / "cache")})
    assert r.returncode == 0 and warnings_of(r.stderr) == [], r.stderr
    return (out / "ref.csv").read_bytes()


def cache_entries(cache: Path, suffix=native.EXT_SUFFIX) -> list[Path]:
    return sorted((cache / "spacerobot" / "kernels").glob(f"*{suffix}"))


# ================================================================ the kernel cache
def test_a_truncated_cached_stepping_loop_warns_once_and_is_compiled_again(built_fmus, tmp_path,
                                                                          reference):
    """Truncated to 7,000 bytes, the master's compiled loop in the cache used to kill
    simulate with SIGBUS (exit 135, nothing written). Now its SHA-256 (the sidecar) is
    checked before it is opened: one warning line, the entry compiled again, the run
    complete with the same CSV; the next run uses the new entry without a word."""
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    build_dir = built_fmus["plant"].parent
    assert simulate(build_dir, tmp_path, "first", env=env).returncode == 0
    entry, = cache_entries(tmp_path / "cache")
    assert native.sidecar(entry).read_text().strip() == native.sha256_hex(entry.read_bytes())
    good = entry.read_bytes()
    entry.write_bytes(good[:7000])
    r = simulate(build_dir, tmp_path, "damaged", env=env)
    assert r.returncode == 0, r.stderr
    warning, = warnings_of(r.stderr)
    assert "SHA-256" in warning and entry.name in warning and "compiled again" in warning
    assert (tmp_path / "damaged.csv").read_bytes() == reference
    assert entry.read_bytes() == good                      # the same compile, verified again
    r = simulate(build_dir, tmp_path, "again", env=env)
    assert r.returncode == 0 and warnings_of(r.stderr) == [], r.stderr


def test_a_truncated_cached_kernel_does_not_break_later_builds(tmp_path):
    """A truncated kernel in the cache used to make every later build fail with an empty
    reason (pythonfmu's child process died loading it) until the cache was cleared by
    hand. Now the build compiles the entry again (one warning) and ships a kernel that
    matches its manifest."""
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    assert run("build", "--out", tmp_path / "a", env=env).returncode == 0
    entries = [e for e in cache_entries(tmp_path / "cache") if e.name.startswith("fmu_")]
    assert len(entries) == 2
    for entry in entries:
        entry.write_bytes(entry.read_bytes()[:7000])
    r = run("build", "--out", tmp_path / "b", env=env)
    assert r.returncode == 0, r.stderr
    assert sum("SHA-256" in line for line in r.stderr.splitlines()) == 2, r.stderr
    for entry in entries:
        assert native.library_problem(entry, native.sidecar(entry).read_text().strip(),
                                      ["PyInit__kernel"]) is None
    for fmu in (tmp_path / "b").glob("*.fmu"):
        with zipfile.ZipFile(fmu) as z:
            manifest = native.parse_manifest(z.read("resources/native.sha256").decode())
            kernels = [n for n in z.namelist() if n.endswith(KERNEL)]
            assert kernels and all(manifest[n] == native.sha256_hex(z.read(n)) for n in kernels)


# ================================================================ the kernels in an FMU
def _damaged_copy(good: Path, out: Path, kind: str, other: Path | None = None) -> Path:
    """``good`` with its kernel (or its shim, or its manifest) damaged as ``kind`` says."""
    foreign = None
    if kind == "foreign":                            # the other FMU's kernel in its place
        with zipfile.ZipFile(other) as z:
            foreign = next(z.read(n) for n in z.namelist() if n.endswith(KERNEL))
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename.endswith(KERNEL):
                if kind == "truncated":
                    data = data[:7000]
                elif kind == "empty":
                    data = b""
                elif kind == "altered":              # same size, still a whole ELF file
                    middle = len(data) // 2
                    data = data[:middle] + bytes(b ^ 0xFF for b in data[middle:middle + 64]) \
                        + data[middle + 64:]
                elif kind == "foreign":
                    data = foreign
            if kind == "unlisted" and item.filename == "resources/native.sha256":
                data = b"".join(line + b"\n" for line in data.splitlines()
                                if not line.endswith(KERNEL.encode()))
            if kind == "shim_altered" and item.filename.endswith(f"/{good.stem}.so"):
                middle = len(data) // 2
                data = data[:middle] + bytes(64) + data[middle + 64:]
            z.writestr(item, data)
    return out


_KERNELS_USED = """\
import json, sys
from orchestrator.cosim.system import Scenario, run_scenario
r = run_scenario(Scenario(stop_time=0.05), sys.argv[1], fmus={'plant': sys.argv[2],
                 'controller': sys.argv[3]})
assert r.complete, r.error
out = {}
for name, module in list(sys.modules.items()):
    if name.startswith('fmu_plant_') and name.endswith('.dynamics'):
        native = sys.modules[name.split('.')[0].replace('fmu_plant_', 'fmu_runtime_') + '.native']
        out = {'kernel': module._KERNEL is not None, 'problem': native.PROBLEMS.get(name.split('.')[0])}
print(json.dumps(out))
"""


@pytest.mark.parametrize("kind", ["truncated", "empty", "altered", "foreign", "unlisted"])
def test_a_damaged_kernel_in_an_fmu_runs_python_and_validate_reports_it(built_fmus, tmp_path,
                                                                        reference, kind):
    """Whatever happened to the plant FMU's kernel (cut to 7,000 bytes, emptied, altered in
    place, replaced by another kernel, or no longer listed in the manifest), it is not
    loaded: the FMU runs its Python code (the same CSV), its runtime says why, and
    ``validate`` names the file (it said "0 problems" before)."""
    build_dir = tmp_path / "build"
    build_dir.mkdir()
    shutil.copy(built_fmus["controller"], build_dir)
    plant = _damaged_copy(built_fmus["plant"], build_dir / built_fmus["plant"].name, kind,
                          built_fmus["controller"])
    r = simulate(built_fmus["plant"].parent, tmp_path, kind, "--plant-fmu", plant)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / f"{kind}.csv").read_bytes() == reference
    probe = subprocess.run([sys.executable, "-c", _KERNELS_USED, str(build_dir), str(plant),
                            str(built_fmus["controller"])], capture_output=True, text=True,
                           timeout=300)
    assert probe.returncode == 0, probe.stderr[-3000:]
    used = json.loads(probe.stdout)
    assert used["kernel"] is False
    assert KERNEL in used["problem"]
    assert ("has no SHA-256" if kind == "unlisted" else "does not match") in used["problem"]
    v = run("validate", "--build-dir", build_dir)
    assert v.returncode == 1, v.stdout + v.stderr
    assert "controller: FlexJointController.fmu: 0 problem(s)" in v.stdout
    problems = [line for line in v.stdout.splitlines() if line.startswith("  - ")]
    assert problems and all(KERNEL in line for line in problems), v.stdout
    assert ("does not list" if kind == "unlisted" else "does not match its SHA-256") in v.stdout


def test_a_truncated_kernel_in_an_fmi3_fmu_runs_python(fmi3_fmus, tmp_path):
    build_dir = tmp_path / "build" / "fmi3"
    build_dir.mkdir(parents=True)
    shutil.copy(fmi3_fmus["controller"], build_dir)
    good = fmi3_fmus["plant"].parent.parent
    r = simulate(good, tmp_path, "good", "--fmi", "3")
    assert r.returncode == 0, r.stderr
    plant = _damaged_copy(fmi3_fmus["plant"], build_dir / fmi3_fmus["plant"].name, "truncated")
    r = simulate(good, tmp_path, "truncated", "--fmi", "3", "--plant-fmu", plant)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "truncated.csv").read_bytes() == (tmp_path / "good.csv").read_bytes()
    v = run("validate", "--build-dir", build_dir.parent, "--fmi", "3")
    assert v.returncode == 1 and "does not match its SHA-256" in v.stdout, v.stdout


def test_an_altered_shim_is_refused_before_the_run(built_fmus, tmp_path):
    """A status shim changed in place (still a whole ELF file) does not match the manifest:
    the run is refused before anything loads it (exit 2, naming the file)."""
    build_dir = tmp_path / "build"
    build_dir.mkdir()
    shutil.copy(built_fmus["controller"], build_dir)
    plant = _damaged_copy(built_fmus["plant"], build_dir / built_fmus["plant"].name,
                          "shim_altered")
    r = simulate(built_fmus["plant"].parent, tmp_path, "x", "--plant-fmu", plant)
    assert r.returncode == 2, r.stderr
    assert "binaries/linux64/SpaceRobotPlant.so does not match its SHA-256" in r.stderr
    assert not (tmp_path / "x.csv").exists()
    v = run("validate", "--build-dir", build_dir)
    assert v.returncode == 1 and "SpaceRobotPlant.so does not match" in v.stdout, v.stdout


def test_no_truncation_or_alteration_of_a_library_passes_the_checks(built_fmus, tmp_path):
    """The class, not the example: every truncation point of the shim (in steps) and
    altered bytes anywhere fail :func:`native.library_problem` (SHA-256, then the ELF
    checks alone), and the checks never raise on what they read."""
    with zipfile.ZipFile(built_fmus["plant"]) as z:
        data = z.read("binaries/linux64/SpaceRobotPlant.so")
    digest = native.sha256_hex(data)
    target = tmp_path / "lib.so"
    for size in [*range(0, len(data), 997), len(data) - 1]:
        target.write_bytes(data[:size])
        assert native.library_problem(target, digest) is not None, size
        assert native.elf_problem(data[:size]) is not None, size
        native.elf_exports(data[:size])
    for at in range(0, len(data), len(data) // 50):
        target.write_bytes(data[:at] + bytes([data[at] ^ 1]) + data[at + 1:])
        assert "does not match" in native.library_problem(target, digest)
    target.write_bytes(data)
    assert native.library_problem(target, digest) is None


# ================================================================ compilers that misbehave
COMPILERS = {
    # sleeps with a child of its own: the whole process group must go
    "hangs": ("#!/bin/sh\necho $$ > \"$MARKER\"\nsleep 1000 &\nwait\n", "did not finish within"),
    "writes_garbage": ("#!/bin/sh\nwhile [ $# -gt 0 ]; do [ \"$1\" = -o ] && "
                       "head -c 30000 /dev/urandom > \"$2\"; shift; done\nexit 0\n",
                       "is not a whole shared library"),
    "writes_a_truncated_library": ("#!/bin/sh\ncc \"$@\" || exit 1\nwhile [ $# -gt 0 ]; do "
                                   "[ \"$1\" = -o ] && truncate -s 7000 \"$2\"; shift; done\n",
                                   "is not a whole shared library"),
    "writes_an_empty_library": ("#!/bin/sh\nwhile [ $# -gt 0 ]; do [ \"$1\" = -o ] && out=$2; "
                                "shift; done\necho 'int nothing;' > \"$MARKER.c\"\n"
                                "exec cc -shared -fPIC -o \"$out\" \"$MARKER.c\"\n",
                                "does not export"),
    "writes_a_library_that_crashes": (
        "#!/bin/sh\ncc \"$@\" -x c \"$CRASH_SOURCE\"\n", "does not load"),
}
CRASH_SOURCE = textwrap.dedent("""\
    #include <signal.h>
    __attribute__((constructor)) static void crash(void) { raise(SIGSEGV); }
    """)


@pytest.fixture
def compiler(tmp_path):
    def make(kind: str) -> dict:
        script, _ = COMPILERS[kind]
        cc = tmp_path / f"cc_{kind}"
        cc.write_text(script)
        cc.chmod(0o755)
        crash = tmp_path / "crash.c"
        crash.write_text(CRASH_SOURCE)
        return {"CC": str(cc), "MARKER": str(tmp_path / "cc.pid"), "CRASH_SOURCE": str(crash),
                "SPACEROBOT_CC_TIMEOUT": "5", "XDG_CACHE_HOME": str(tmp_path / "cache")}
    return make


def _process_gone(marker: Path) -> None:
    """No live process is left in the process group of the compiler that wrote ``marker``
    (zombies, which only wait for their parent to collect them, do not count)."""
    if not marker.exists():
        return
    group = int(marker.read_text())
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == group and fields[0] != "Z":
            alive.append(stat.parent.name)
    assert alive == [], f"processes of the compiler's group {group} still run: {alive}"


@pytest.mark.parametrize("kind", list(COMPILERS))
def test_a_misbehaving_compiler_fails_the_build_with_its_reason(tmp_path, compiler, kind):
    """``spacerobot build`` with such a ``CC`` used to hang forever or report "built" for a
    shim of random bytes. Now: exit 2 naming what is wrong with the compile, nothing
    written into the output folder, the compiler's processes stopped."""
    env = compiler(kind)
    out = tmp_path / "out"
    r = run("build", "--out", out, env=env, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "FMI status shim" in r.stderr and COMPILERS[kind][1] in r.stderr, r.stderr
    assert not out.exists() or not list(out.iterdir())
    _process_gone(Path(env["MARKER"]))


@pytest.mark.parametrize("kind", list(COMPILERS))
def test_a_misbehaving_compiler_makes_simulate_fall_back(built_fmus, tmp_path, reference,
                                                         compiler, kind):
    """With an empty cache ``simulate`` compiles its stepping loop: whatever the compiler
    does, the run completes with the Python loop (the same CSV) and one warning line that
    says why, and no entry is left in the cache."""
    env = compiler(kind)
    r = simulate(built_fmus["plant"].parent, tmp_path, "run", env=env)
    assert r.returncode == 0, r.stderr
    warning, = warnings_of(r.stderr)
    assert "stepping loop" in warning and COMPILERS[kind][1] in warning, warning
    assert (tmp_path / "run.csv").read_bytes() == reference
    assert cache_entries(tmp_path / "cache") == []
    assert cache_entries(tmp_path / "cache", "") == []     # no partial file either
    _process_gone(Path(env["MARKER"]))


def test_a_bad_time_limit_is_a_usage_error(tmp_path):
    r = run("build", "--out", tmp_path, env={"SPACEROBOT_CC_TIMEOUT": "soon"})
    assert r.returncode == 2 and "SPACEROBOT_CC_TIMEOUT='soon'" in r.stderr, r.stderr


def test_a_cc_that_is_no_command_is_a_usage_error(tmp_path):
    r = run("build", "--out", tmp_path, env={"CC": "cc '-O2"})
    assert r.returncode == 2 and "CC=" in r.stderr and "cannot be read" in r.stderr, r.stderr


# ================================================================ concurrent builds
def test_two_builds_into_one_folder_at_once_both_succeed(tmp_path):
    """Two ``spacerobot build --out X`` at once used to fail one time in three (both wrote
    ``.SpaceRobotPlant.fmu.partial``). Each build now writes a file of its own and renames
    it into place: both succeed, every time, and leave whole FMUs and no partial file."""
    out = tmp_path / "out"
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    for attempt in range(3):
        procs = [subprocess.Popen([SPACEROBOT, "build", "--out", str(out)], env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for _ in range(2)]
        results = [(p.wait(timeout=600), *p.communicate()) for p in procs]
        for rc, stdout, stderr in results:
            assert rc == 0, f"attempt {attempt}: {stderr[-2000:]}"
            assert stdout.count("built ") == 2
        assert sorted(p.name for p in out.iterdir()) == ["FlexJointController.fmu",
                                                          "SpaceRobotPlant.fmu"]
        for fmu in out.iterdir():
            with zipfile.ZipFile(fmu) as z:
                assert z.testzip() is None
                manifest = native.parse_manifest(z.read("resources/native.sha256").decode())
                assert manifest and all(native.sha256_hex(z.read(n)) == d
                                        for n, d in manifest.items())
