"""Benchmark of the command line's start-up: ``spacerobot --help`` against ``import numpy, fmpy``.

Usage: python benchmarks/bench_startup.py [--runs 15] [--baseline DIR] [-- ARGS ...]

Runs each command line as a whole process, alternately (A B A B ...) after one warm-up
run of each, and prints per command the median wall and CPU time (user + sys of the
child, from ``os.wait4``) and, pair by pair, the median ratio to the reference
``python -c "import numpy, fmpy"`` (issue 13: ``spacerobot --help`` at most 1.5x). The
command lines default to ``--help``, ``simulate --help`` and ``sweep --help`` (one other:
``-- report results/run.csv``); each runs as ``python -m orchestrator.cli ARGS`` with this
interpreter. ``--baseline DIR`` also runs them from another checkout of the project
(e.g. ``git worktree add DIR ed0fbbc``), in the same alternation. ``python -X importtime
-m orchestrator.cli --help`` shows what a start-up imports.
"""
import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REFERENCE = [sys.executable, "-c", "import numpy, fmpy"]


def once(cmd, cwd=REPO) -> tuple[float, float]:
    """(wall, cpu) seconds of one run of ``cmd`` in ``cwd`` (``-m`` imports from there)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=cwd)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} exited {p.returncode}")
    return wall, ru.ru_utime + ru.ru_stime


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15, help="counted runs of each command")
    ap.add_argument("--baseline", default=None, metavar="DIR",
                    help="another checkout to run the same command lines from")
    ap.add_argument("args", nargs="*", help="one spacerobot command line, e.g. 'sweep --help' "
                                            "(default: three --help lines)")
    a = ap.parse_args()
    lines = [a.args] if a.args else [["--help"], ["simulate", "--help"], ["sweep", "--help"]]
    cmds = {"import numpy, fmpy": (REFERENCE, REPO)}
    for tag, cwd in [("", REPO)] + ([("baseline: ", Path(a.baseline))] if a.baseline else []):
        cmds.update({f"{tag}spacerobot " + " ".join(x):
                     ([sys.executable, "-m", "orchestrator.cli", *x], cwd) for x in lines})
    for cmd, cwd in cmds.values():                  # warm-up: file cache, .pyc
        once(cmd, cwd)
    got = {k: [] for k in cmds}
    for _ in range(a.runs):
        for k, (cmd, cwd) in cmds.items():
            got[k].append(once(cmd, cwd))
    ref = got["import numpy, fmpy"]
    print(f"{a.runs} alternating runs each, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f}; medians")
    print(f"{'command':44s} {'wall s':>8s} {'cpu s':>8s} {'wall/ref':>9s} {'cpu/ref':>8s}")
    for k, runs in got.items():
        wr = statistics.median(w / r[0] for (w, _), r in zip(runs, ref))
        cr = statistics.median(c / r[1] for (_, c), r in zip(runs, ref))
        print(f"{k:44s} {statistics.median(w for w, _ in runs):8.3f} "
              f"{statistics.median(c for _, c in runs):8.3f} {wr:9.2f} {cr:8.2f}")


if __name__ == "__main__":
    main()
