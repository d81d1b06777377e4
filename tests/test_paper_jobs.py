"""``spacerobot paper --jobs N`` (issue 27): the cases and figures in worker processes.

Real ``spacerobot paper`` child processes and real signals, in the style of
tests/test_bad_input.py: ``--jobs 1`` and ``--jobs 2`` write the same files; a Ctrl-C --
to the whole process group as a terminal sends it, or to the parent alone -- stops every
running case between two steps, keeps what they computed, starts no other and exits 130;
a Ctrl-C while the figures are drawn gives the interrupted status too, never exit 0 with
a report as if complete.
"""
from __future__ import annotations

import filecmp
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SPACEROBOT = str(Path(sys.executable).with_name("spacerobot"))

# pytest-xdist: the paper runs of this module share one worker (they each use 2 processes)
pytestmark = pytest.mark.xdist_group("paper_jobs")

# the one line INTERRUPT prints at the first SIGINT (orchestrator/cosim/master.py)
FIRST_SIGINT = "interrupted: stopping after the current step"
# the JSON fields that differ from one run to the next (timings)
TIMINGS = ("wall_time_s",)


@pytest.fixture(scope="module")
def build_dir(built_fmus):
    return built_fmus["plant"].parent


def no_traceback(text: str):
    assert "Traceback" not in text, text[-3000:]


def _json_without_timings(path: Path) -> dict:
    d = json.loads(path.read_text())
    for k in TIMINGS:
        d.pop(k, None)
    return d


def test_jobs_1_and_jobs_2_write_the_same_files(build_dir, tmp_path):
    outs = {}
    for jobs in (1, 2):
        out = tmp_path / f"jobs{jobs}"
        r = subprocess.run([SPACEROBOT, "paper", "--stop-time", "4", "--jobs", str(jobs),
                            "--build-dir", str(build_dir), "--out", str(out)],
                           capture_output=True, text=True, timeout=600)
        no_traceback(r.stderr)
        assert r.returncode == 0, r.stderr[-2000:]
        outs[jobs] = out
    one, two = outs[1], outs[2]
    files = sorted(p.relative_to(one) for p in one.rglob("*") if p.is_file())
    assert sorted(p.relative_to(two) for p in two.rglob("*") if p.is_file()) == files
    assert sum(f.suffix == ".csv" for f in files) == 6 and sum(f.suffix == ".png" for f in files) == 9
    for f in files:
        if f.suffix == ".json" and f.name != "summary.json":
            assert _json_without_timings(one / f) == _json_without_timings(two / f), f
        elif f.name == "report.md":         # the first lines name the time it was made
            a, b = ((d / f).read_text().splitlines() for d in (one, two))
            assert [x for x in a if not x.startswith("Generated ")] == \
                   [x for x in b if not x.startswith("Generated ")]
        else:                               # CSVs, figures, summary.json: byte for byte
            assert filecmp.cmp(one / f, two / f, shallow=False), f


def _start(args, stderr_file: Path, **kw):
    with open(stderr_file, "w") as err:
        return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=err, text=True, **kw)


def _wait_for(proc, stderr_file: Path, prefix: str, timeout=300):
    t0 = time.monotonic()
    while not any(ln.startswith(prefix) for ln in stderr_file.read_text().splitlines()):
        assert proc.poll() is None, (proc.communicate(), stderr_file.read_text())
        assert time.monotonic() - t0 < timeout, "the child never got going"
        time.sleep(0.02)


