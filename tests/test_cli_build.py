"""``spacerobot build`` as a user meets it: no C compiler, ``--no-shim``, stale FMUs.

Run as child processes, so the exit code and what reaches stderr are the user's.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from orchestrator import fmus

CLI = [sys.executable, "-m", "orchestrator.cli"]


def _run(args, **env):
    return subprocess.run(CLI + args, capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, **env))


def test_build_without_a_compiler_is_one_line_and_names_no_shim(tmp_path):
    p = _run(["build", "--out", str(tmp_path)], CC="no-such-cc")
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert "no C compiler found" in lines[0] and "--no-shim" in lines[0]
    assert not list(tmp_path.glob("*.fmu"))


def test_build_no_shim_works_without_a_compiler(tmp_path):
    p = _run(["build", "--out", str(tmp_path), "--no-shim"], CC="no-such-cc")
    assert p.returncode == 0, p.stderr
    for name in ("SpaceRobotPlant", "FlexJointController"):
        with zipfile.ZipFile(tmp_path / f"{name}.fmu") as z:
            libs = [n for n in z.namelist() if n.startswith("binaries/linux64/")]
        # pythonfmu's library alone, under the model's name: no shim next to it
        assert libs == [f"binaries/linux64/{name}.so"], libs


def test_every_build_input_makes_the_fmus_stale(tmp_path, monkeypatch):
    """ensure_built rebuilds when the FMU packages, the build script or the shim's C source
    are newer than the FMUs (it used to watch the packages only). Run on a copy of the
    build inputs, so that touching one changes nothing in the checkout."""
    repo = tmp_path / "repo"
    for folder in ("fmu_plant", "fmu_controller", "fmu_runtime", "build"):
        shutil.copytree(fmus.REPO / folder, repo / folder,
                        ignore=shutil.ignore_patterns("*.fmu", "__pycache__"))
    monkeypatch.setattr(fmus, "REPO", repo)
    built = []
    monkeypatch.setattr("spacerobot_build.build_fmus.build_all",
                        lambda out, **kw: built.append(Path(out)))
    out = tmp_path / "fmus"
    out.mkdir()
    names = {p.relative_to(repo).as_posix() for p in fmus.build_inputs()}
    assert {"build/build_fmus.py", "build/stage.py", "build/fmi2_status_shim.c",
            "fmu_plant/dynamics.py", "fmu_controller/laws.py", "fmu_runtime/native.py",
            "fmu_plant/_kernel.c"} <= names
    newest = max(p.stat().st_mtime for p in fmus.build_inputs())
    for touched in ("build/fmi2_status_shim.c", "build/build_fmus.py", "build/shim.py",
                    "fmu_plant/interface.py", "fmu_runtime/native.py", "fmu_controller/_kernel.c"):
        for p in fmus.fmu_paths(out).values():          # FMUs newer than every input
            p.write_bytes(b"")
            os.utime(p, (newest + 10, newest + 10))
        built.clear()
        fmus.ensure_built(out)
        assert built == [], touched
        newest += 20
        os.utime(repo / touched, (newest, newest))      # one input changes
        fmus.ensure_built(out)
        assert built == [out], touched


def _source_copy(dest: Path) -> Path:
    """The files a wheel is built from, copied (so that setuptools' build/lib and
    build/bdist.* land in the copy, not in this checkout's build/)."""
    repo = fmus.REPO
    dest.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(repo / name, dest / name)
    text = (repo / "pyproject.toml").read_text()
    listed = re.search(r"^packages\s*=\s*\[(.*?)\]", text, re.S | re.M).group(1)
    tops = {name.split(".")[0] for name in re.findall(r'"([^"]+)"', listed)}
    for folder in sorted(tops - {"spacerobot_build"}):     # that one is build/ (below)
        shutil.copytree(repo / folder, dest / folder,
                        ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.fmu"))
    (dest / "build").mkdir()
    for pattern in ("*.py", "*.c", "*.h"):
        for p in (repo / "build").glob(pattern):
            shutil.copy(p, dest / "build" / p.name)
    return dest


def test_installed_non_editable_builds_into_the_working_folder(tmp_path):
    """`pip install .` (not -e) into a fresh venv, then `spacerobot simulate` from an empty
    folder: the FMUs are built into ./build there (README "Install"), nothing into
    site-packages; --build-dir puts them elsewhere."""
    uv = shutil.which("uv", path=str(Path(sys.executable).parent)) or shutil.which("uv")
    assert uv is not None, "uv is installed by the README's test command"
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    src = _source_copy(tmp_path / "src")
    r = subprocess.run([uv, "pip", "install", "-q", "--python", str(venv / "bin" / "python"),
                        str(src)], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    site = next(venv.glob("lib/python*/site-packages"))
    assert (site / "orchestrator" / "fmus.py").is_file()          # installed, not linked
    assert (site / "spacerobot_build" / "fmi2_status_shim.c").is_file()
    work = tmp_path / "empty"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    spacerobot = str(venv / "bin" / "spacerobot")
    r = subprocess.run([spacerobot, "simulate", "--stop-time", "0.05"], cwd=work, env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert sorted(p.name for p in (work / "build").iterdir()) == \
        ["FlexJointController.fmu", "SpaceRobotPlant.fmu"]
    assert "building the FMI 2.0 FMUs into build (missing)" in r.stderr
    with zipfile.ZipFile(work / "build" / "SpaceRobotPlant.fmu") as z:    # as a checkout's
        assert any("/_kernel." in n for n in z.namelist()), "no compiled kernel"
    assert "wrote results/run.csv and results/run.json" in r.stdout
    assert not (site / "build").exists() and not list(site.rglob("*.fmu"))
    other = tmp_path / "fmus"
    r = subprocess.run([spacerobot, "build", "--out", str(other)], cwd=work, env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (other / "SpaceRobotPlant.fmu").is_file()
    r = subprocess.run([spacerobot, "build", "--help"], cwd=work, env=env, capture_output=True,
                       text=True, timeout=60)
    assert "(default: build)" in r.stdout
