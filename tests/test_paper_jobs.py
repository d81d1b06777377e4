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

# in the one line INTERRUPT prints at the first signal (orchestrator/cosim/master.py)
FIRST_SIGINT = "stopping after the current step"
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


@pytest.mark.parametrize("to,sig", [("group", signal.SIGINT), ("parent", signal.SIGINT),
                                    ("group", signal.SIGTERM)])
def test_ctrl_c_stops_every_worker_and_keeps_their_cases(build_dir, tmp_path, to, sig):
    """--jobs 2, a signal once the third case (tauf_off_B5) steps: SIGINT to the process
    group (a terminal's Ctrl-C: the workers ignore it, the parent stops them) or to the
    parent alone (the parent forwards it), SIGTERM to the group. Each way: exit 128 +
    the signal soon after, every case that was running is kept and marked interrupted by
    that signal, none is started after it, and no worker is left."""
    err_file = tmp_path / "stderr.txt"
    out = tmp_path / "out"
    p = _start([SPACEROBOT, "paper", "--stop-time", "10", "--jobs", "2", "--progress",
                "--build-dir", str(build_dir), "--out", str(out)], err_file,
               start_new_session=True)
    _wait_for(p, err_file, "paper tauf_off_B5: t = ")
    if to == "group":
        os.killpg(p.pid, sig)
    else:
        p.send_signal(sig)
    t1 = time.monotonic()
    stdout, _ = p.communicate(timeout=120)
    took = time.monotonic() - t1
    err = err_file.read_text()
    no_traceback(err)
    assert p.returncode == 128 + sig, err[-2000:]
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
            assert signal.Signals(sig).name in meta["error"], (key, meta["error"])
            assert float(rows[-1].split(",")[0]) < 10, key
    report = (out / "report.md").read_text()
    assert "INTERRUPTED" in report and "no figures" in report
    assert not list(out.glob("*.png"))
    assert "INTERRUPTED" in err


# A test-only hook in the child: each figure it draws (in the parent with --jobs 1, in the
# workers with --jobs 2) announces itself by a file named after its process and waits
# until the SIGINT has reached that process (for a worker: forwarded by the parent)
# before it is drawn, so the signal arrives while the figures are drawn, at every speed
# of the machine, and each process draws exactly the one figure it had started. With
# PAPER_TEST_HOLD_CASE, that case waits the same way (then runs, and is interrupted).
HOOK = """\
import os, sys, time
import orchestrator.paper as paper
from orchestrator.cosim.master import INTERRUPT
markers = os.environ["PAPER_TEST_MARKERS"]
hold_case = os.environ.get("PAPER_TEST_HOLD_CASE")
def wait_for_signal():
    t0 = time.monotonic()
    while not INTERRUPT.requested and time.monotonic() - t0 < 120:
        time.sleep(0.01)
draw = paper.draw_figure
def held(job):
    open(os.path.join(markers, str(os.getpid())), "a").close()
    wait_for_signal()
    return draw(job)
paper.draw_figure = held
run_case = paper.CaseRunner.__call__
def held_case(self, case):
    if case[0] == hold_case:
        wait_for_signal()
    return run_case(self, case)
paper.CaseRunner.__call__ = held_case
from orchestrator.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def _start_held(build_dir, tmp_path, jobs, stop_time, hold_case=None):
    markers = tmp_path / "drawing"
    markers.mkdir()
    env = dict(os.environ, PAPER_TEST_MARKERS=str(markers))
    if hold_case:
        env["PAPER_TEST_HOLD_CASE"] = hold_case
    out, err_file = tmp_path / "out", tmp_path / "stderr.txt"
    p = _start([sys.executable, "-c", HOOK, "paper", "--stop-time", str(stop_time),
                "--jobs", str(jobs), "--build-dir", str(build_dir), "--out", str(out)],
               err_file, env=env)
    return p, markers, out, err_file


def _wait_until(p, err_file, ready, what, timeout=300):
    t0 = time.monotonic()
    while not ready():
        assert p.poll() is None, (p.communicate(), err_file.read_text())
        assert time.monotonic() - t0 < timeout, what
        time.sleep(0.02)


def _interrupt(p, err_file, out):
    """A SIGINT to the child: it exits 130 without a traceback and says in summary.json
    that it was interrupted; (its stderr, summary.json)."""
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=120)
    err = err_file.read_text()
    no_traceback(err)
    assert p.returncode == 130, err[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True
    return err, s


@pytest.mark.parametrize("jobs", [1, 2])
def test_ctrl_c_while_the_figures_are_drawn_is_interrupted(build_dir, tmp_path, jobs):
    """The signal once every case has run (its JSON written) and each process draws a
    figure: with --jobs 2 the figures start in workers forked once cases have finished,
    so the signal waits for all six cases and for both workers' figures."""
    p, markers, out, err_file = _start_held(build_dir, tmp_path, jobs, stop_time=2)
    keys = ("tauf_on", "tauf_off", "tauf_off_B5", "nn_off", "frozen_c_sigma", "design_K1_6")
    _wait_until(p, err_file, lambda: len(list(markers.iterdir())) == jobs
                and all((out / k / f"{k}.json").is_file() for k in keys),
                "the cases did not all run, or not every process started a figure")
    err, s = _interrupt(p, err_file, out)
    assert s["during"] == "drawing the figures"
    assert s["cases"] == dict.fromkeys(keys, "ok")
    report = (out / "report.md").read_text()
    assert report.startswith("# spacerobot: paper reproduction report (INTERRUPTED)")
    assert "while drawing the figures" in report and "## Acceptance targets" not in report
    # each process finished the figure it had started, and none started another
    assert len(list(out.glob("*.png"))) == jobs
    assert "INTERRUPTED" in err


