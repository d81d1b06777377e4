"""Whole commands, as a user times them: this checkout against a baseline commit (default ed0fbbc).

Usage: python benchmarks/bench_commands.py [--baseline ed0fbbc] [--repeats 5]
                                           [--commands paper,simulate] [--check DIR]
                                           [--workdir DIR] [--keep] [--json FILE]

What it does, all in one invocation on one machine:

1. ``git worktree add --detach`` of the baseline commit in a temporary folder (removed at
   the end unless ``--keep``), and byte-compiles both checkouts (a machine that sets
   PYTHONDONTWRITEBYTECODE would otherwise compile every module at every start);
2. runs each command -- ``spacerobot paper`` with its default options (six 20 s cases
   through the FMUs, every figure and report.md) and ``spacerobot simulate`` (the 20 s
   paper case) -- as a fresh process of this Python whose ``sys.path`` starts with the
   checkout, through the checkout's own console-script entry point (so each side is the
   whole stack of its commit, start-up included), into a folder and an FMU build folder
   of each side's own; one run of each side first (it builds that side's FMUs, and is not
   counted), then ``--repeats`` pairs, baseline and current alternately;
3. prints the host (``uname``, CPU model, the processors this process may use, the load
   average before and after), the medians of the wall time and of the CPU time (user +
   system of the process and its children) of each side, the ratio current / baseline of
   the medians and the median and range of the ratios pair by pair;
4. with ``--check DIR``: compares every CSV that this checkout's last ``paper`` wrote with
   the one at the same place in DIR (e.g. a ``spacerobot paper`` output of main), byte
   for byte.
"""
from __future__ import annotations

import argparse
import filecmp
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]

COMMANDS = {
    "paper": ["paper"],
    "simulate": ["simulate"],
}


def _git(*args, cwd=REPO):
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True,
                          text=True).stdout.strip()