def _group_gone(pgid: int, timeout=10.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("to", ["group", "parent"])
def test_ctrl_c_stops_every_worker_and_keeps_their_cases(build_dir, tmp_path, to):
    """--jobs 2, SIGINT once the third case (tauf_off_B5) steps: to the process group (a
    terminal's Ctrl-C: the workers ignore it, the parent stops them) or to the parent
    alone (the parent forwards it). Either way: exit 130 soon after, every case that was
    running is kept and marked interrupted, none is started after the signal, and no
    worker is left."""
    err_file = tmp_path / "stderr.txt"
    out = tmp_path / "out"
    p = _start([SPACEROBOT, "paper", "--stop-time", "10", "--jobs", "2", "--progress",
                "--build-dir", str(build_dir), "--out", str(out)], err_file,
               start_new_session=True)
    _wait_for(p, err_file, "paper tauf_off_B5: t = ")
    if to == "group":
        os.killpg(p.pid, signal.SIGINT)
    else:
        p.send_signal(signal.SIGINT)
    t1 = time.monotonic()
    stdout, _ = p.communicate(timeout=120)
    took = time.monotonic() - t1
    err = err_file.read_text()
    no_traceback(err)
    assert p.returncode == 130, err[-2000:]
    assert took < 15, took
    assert _group_gone(p.pid), "a worker process outlived the command"
    # one stop request each: the parent's line once, no forced stop anywhere
    assert err.count(FIRST_SIGINT) == 1, err
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and s["during"] == "the cases"
    cases = s["cases"]
    assert cases["tauf_off_B5"] == "interrupted"
    assert set(cases.values()) <= {"ok", "diverged", "interrupted", "not run"}, cases
    assert cases["design_K1_6"] == "not run"          # nothing started after the signal
    for key, state in cases.items():
        folder = out / key
        if state == "not run":
            assert not folder.exists(), key
            continue
        meta = json.loads((folder / f"{key}.json").read_text())
        assert meta["status"] == state, (key, meta["status"])
        rows = (folder / f"{key}.csv").read_text().splitlines()
        assert meta["samples"] == len(rows) - 1 > 1, key
        if state == "interrupted":
            assert "SIGINT" in meta["error"] and float(rows[-1].split(",")[0]) < 10, key
    report = (out / "report.md").read_text()
    assert "INTERRUPTED" in report and "no figures" in report
    assert not list(out.glob("*.png"))
    assert "INTERRUPTED" in err


# A test-only hook in the child: each figure it draws (in the parent with --jobs 1, in the
# workers with --jobs 2) announces itself by a file and waits until the SIGINT has
# reached its process (for a worker: forwarded by the parent) before it is drawn, so the
# signal arrives while the figures are drawn, at every speed of the machine, and each
# process draws exactly the one figure it had started.
HOOK = """\
import os, sys, time
import orchestrator.paper as paper
from orchestrator.cosim.master import INTERRUPT
marker = os.environ["PAPER_TEST_MARKER"]
draw = paper.draw_figure
def held(job):
    open(marker, "a").close()
    t0 = time.monotonic()
    while not INTERRUPT.requested and time.monotonic() - t0 < 120:
        time.sleep(0.01)
    return draw(job)
paper.draw_figure = held
from orchestrator.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("jobs", [1, 2])
def test_ctrl_c_while_the_figures_are_drawn_is_interrupted(build_dir, tmp_path, jobs):
    marker = tmp_path / "drawing"
    out = tmp_path / "out"
    err_file = tmp_path / "stderr.txt"
    p = _start([sys.executable, "-c", HOOK, "paper", "--stop-time", "2", "--jobs", str(jobs),
                "--build-dir", str(build_dir), "--out", str(out)], err_file,
               env=dict(os.environ, PAPER_TEST_MARKER=str(marker)))
    t0 = time.monotonic()
    while not marker.exists():
        assert p.poll() is None, (p.communicate(), err_file.read_text())
        assert time.monotonic() - t0 < 300, "no figure was started"
        time.sleep(0.02)
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=120)
    err = err_file.read_text()
    no_traceback(err)
    assert p.returncode == 130, err[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and s["during"] == "drawing the figures"
    assert s["cases"] == {"tauf_on": "ok", "tauf_off": "ok", "tauf_off_B5": "ok",
                          "nn_off": "ok", "frozen_c_sigma": "ok", "design_K1_6": "ok"}
    report = (out / "report.md").read_text()
    assert report.startswith("# spacerobot: paper reproduction report (INTERRUPTED)")
    assert "while drawing the figures" in report and "## Acceptance targets" not in report
    # each process finished the figure it had started, and none started another
    assert len(list(out.glob("*.png"))) == jobs
    assert "INTERRUPTED" in err
