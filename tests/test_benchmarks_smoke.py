"""Every script under benchmarks/ runs, with tiny sizes, and prints what the docs say it prints.

The benchmarks are scripts, not tests: what they measure is not checked here (a timing on a
shared CI machine says nothing). What is checked is that each one still runs against the
code as it is now and exits 0, so that a page that names a benchmark names one that works
(bench_controller.py once crashed with KeyError 'q1' while the README quoted its figures).
Each run is a real child process of the venv's Python, on the session's FMUs where the
script takes them. A new script under benchmarks/ without an entry in SMOKE fails the test.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "benchmarks"

# script -> (arguments, a phrase its output must contain). {fmu2}: the FMI 2.0 build folder
# ({plant}, {controller}: its FMUs), {fmi3}: a folder whose fmi3/ holds the FMI 3.0 FMUs.
SMOKE = {
    "bench_plant.py": (["--fmu", "{plant}", "--repeats", "1", "--steps", "20"], "fmpy set+doStep"),
    "bench_controller.py": (["--fmu", "{controller}", "--repeats", "1", "--steps", "20"],
                            "fmpy"),
    "bench_master.py": (["--build-dir", "{fmu2}", "--repeats", "1", "--stop-time", "0.05"],
                        "ratio"),
    "bench_startup.py": (["--runs", "1"], "median"),
    "bench_sweep.py": (["--build-dir", "{fmu2}", "--cases", "2", "--stop-time", "0.02",
                        "--workers", "1", "--probe", "1"], "overhead share"),
    "compare_me_cs.py": (["--build-dir", "{fmi3}", "--stop-time", "0.02"], "max |plant.q1_ME"),
    # against HEAD itself: the worktree and both builds are the cost of these two
    "bench_vs_baseline.py": (["--baseline", "HEAD", "--repeats", "1", "--stop-time", "0.02",
                              "--workdir", "{tmp}"], "ratio current / baseline"),
    "profile_paper.py": (["--build-dir", "{fmu2}", "--stop-time", "0.05", "--jobs", "2",
                          "--out", "{tmp}"], "the figures (drawing and saving)"),
    "bench_commands.py": (["--baseline", "HEAD", "--repeats", "1", "--commands", "simulate",
                           "--stop-time", "0.02", "--workdir", "{tmp}"], "ratio"),
}


def test_every_benchmark_has_a_smoke_run():
    scripts = sorted(p.name for p in BENCH.glob("*.py"))
    assert scripts == sorted(SMOKE), "benchmarks/ and SMOKE differ: add the new script to SMOKE"


def _git_checkout() -> bool:
    return subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True).returncode == 0


@pytest.mark.parametrize("script", sorted(SMOKE))
def test_benchmark_runs_with_tiny_sizes(script, build_dir_both, tmp_path):
    args, phrase = SMOKE[script]
    if "--baseline" in args and not _git_checkout():
        pytest.fail("the baseline benchmarks need a git checkout (git worktree add)")
    values = {"fmu2": str(build_dir_both), "fmi3": str(build_dir_both),
              "plant": str(build_dir_both / "SpaceRobotPlant.fmu"),
              "controller": str(build_dir_both / "FlexJointController.fmu"),
              "tmp": str(tmp_path / "work")}
    argv = [sys.executable, str(BENCH / script)] + [a.format(**values) for a in args]
    r = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                       env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == 0, f"{' '.join(argv)} exited {r.returncode}:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    assert phrase in r.stdout, r.stdout[-2000:]