def test_figures_drawn_before_a_stop_during_the_last_case_are_listed(build_dir, tmp_path):
    """--jobs 2: a worker with no case left draws the figures of the cases that have run
    while the last case runs. A Ctrl-C then (the last case held until it comes) stops that
    case (interrupted) and no further figure: the report and summary.json say which
    figures were written, and only those exist."""
    p, markers, out, err_file = _start_held(build_dir, tmp_path, 2, stop_time=2,
                                            hold_case="design_K1_6")
    _wait_until(p, err_file, lambda: any(markers.iterdir()), "no figure was started")
    _, s = _interrupt(p, err_file, out)
    assert s["during"] == "the cases"
    assert s["cases"]["design_K1_6"] == "interrupted"
    assert sorted(s["figures"]) == sorted(p.name for p in out.glob("*.png"))
    assert len(s["figures"]) == 1
    report = (out / "report.md").read_text()
    assert "INTERRUPTED" in report and f"`{s['figures'][0]}`" in report
    assert "## Acceptance targets" not in report


# A test-only hook in the child: the case PAPER_TEST_CRASH_CASE or the figure
# PAPER_TEST_CRASH_FIGURE kills its own process (SIGKILL), as a crash inside an FMU would.
CRASH_HOOK = """\
import os, signal, sys
import orchestrator.paper as paper
run_case, draw = paper.CaseRunner.__call__, paper.draw_figure
def crash_case(self, case):
    if case[0] == os.environ.get("PAPER_TEST_CRASH_CASE"):
        os.kill(os.getpid(), signal.SIGKILL)
    return run_case(self, case)
def crash_figure(job):
    if paper.figure_path(job).name == os.environ.get("PAPER_TEST_CRASH_FIGURE"):
        os.kill(os.getpid(), signal.SIGKILL)
    return draw(job)
paper.CaseRunner.__call__, paper.draw_figure = crash_case, crash_figure
from orchestrator.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def _crashing_paper(build_dir, out, **crash):
    env = dict(os.environ, **{f"PAPER_TEST_CRASH_{k.upper()}": v for k, v in crash.items()})
    r = subprocess.run([sys.executable, "-c", CRASH_HOOK, "paper", "--stop-time", "1",
                        "--jobs", "2", "--build-dir", str(build_dir), "--out", str(out)],
                       capture_output=True, text=True, timeout=600, env=env)
    no_traceback(r.stderr)
    assert r.returncode == 3, (r.returncode, r.stderr[-2000:])   # incomplete, not success
    return r


def test_a_worker_that_dies_in_a_case_fails_that_case_and_the_others_run(build_dir, tmp_path):
    """A crash inside an FMU kills the worker running the case: that case is reported
    failed with how its process ended, the other cases run (in a new worker), the figures
    that do not show it are drawn, and the command exits 3 with an INCOMPLETE report."""
    out = tmp_path / "out"
    r = _crashing_paper(build_dir, out, case="nn_off")
    why = "the worker process running it ended (killed by SIGKILL)"
    assert f"INCOMPLETE: case(s) failed: nn_off: {why}" in r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is False and s["cases"]["nn_off"] == f"failed: {why}"
    others = [k for k in s["cases"] if k != "nn_off"]
    assert all(s["cases"][k] == "ok" and (out / k / f"{k}.csv").is_file() for k in others)
    assert not (out / "nn_off").exists()
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == sorted(s["figures"]) and len(pngs) == 7           # not the two comparisons
    assert not (out / "compare_error.png").exists()
    report = (out / "report.md").read_text()
    assert report.startswith("# spacerobot: paper reproduction report (INCOMPLETE)")
    assert f"`nn_off`: failed: {why}" in report


def test_a_worker_that_dies_drawing_a_figure_fails_the_command(build_dir, tmp_path):
    out = tmp_path / "out"
    r = _crashing_paper(build_dir, out, figure="compare_error.png")
    why = "compare_error.png (the worker process drawing it ended (killed by SIGKILL))"
    assert f"INCOMPLETE: figure(s) not drawn: {why}" in r.stderr
    assert len(list(out.glob("*.png"))) == 8 and not (out / "compare_error.png").exists()
    s = json.loads((out / "summary.json").read_text())
    assert s["figures not drawn"] == [why] and "metrics" in s
    report = (out / "report.md").read_text()
    assert "## Acceptance targets" in report and f"Not drawn: {why}." in report
