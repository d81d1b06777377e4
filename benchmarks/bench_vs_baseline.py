"""The 20 s paper run through the FMUs: this checkout against a baseline commit (default ed0fbbc).

Usage: python benchmarks/bench_vs_baseline.py [--baseline ed0fbbc] [--repeats 5] [--stop-time 20]
                                              [--workdir DIR] [--keep]

What it does, all in one invocation on one machine:

1. ``git worktree add --detach`` of the baseline commit in a temporary folder (removed at
   the end unless ``--keep``); both FMU sets are built there and here with this Python
   (``build/build_fmus.py`` of each checkout, so each set is what its commit builds);
2. runs the paper run -- tau_f on, 1 ms, Gauss-Seidel, through both FMUs with the fmpy
   master, recording every output at 10 ms as ``spacerobot simulate`` does -- alternately
   baseline / current, each run in a fresh Python process that imports the orchestrator
   of its own checkout (so each side is the whole stack of its commit);
3. prints the medians of the master's wall time (instantiation, initialisation and the
   stepping loop; not the build, not the process start) and their ratio current/baseline,
   and the largest absolute difference of every recorded output between the two runs.
"""
import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

# One paper run in a child process: the checkout's own orchestrator, its own FMUs.
_RUN = """\
import sys
repo, build, out, stop = sys.argv[1:]
sys.path.insert(0, repo)
import numpy as np
import orchestrator
assert orchestrator.__file__.startswith(repo), orchestrator.__file__
from orchestrator.cosim.system import Scenario, run_scenario
r = run_scenario(Scenario(stop_time=float(stop)), build)
assert r.complete, r.error
np.savez(out, time=r.time, **{k.replace('.', '__'): v for k, v in r.data.items()})
print(repr(r.wall_time))
"""


def _git(*args, cwd=REPO):
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True,
                          text=True).stdout.strip()


def build(checkout: Path, out: Path) -> None:
    """Build both FMUs of ``checkout`` into ``out`` with this Python."""
    subprocess.run([sys.executable, str(checkout / "build" / "build_fmus.py"), "--out", str(out)],
                   cwd=checkout, check=True, capture_output=True, text=True)


def paper_run(checkout: Path, build_dir: Path, out: Path, stop_time: float) -> float:
    """One paper run in a fresh process; returns the master's wall time [s], saves the result."""
    res = subprocess.run([sys.executable, "-c", _RUN, str(checkout), str(build_dir), str(out),
                          repr(stop_time)], check=True, capture_output=True, text=True)
    return float(res.stdout.strip().splitlines()[-1])


def max_differences(a: Path, b: Path) -> dict:
    """{output: (max |a - b|, max |a|)} over the recorded points; ValueError if the grids differ."""
    with np.load(a) as da, np.load(b) as db:
        if set(da.files) != set(db.files):
            raise ValueError(f"different outputs: {sorted(set(da.files) ^ set(db.files))}")
        if da["time"].shape != db["time"].shape:
            raise ValueError("different recording grids")
        return {k.replace("__", "."): (float(np.max(np.abs(da[k] - db[k]))),
                                       float(np.max(np.abs(da[k])))) for k in da.files}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="ed0fbbc")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stop-time", type=float, default=20.0)
    ap.add_argument("--workdir", default=None, help="folder for the worktree, FMUs and results")
    ap.add_argument("--keep", action="store_true", help="keep the baseline worktree")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    work = Path(a.workdir or tempfile.mkdtemp(prefix="bench_vs_baseline_"))
    work.mkdir(parents=True, exist_ok=True)
    base_commit = _git("rev-parse", a.baseline)
    base = work / f"baseline-{base_commit[:7]}"
    if not base.exists():
        _git("worktree", "add", "--detach", str(base), base_commit)
    try:
        sides = {"baseline": base, "current": REPO}
        for name, checkout in sides.items():
            build(checkout, work / f"fmus-{name}")
        times = {name: [] for name in sides}
        for _ in range(a.repeats):
            for name, checkout in sides.items():
                times[name].append(paper_run(checkout, work / f"fmus-{name}",
                                             work / f"result-{name}.npz", a.stop_time))
        diff = max_differences(work / "result-baseline.npz", work / "result-current.npz")
    finally:
        if not a.keep:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=REPO,
                           capture_output=True)
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = [c / b for b, c in zip(times["baseline"], times["current"])]
    head = _git("rev-parse", "--short", "HEAD")
    print(f"paper run, {a.stop_time:g} s at 1 ms through the FMUs, median of {a.repeats} "
          f"(alternating, one process per run):")
    for name, label in (("baseline", f"baseline {base_commit[:7]}"), ("current", f"current {head}")):
        print(f"  {label:18s}: {med[name]:6.3f} s   ({', '.join(f'{x:.3f}' for x in times[name])})")
    print(f"  ratio current / baseline : {med['current'] / med['baseline']:6.3f}   "
          f"(pair by pair: median {statistics.median(ratio):.3f}, "
          f"min {min(ratio):.3f}, max {max(ratio):.3f})")
    rel = {k: d / max(1.0, size) for k, (d, size) in diff.items()}
    worst = max(diff, key=lambda k: diff[k][0])
    print(f"  outputs: {len(diff)} recorded; max |current - baseline| = {diff[worst][0]:.3g} "
          f"({worst}); scaled by max(1, max |baseline|): {max(rel.values()):.3g} "
          f"({max(rel, key=rel.get)})")
    for k in sorted(diff, key=lambda k: diff[k][0], reverse=True)[:5]:
        print(f"    {k:24s} {diff[k][0]:.3g}   (max |baseline| {diff[k][1]:.3g})")
    if a.json:
        Path(a.json).write_text(json.dumps({"times": times, "median": med, "pair_ratios": ratio,
                                            "max_abs_diff": diff}, indent=1))


if __name__ == "__main__":
    main()
