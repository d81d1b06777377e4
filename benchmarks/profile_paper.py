"""Where the time of one ``spacerobot paper`` goes: a timeline of its processes by phase.

Usage: python benchmarks/profile_paper.py [--jobs N] [--stop-time T] [--out DIR]
                                          [--build-dir DIR] [--repeats R]

Runs ``spacerobot paper`` (default options unless given) as a child process whose paper
functions are wrapped to note, in each process (the parent and its forked workers), when
each phase begins and ends and the CPU time the process has used by then: the start-up
(Python, the imports, the FMUs' check and extraction), each case, the parent's matplotlib
import (a thread, while the cases run), each figure, the report, the exit. Prints, per run,
the wall time and the CPU seconds of each phase and the whole process tree (user + system,
of the child and its workers), and with ``--repeats`` the medians. The phases' CPU seconds
are the processes' own accounting; the wrapping adds a few milliseconds.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Runs in the child: wraps the phases, writes one JSON line per event to $PROFILE_EVENTS.
DRIVER = r"""
import json, os, sys, time
EVENTS = open(os.environ["PROFILE_EVENTS"], "a", buffering=1)
T0 = float(os.environ["PROFILE_T0"])
def note(what, name=""):
    EVENTS.write(json.dumps({"t": time.time() - T0, "pid": os.getpid(),
                             "cpu": time.process_time(), "what": what, "name": name}) + "\n")
note("python")
import orchestrator.paper as paper
from orchestrator.cli.main import console
def wrap(owner, attr, what, name_of):
    real = getattr(owner, attr)
    def wrapped(*args, **kwargs):
        note(what + " begin", name_of(*args))
        try:
            return real(*args, **kwargs)
        finally:
            note(what + " end", name_of(*args))
    setattr(owner, attr, wrapped)
wrap(paper.CaseRunner, "__call__", "case", lambda self, case: case[0])
wrap(paper, "draw_figure", "figure", lambda job: paper.figure_path(job).name)
wrap(paper, "_prepare_figures", "matplotlib import", lambda *a: "")
wrap(paper, "stability_section", "report", lambda *a: "stability")
wrap(paper, "write_report", "report", lambda *a: "report.md")
note("imports done")
code = console()
note("main returned")
sys.exit(code)
"""


def run_once(argv: list[str], events: Path) -> dict:
    """One paper run: its events, wall time and the CPU time of its process tree."""
    events.write_text("")
    t0 = time.time()
    env = dict(os.environ, PROFILE_EVENTS=str(events), PROFILE_T0=repr(t0),
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = subprocess.run([sys.executable, "-c", DRIVER, "paper", *argv], env=env,
                       capture_output=True, text=True)
    wall = time.time() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"spacerobot paper exited {r.returncode}: {r.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"events": [json.loads(line) for line in events.read_text().splitlines()],
            "wall": wall, "cpu": cpu}


def phases(run: dict) -> dict:
    """{phase: (wall seconds from the start to its end, CPU seconds)} of one run."""
    ev = run["events"]
    parent = ev[0]["pid"]
    out: dict[str, list[float]] = {}

    def add(phase, cpu, end):
        got = out.setdefault(phase, [0.0, 0.0])
        got[0] = max(got[0], end)
        got[1] += cpu

    first_case = min((e for e in ev if e["what"] == "case begin"), key=lambda e: e["t"])
    parent_cpu_at_cases = max((e["cpu"] for e in ev if e["pid"] == parent
                               and e["t"] <= first_case["t"]), default=0.0)
    add("start-up (parent: Python, imports, FMU check; until the first case)",
        parent_cpu_at_cases, first_case["t"])
    open_: dict = {}
    for e in ev:
        what, key = e["what"], (e["pid"], e["what"].rsplit(" ", 1)[0], e["name"])
        if what.endswith(" begin"):
            open_[key] = e
        elif what.endswith(" end") and key in open_:
            b = open_.pop(key)
            kind = key[1]
            label = {"case": "the cases (stepping through the FMUs, metrics, CSV and JSON)",
                     "figure": "the figures (drawing and saving)",
                     "matplotlib import": "matplotlib's import (a thread of the parent)",
                     "report": "stability analysis, summary.json, report.md"}[kind]
            add(label, e["cpu"] - b["cpu"], e["t"])
    end = max(e["t"] for e in ev if e["what"] == "main returned")
    out["whole process tree"] = [run["wall"], run["cpu"]]
    out["(exit: wall from the end of main)"] = [run["wall"] - end, float("nan")]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--stop-time", type=float, default=None)
    ap.add_argument("--out", default=None, help="the paper's output folder (default: a temporary one)")
    ap.add_argument("--build-dir", default=None)
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="profile_paper_"))
    paper_args = ["--out", a.out or str(work / "paper")]
    for flag, value in (("--jobs", a.jobs), ("--stop-time", a.stop_time),
                        ("--build-dir", a.build_dir)):
        if value is not None:
            paper_args += [flag, str(value)]
    run_once(paper_args, work / "events.jsonl")          # builds the FMUs if needed; not counted
    runs = [phases(run_once(paper_args, work / "events.jsonl")) for _ in range(a.repeats)]
    print(f"spacerobot paper {' '.join(paper_args[2:]) or '(default options)'}: {a.repeats} run(s), "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"  {'phase':72s} {'ends at [s]':>11s} {'CPU [s]':>8s}")
    for label in runs[0]:
        ends = statistics.median(r[label][0] for r in runs if label in r)
        cpus = [r[label][1] for r in runs if label in r]
        cpu = statistics.median(cpus) if cpus else float("nan")
        print(f"  {label:72s} {ends:11.2f} {cpu:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
