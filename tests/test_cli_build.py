"""``spacerobot build`` as a user meets it: no C compiler, ``--no-shim``, stale FMUs.

Run as child processes, so the exit code and what reaches stderr are the user's.
"""
from __future__ import annotations

import os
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