def host() -> str:
    """'uname; CPU model; N processors usable' of this machine."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    u = platform.uname()
    return f"{u.system} {u.release} {u.machine}; {model}; {cores} processors usable"


class Side:
    """One checkout: how to start its ``spacerobot``, where its files go."""

    def __init__(self, name: str, checkout: Path, work: Path):
        self.name, self.checkout, self.work = name, checkout, work
        self.out = work / f"out-{name}"
        self.build = work / f"fmus-{name}"
        # the build script is the package 'spacerobot_build' (pyproject: package-dir)
        links = work / f"path-{name}"
        links.mkdir(parents=True, exist_ok=True)
        link = links / "spacerobot_build"
        if not link.exists():
            link.symlink_to(checkout / "build", target_is_directory=True)
        self.path = f"{checkout}{os.pathsep}{links}"
        script = tomllib.loads((checkout / "pyproject.toml").read_text())[
            "project"]["scripts"]["spacerobot"]
        module, _, func = script.partition(":")
        self.launch = [sys.executable, "-c",
                       f"import sys, orchestrator; from {module} import {func} as m; "
                       f"assert orchestrator.__file__.startswith({str(checkout)!r}); "
                       f"sys.exit(m())"]

    def argv(self, command: str) -> list[str]:
        return self.launch + COMMANDS[command] + ["--out", str(self.out / command),
                                                  "--build-dir", str(self.build)]

    def run(self, command: str) -> tuple[float, float]:
        """(wall s, CPU s of the process and its children) of one run."""
        env = dict(os.environ, PYTHONPATH=self.path)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        # from the work folder: ``python -c`` puts the current folder first on sys.path
        r = subprocess.run(self.argv(command), env=env, capture_output=True, text=True,
                           cwd=self.work)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if r.returncode != 0:
            raise SystemExit(f"{self.name}: {' '.join(COMMANDS[command])} exited "
                             f"{r.returncode}: {r.stderr[-2000:]}")
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        return wall, cpu


def check_csvs(out: Path, reference: Path) -> list[str]:
    """Problems: a CSV of ``reference`` missing from ``out`` or different, byte for byte."""
    problems = []
    refs = sorted(reference.rglob("*.csv"))
    if not refs:
        return [f"no CSV in {reference}"]
    for ref in refs:
        mine = out / ref.relative_to(reference)
        if not mine.is_file():
            problems.append(f"{mine}: missing")
        elif not filecmp.cmp(ref, mine, shallow=False):
            problems.append(f"{mine}: differs from {ref}")
    return problems


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="ed0fbbc")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--commands", default="paper,simulate",
                    help=f"comma-separated, of {', '.join(COMMANDS)}")
    ap.add_argument("--check", default=None, metavar="DIR",
                    help="compare this checkout's paper CSVs with those in DIR, byte for byte")
    ap.add_argument("--workdir", default=None, help="folder for the worktree, FMUs and results")
    ap.add_argument("--keep", action="store_true", help="keep the baseline worktree")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    commands = [c.strip() for c in a.commands.split(",") if c.strip()]
    unknown = [c for c in commands if c not in COMMANDS]
    if unknown:
        ap.error(f"unknown command(s) {', '.join(unknown)}")
    work = Path(a.workdir or tempfile.mkdtemp(prefix="bench_commands_"))
    work.mkdir(parents=True, exist_ok=True)
    base_commit = _git("rev-parse", a.baseline)
    base = work / f"baseline-{base_commit[:7]}"
    if not base.exists():
        _git("worktree", "add", "--detach", str(base), base_commit)
    load_before = os.getloadavg()
    times: dict = {}
    try:
        sides = [Side("baseline", base, work), Side("current", REPO, work)]
        for side in sides:
            subprocess.run([sys.executable, "-m", "compileall", "-q", str(side.checkout)],
                           check=True, capture_output=True)
        for command in commands:
            for side in sides:
                side.run(command)                    # builds its FMUs; not counted
            t = times[command] = {s.name: {"wall": [], "cpu": []} for s in sides}
            for _ in range(a.repeats):
                for side in sides:
                    wall, cpu = side.run(command)
                    t[side.name]["wall"].append(wall)
                    t[side.name]["cpu"].append(cpu)
        problems = (check_csvs(sides[1].out / "paper", Path(a.check))
                    if a.check and "paper" in commands else None)
    finally:
        if not a.keep:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=REPO,
                           capture_output=True)
            shutil.rmtree(work / "path-baseline", ignore_errors=True)
    load_after = os.getloadavg()
    head = _git("rev-parse", "--short", "HEAD")
    print(f"host: {host()}; load average {load_before[0]:.2f} before, {load_after[0]:.2f} "
          f"after")
    print(f"whole process, {a.repeats} pairs (baseline {base_commit[:7]} / current {head}, "
          f"alternating, one process per run):")
    summary = {}
    for command, t in times.items():
        print(f"  spacerobot {' '.join(COMMANDS[command])}:")
        for kind in ("wall", "cpu"):
            b, c = t["baseline"][kind], t["current"][kind]
            pairs = [y / x for x, y in zip(b, c)]
            mb, mc = statistics.median(b), statistics.median(c)
            summary[f"{command}.{kind}"] = dict(baseline=mb, current=mc, ratio=mc / mb,
                                                pair_median=statistics.median(pairs))
            print(f"    {kind:4s}: baseline {mb:7.3f} s, current {mc:7.3f} s, ratio "
                  f"{mc / mb:.3f} (1/{mb / mc:.2f}); pair by pair median "
                  f"{statistics.median(pairs):.3f}, {min(pairs):.3f}-{max(pairs):.3f}")
    if problems is not None:
        print(f"  paper CSVs vs {a.check}: " + ("identical" if not problems else
                                                 "; ".join(problems)))
    if a.json:
        Path(a.json).write_text(json.dumps({"host": host(), "load": [load_before, load_after],
                                            "times": times, "summary": summary,
                                            "check": problems}, indent=1))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
