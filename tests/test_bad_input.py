"""Bad input never crashes, hangs or lies (issue 10): the command line as a user meets it.

Each case asserts a clean outcome: exit 2 and a one-line message for bad input, exit 3
and the FMU's own message with ``complete: false`` for a run that failed, exit 130 and an
``interrupted`` result for Ctrl-C, and never a traceback or a signal death.

Where the case is about the process (Ctrl-C, a stuck or crashing tool, a broken shared
library, the console script's own exit codes) it runs ``spacerobot`` as a child process
(``run``). The other cases call ``orchestrator.cli.main.main`` in this process (``cli``):
that is what the console script runs (``sys.exit(console())``: ``main`` and then
``gc.freeze`` for a quick exit), so its return value is the exit code and the captured
stdout/stderr are what the user sees; an exception escaping ``main`` would fail the test
just as a traceback on stderr does.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli.main import main
from orchestrator.cosim.master import Master
from orchestrator.cosim.system import E_BOUND, Scenario, run_scenario
from orchestrator.interop import hosts, ssp

SPACEROBOT = str(Path(sys.executable).with_name("spacerobot"))


def run(*args, timeout=300, cwd=None):
    r = subprocess.run([SPACEROBOT, *map(str, args)], capture_output=True, text=True,
                       timeout=timeout, cwd=cwd)
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr[-3000:]
    assert r.returncode >= 0, f"killed by signal {-r.returncode}: {r.stderr[-2000:]}"
    return r


@pytest.fixture
def cli(capfd, monkeypatch):
    """``cli(*args, cwd=None)``: ``spacerobot ARGS`` through ``main`` in this process, as a
    CompletedProcess (returncode, stdout, stderr), with the same checks as ``run``."""
    def call(*args, cwd=None):
        argv = [str(a) for a in args]
        if cwd is not None:
            monkeypatch.chdir(cwd)
        capfd.readouterr()                      # drop what came before
        try:
            rc = main(argv)
        except SystemExit as exc:               # argparse's own errors (and --help)
            rc = 0 if exc.code is None else exc.code
        out, err = capfd.readouterr()
        assert "Traceback" not in err and "Traceback" not in out, err[-3000:]
        return subprocess.CompletedProcess(["spacerobot", *argv], rc, out, err)
    return call


def last_line(r) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def bad_input(r, *needles):
    """Exit 2, and the last stderr line is a one-line message holding the needles."""
    assert r.returncode == 2, (r.returncode, r.stdout[-1000:], r.stderr[-2000:])
    line = last_line(r)
    assert line.startswith("spacerobot ") and "error" in line, r.stderr
    for n in needles:
        assert n in line, (n, line)
    return line


@pytest.fixture(scope="module")
def build_dir(built_fmus):
    return built_fmus["plant"].parent


def start(*args, cwd=None):
    return subprocess.Popen([SPACEROBOT, *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)


def interrupt(proc, when, timeout=60):
    """Wait until ``when()`` is true (the child is running), send one SIGINT, and return
    (returncode, stdout, stderr, seconds from the SIGINT to the exit)."""
    t0 = time.monotonic()
    while not when():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, "the child never got going"
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    t1 = time.monotonic()
    out, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err[-3000:]
    return proc.returncode, out, err, time.monotonic() - t1


def start_with_progress(stderr_file: Path, *args):
    """``spacerobot ARGS --progress`` as a child process whose stderr goes to
    ``stderr_file`` (read while it runs, see :func:`interrupt_when_stepping`)."""
    with open(stderr_file, "w") as err:
        return subprocess.Popen([SPACEROBOT, *map(str, args), "--progress"],
                                stdout=subprocess.PIPE, stderr=err, text=True)


def interrupt_when_stepping(proc, stderr_file: Path, label: str, timeout=300,
                            sig=signal.SIGINT):
    """Wait for the child's first ``--progress`` line of run ``label`` (``LABEL: t = T s of
    ...``: T, 5 % of the stop time, is simulated and recorded, so its FMUs are stepping --
    on a loaded machine as on an idle one, where a wall-clock wait is not), send one signal
    ``sig`` (SIGINT), and return (returncode, stdout, stderr, seconds from the signal to the
    exit, T)."""
    prefix = f"{label}: t = "
    t0 = time.monotonic()
    while True:
        seen = [ln for ln in stderr_file.read_text().splitlines() if ln.startswith(prefix)]
        if seen:
            break
        assert proc.poll() is None, (proc.communicate(), stderr_file.read_text())
        assert time.monotonic() - t0 < timeout, "the child never got going"
        time.sleep(0.05)
    proc.send_signal(sig)
    t1 = time.monotonic()
    out, _ = proc.communicate(timeout=120)
    took = time.monotonic() - t1
    err = stderr_file.read_text()
    assert "Traceback" not in err, err[-3000:]
    return proc.returncode, out, err, took, float(seen[0][len(prefix):].split()[0])


# ================================================================ arguments and paths
@pytest.mark.parametrize("args,needles", [
    (["--stop-time", "nan"], ["--stop-time", "finite"]),
    (["--stop-time", "inf"], ["--stop-time", "finite"]),
    (["--stop-time", "-1"], ["--stop-time", "> 0"]),
    (["--output-interval", "nan"], ["--output-interval", "finite"]),
    (["--step", "0", "--plant-step", "0.001"], ["--step", "> 0"]),
    (["--plant-substep", "0"], ["--plant-substep", "> 0"]),
    (["--controller-step", "0.0015"], ["integer multiple"]),
    (["--name", "../../x"], ["--name", "plain file name"]),
    (["--name", "a/b"], ["--name"]),
    (["--name", ".."], ["--name"]),
    (["--set", "K1=5"], ["ambiguous"]),
])
def test_simulate_bad_arguments(cli, build_dir, tmp_path, args, needles):
    out = tmp_path / "deep" / "out"
    r = cli("simulate", "--stop-time", "0.1", "--build-dir", build_dir, "--out", out, *args)
    bad_input(r, *needles)
    # nothing ran: no result anywhere, also not where ../../x would have pointed
    assert not list(tmp_path.rglob("*.csv")) and not list(tmp_path.rglob("*.json"))


def test_out_that_is_a_file_or_cannot_be_created(cli, build_dir, tmp_path, monkeypatch):
    """A bad --out is refused up front: before any FMU is loaded or stepped (every run,
    simulate's and the paper's, goes through Master; it is never constructed here)."""
    import orchestrator.cosim.master as master

    masters = []
    real_init = master.Master.__init__

    def spy(self, *a, **kw):
        masters.append(a)
        real_init(self, *a, **kw)
    monkeypatch.setattr(master.Master, "__init__", spy)
    f = tmp_path / "afile"
    f.write_text("x")
    bad_input(cli("simulate", "--stop-time", "20", "--build-dir", build_dir, "--out", f),
              "is a file")
    bad_input(cli("simulate", "--build-dir", build_dir, "--out", f / "sub"), "--out")
    bad_input(cli("simulate", "--build-dir", build_dir, "--out", "/proc/spacerobot-out"),
              "cannot create")
    bad_input(cli("paper", "--build-dir", build_dir, "--out", f), "is a file")
    bad_input(cli("plot", "x.csv", "--out", f), "x.csv")
    assert f.read_text() == "x"
    assert masters == [], "an FMU was loaded before the bad --out was refused"
    # the spy sees a run that does happen (so its silence above means something)
    assert cli("simulate", "--stop-time", "0.01", "--build-dir", build_dir, "--out",
               tmp_path / "ok").returncode == 0
    assert len(masters) == 1 and (tmp_path / "ok" / "run.csv").is_file()


def test_recording_that_would_not_fit_in_memory_is_refused_up_front(cli, build_dir, tmp_path):
    t0 = time.monotonic()
    r = cli("simulate", "--stop-time", "1e6", "--output-interval", "0.001", "--build-dir",
            build_dir, "--out", tmp_path)
    line = bad_input(r, "GiB", "limit")
    assert "1,000,000,001 samples" in line
    assert time.monotonic() - t0 < 30
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("args,needles", [
    (["paper", "--stop-time", "nan"], ["--stop-time"]),
    (["paper", "--step", "0"], ["--step"]),
    (["paper", "--stop-time", "0.0105"], ["not a positive multiple"]),
    (["animate", "x.csv", "--fps", "0"], ["--fps"]),
    (["animate", "x.csv", "--duration", "inf"], ["--duration"]),
    (["run-ssp", "x.ssp", "--stop-time", "inf"], ["--stop-time"]),
    (["run-ssp", "x.ssp", "--step", "nan"], ["--step"]),
    (["sweep", "--grid", "m_payload=0:1:2", "--stop-time", "nan"], ["--stop-time"]),
    (["sweep", "--grid", "m_payload=0:1:2", "--case-timeout", "-1"], ["--case-timeout"]),
    (["sweep", "--grid", "m_payload=0:1:2", "--t-from", "5", "--stop-time", "1"],
     ["t_from"]),
])
def test_other_commands_bad_arguments(cli, build_dir, tmp_path, args, needles):
    extra = ["--build-dir", build_dir, "--out", tmp_path / "o"] \
        if args[0] in ("paper", "sweep") else []
    bad_input(cli(*args, *extra, cwd=tmp_path), *needles)


def test_the_console_script_gives_the_same_exit_codes_and_lines(build_dir, tmp_path):
    """The cases above call main() in-process; the installed ``spacerobot`` script gives the
    same exit code and one-line message, for an argparse error and for a run that fails."""
    bad_input(run("simulate", "--stop-time", "nan", "--build-dir", build_dir, "--out",
                  tmp_path / "o"), "--stop-time", "finite")
    r = run("simulate", "--set", "plant.K1=-1", "--stop-time", "0.5", "--build-dir", build_dir,
            "--out", tmp_path, "--name", "rej")
    assert r.returncode == 3, r.stderr
    line = last_line(r)
    assert line.startswith("INCOMPLETE:") and "parameter K1 must be > 0" in line, line


# ================================================================ FMU rejects a parameter
@pytest.mark.parametrize("setting,message", [
    ("plant.K1=-1", "parameter K1 must be > 0"),
    ("plant.K1=nan", "K1"),
    ("plant.m0=inf", "m0"),
    ("controller.n_hidden=0", "n_hidden"),
])
def test_fmu_rejecting_a_parameter_gives_exit_3_and_its_message(cli, build_dir, tmp_path,
                                                                 setting, message):
    r = cli("simulate", "--set", setting, "--stop-time", "0.5", "--build-dir", build_dir,
            "--out", tmp_path, "--name", "rej")
    assert r.returncode == 3, r.stderr
    line = last_line(r)
    assert line.startswith("INCOMPLETE:") and message in line and "FMU log" in line, line
    meta = json.loads((tmp_path / "rej.json").read_text())
    assert meta["complete"] is False and meta["status"] == "failed" and message in meta["error"]
    assert meta["metrics"]["window"]["fits"] is False
    header = (tmp_path / "rej.csv").read_text().splitlines()
    assert header[0].startswith("time [s],") and len(header) == 1       # what exists: none
    # and the tools that read results say so instead of crashing
    bad_input(cli("report", tmp_path / "rej.csv"), "no data rows")


# ================================================================ result files
def _bad_csvs(tmp_path, good_csv: Path) -> dict:
    text = good_csv.read_text()
    files = {"empty": b"", "header_only": text.splitlines()[0].encode() + b"\n",
             "truncated": text[: len(text) // 2].encode(),
             "binary": bytes(range(256)) * 4,
             "foreign": b"a,b\n1,2\n",
             "other_columns": b"time [s],x [1]\n0.0,1.0\n0.1,2.0\n"}
    out = {}
    for k, v in files.items():
        p = tmp_path / f"{k}.csv"
        p.write_bytes(v)
        out[k] = p
    return out


@pytest.fixture(scope="module")
def good_result(build_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("good")
    assert main(["simulate", "--stop-time", "0.3", "--build-dir", str(build_dir), "--out",
                 str(out), "--name", "good"]) == 0
    return out / "good.csv"


@pytest.mark.parametrize("kind,needle", [("empty", "is empty"),
                                         ("header_only", "no data rows"),
                                         ("truncated", "truncated or corrupt"),
                                         ("binary", "not"),
                                         ("foreign", "not a result CSV"),
                                         ("other_columns", "no column(s) plant.q1")])
@pytest.mark.parametrize("command", ["plot", "report", "animate"])
def test_plot_report_animate_on_bad_csv(cli, good_result, tmp_path, kind, needle, command):
    path = _bad_csvs(tmp_path, good_result)[kind]
    extra = ["--out", tmp_path / "o.gif"] if command == "animate" else \
        ["--out", tmp_path / "o"] if command == "plot" else []
    bad_input(cli(command, path, *extra), needle)
    assert not (tmp_path / "o.gif").exists() and not (tmp_path / "o").exists()


def test_plot_report_animate_on_a_good_csv_still_work(cli, good_result, tmp_path):
    assert cli("report", good_result).returncode == 0
    assert cli("plot", good_result, "--out", tmp_path).returncode == 0
    assert cli("animate", good_result, "--out", tmp_path / "r.gif", "--fps", "5")\
        .returncode == 0
    stem = Path(good_result).stem
    assert (tmp_path / f"{stem}_joints.png").exists() and (tmp_path / "r.gif").exists()


# ================================================================ broken FMUs
def _broken_build(tmp_path, built_fmus, kind) -> Path:
    d = tmp_path / f"build_{kind}"
    d.mkdir()
    shutil.copy(built_fmus["controller"], d / built_fmus["controller"].name)
    good = built_fmus["plant"]
    out = d / good.name
    if kind == "zero_bytes":
        out.write_bytes(b"")
        return d
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for item in zin.namelist():
            data = zin.read(item)
            if kind == "no_binaries" and item.startswith("binaries/"):
                continue
            if kind == "no_resources" and item.startswith("resources/"):
                continue
            if kind == "truncated_library" and item.endswith(".so") and "pythonfmu" not in item:
                data = data[: len(data) // 2]
            if kind == "truncated_pythonfmu_library" and item.endswith("_pythonfmu.so"):
                data = data[: len(data) - 4096]
            z.writestr(item, data)
    return d


KINDS = {"no_binaries": "is missing (no binary for this platform)",
         "no_resources": "resources/ is missing",
         "truncated_library": "is not a whole shared library",
         "truncated_pythonfmu_library": "is not a whole shared library",
         "zero_bytes": "empty"}


@pytest.mark.parametrize("kind", list(KINDS))
def test_broken_fmu_is_rejected_before_loading(built_fmus, tmp_path, kind, cli):
    """Through main() in this process, as the console script runs it: each archive is refused
    before fmpy or the FMU's library loads it."""
    d = _broken_build(tmp_path, built_fmus, kind)
    r = cli("simulate", "--stop-time", "0.1", "--build-dir", d, "--out", tmp_path / "o")
    bad_input(r, "FMU 'plant'", KINDS[kind])
    v = cli("validate", "--build-dir", d)
    assert v.returncode == 1 and KINDS[kind] in v.stdout, v.stdout + v.stderr
    assert "controller: FlexJointController.fmu: 0 problem(s)" in v.stdout


def test_a_sound_archive_changed_in_place_is_checked_again(built_fmus, tmp_path):
    """fmu_archive and model_description remember a sound archive only while the file stays
    the same: the same path, rewritten with a broken or another FMU, is read afresh."""
    from orchestrator import checks

    fmu = tmp_path / "x.fmu"
    shutil.copy(built_fmus["plant"], fmu)
    assert checks.fmu_archive(fmu) == []
    md = checks.model_description(fmu)
    assert checks.model_description(fmu) is md and md.modelName == "SpaceRobotPlant"
    broken = _broken_build(tmp_path, built_fmus, "truncated_library")
    shutil.copy(broken / built_fmus["plant"].name, fmu)                  # same path and name
    assert KINDS["truncated_library"] in " ".join(checks.fmu_archive(fmu))
    shutil.copy(built_fmus["controller"], fmu)
    assert checks.fmu_archive(fmu) == []
    assert checks.model_description(fmu).modelName == "FlexJointController"
    fmu.write_bytes(b"")
    assert KINDS["zero_bytes"] in " ".join(checks.fmu_archive(fmu))


# ================================================================ SSP archives, every tool
@pytest.fixture(scope="module")
def archives(built_fmus, tmp_path_factory):
    d = tmp_path_factory.mktemp("ssp")
    good = ssp.export_ssp(d / "ok.ssp", None, stop_time=4.0, fmus=built_fmus)
    ssp.export_ssp(d / "k1.ssp", None, stop_time=4.0, fmus=built_fmus,
                   parameters={"plant.K1": -1.0})
    ssp.export_ssp(d / "off.ssp", None, stop_time=4.0, fmus=built_fmus,
                   parameters={"controller.enable_fast": False})
    data = good.read_bytes()
    (d / "half.ssp").write_bytes(data[: len(data) // 2])
    for kind in ("bad_ssd", "bad_fmu", "truncated_library"):
        with zipfile.ZipFile(good) as zin, zipfile.ZipFile(d / f"{kind}.ssp", "w") as z:
            for item in zin.namelist():
                blob = zin.read(item)
                if kind == "bad_ssd" and item == "SystemStructure.ssd":
                    blob = blob[: len(blob) // 2]
                if kind == "bad_fmu" and item.endswith("Plant.fmu"):
                    blob = blob[: len(blob) // 2]
                if kind == "truncated_library" and item.endswith("Plant.fmu"):
                    import io
                    src, buf = zipfile.ZipFile(io.BytesIO(blob)), io.BytesIO()
                    with zipfile.ZipFile(buf, "w") as z2:
                        for m in src.namelist():
                            z2.writestr(m, src.read(m)[:1000] if m.endswith(".so") else
                                        src.read(m))
                    blob = buf.getvalue()
                z.writestr(item, blob)
    return d


TOOLS = ["libcosim", "ecos", "ecos-cli", "fmpy"]     # libcosimpy and ecospy come with '.[test]'


@pytest.mark.parametrize("kind,needle", [("half", "not an SSP archive"),
                                         ("bad_ssd", "not well-formed"),
                                         ("bad_fmu", "cannot read resources/SpaceRobotPlant.fmu"),
                                         ("truncated_library", "not a whole shared library")])
def test_run_ssp_on_a_corrupt_archive(archives, tmp_path, kind, needle, cli):
    bad_input(cli("run-ssp", archives / f"{kind}.ssp", "--tool", "fmpy", "--stop-time", "0.1",
                  "--out", tmp_path), needle)


@pytest.mark.parametrize("tool", TOOLS)
def test_run_ssp_rejected_parameter_is_a_failure_in_every_tool(archives, tmp_path, tool):
    """ecos ran on with a plant that never left initialisation and said complete;
    libcosim aborted the process: now each is exit 3 with the plant's message."""
    r = run("run-ssp", archives / "k1.ssp", "--tool", tool, "--stop-time", "1", "--out",
            tmp_path, "--name", "k1")
    assert r.returncode == 3, r.stderr
    assert "parameter K1 must be > 0" in last_line(r)
    meta = json.loads((tmp_path / "k1.json").read_text())
    assert meta["complete"] is False and meta["status"] == "failed"


@pytest.mark.parametrize("tool", TOOLS)
def test_run_ssp_divergence_is_judged_from_the_values_in_every_tool(cli, archives, tmp_path,
                                                                   tool):
    """tau_f off blows up in every tool (ecos said complete: true with q1 = -1.5e109): the
    result is judged like our master's, the first sample past the bound ends it."""
    r = cli("run-ssp", archives / "off.ssp", "--tool", tool, "--stop-time", "4", "--out",
            tmp_path, "--name", "off")
    assert r.returncode == 3, r.stderr
    assert "diverged at t = " in last_line(r) and "controller.e" in last_line(r)
    meta = json.loads((tmp_path / "off.json").read_text())
    assert meta["complete"] is False and meta["status"] == "diverged"
    assert 2.0 < meta["diverged"]["time"] < 4.0 and meta["diverged"]["bound"] == E_BOUND
    rows = (tmp_path / "off.csv").read_text().splitlines()
    last_t = float(rows[-1].split(",")[0])
    assert abs(last_t - meta["diverged"]["time"]) < 1e-9      # kept up to the bad sample


@pytest.mark.parametrize("tool", TOOLS)
def test_run_ssp_good_archive_still_ok(cli, archives, tmp_path, tool):
    r = cli("run-ssp", archives / "ok.ssp", "--tool", tool, "--stop-time", "0.5", "--out",
            tmp_path, "--name", "ok")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "ok.json").read_text())["status"] == "ok"
    # the header carries each signal's unit, as simulate's does (they were empty)
    header = (tmp_path / "ok.csv").read_text().splitlines()[0].split(",")
    assert "plant.q1 [rad]" in header and "controller.tau1 [N.m]" in header, header


def test_judge_matches_the_master_on_the_same_values(built_fmus):
    """One stopping rule: judge() on the master's own full recording stops where the master
    stopped, with the same message."""
    sc = Scenario(stop_time=5.0, parameters={"controller.enable_fast": False})
    stopped = run_scenario(sc, built_fmus["plant"].parent)
    free = Scenario(stop_time=5.0, parameters={"controller.enable_fast": False}, bounds={})
    full = run_scenario(free, built_fmus["plant"].parent)
    assert not stopped.complete and stopped.diverged
    from orchestrator.cosim.master import judge

    judged = judge(full, sc.bounds)
    assert judged.error == stopped.error and judged.diverged == stopped.diverged
    assert np.array_equal(judged.time, stopped.time)


# ================================================================ Ctrl-C
def test_simulate_ctrl_c_keeps_the_samples_and_exits_130(build_dir, tmp_path):
    p = start_with_progress(tmp_path / "stderr.txt", "simulate", "--stop-time", "60",
                            "--output-interval", "0.1", "--build-dir", build_dir, "--out",
                            tmp_path, "--name", "int")
    rc, out, err, took, t_seen = interrupt_when_stepping(p, tmp_path / "stderr.txt",
                                                         "simulate")
    assert rc == 130, err
    assert took < 10
    assert "INTERRUPTED" in err and "fmi2Fatal" not in err and "failed" not in err
    meta = json.loads((tmp_path / "int.json").read_text())
    assert meta["status"] == "interrupted" and meta["complete"] is False
    rows = (tmp_path / "int.csv").read_text().splitlines()
    assert len(rows) > 2
    t_last = float(rows[-1].split(",")[0])
    assert 0 < t_seen <= t_last < 60 and meta["samples"] == len(rows) - 1
    assert all(np.isfinite([float(x) for x in rows[-1].split(",")]))


def test_paper_ctrl_c_stops_and_exits_130(build_dir, tmp_path):
    # the cases one after another in this process (--jobs 1); the workers' Ctrl-C with
    # --jobs 2: tests/test_paper_jobs.py
    p = start_with_progress(tmp_path / "stderr.txt", "paper", "--stop-time", "10",
                            "--jobs", "1", "--build-dir", build_dir, "--out", tmp_path)
    # the third case, tauf_off_B5, is stepping (tauf_off diverges at about 3 s)
    rc, out, err, took, t_seen = interrupt_when_stepping(p, tmp_path / "stderr.txt",
                                                         "paper tauf_off_B5")
    assert rc == 130, err
    assert took < 15
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["interrupted"] is True
    assert s["cases"]["tauf_on"] == "ok" and s["cases"]["tauf_off"] == "diverged"
    assert s["cases"]["tauf_off_B5"] == "interrupted"
    assert s["cases"]["design_K1_6"] == "not run"       # it did not go on with the others
    meta = json.loads((tmp_path / "tauf_off_B5" / "tauf_off_B5.json").read_text())
    assert meta["status"] == "interrupted" and meta["samples"] > 1
    rows = (tmp_path / "tauf_off_B5" / "tauf_off_B5.csv").read_text().splitlines()
    assert 0 < t_seen <= float(rows[-1].split(",")[0]) < 10
    assert "INTERRUPTED" in (tmp_path / "report.md").read_text()
    assert not (tmp_path / "paper_summary.png").exists()


def test_progress_says_each_5_percent_once():
    """``--progress`` (README, docs/errors.md): a line per 5 % of the stop time, with the
    time of the sample that passed it, whatever the recording interval."""
    import io

    from orchestrator.cli.common import RunProgress

    for dt in (1e-3, 0.03, 7.0):
        out = io.StringIO()
        progress = RunProgress("simulate", 300.0, stream=out)
        for t in dt * np.arange(int(round(300 / dt)) + 1):
            progress(t)
        lines = out.getvalue().splitlines()
        shares = [int(ln.split("(")[1].split(" %")[0]) for ln in lines]
        times = [float(ln.split("t = ")[1].split(" s")[0]) for ln in lines]
        assert shares == sorted(set(shares)) and shares[-1] == 100, lines
        assert all(s % 5 == 0 and t >= 3 * s - 1e-9 for s, t in zip(shares, times)), lines
        if dt < 15:         # a sample in every 5 % window: no share is skipped
            assert shares == list(range(5, 105, 5)), lines
        assert all(ln.startswith("simulate: t = ") and ln.endswith(" s wall") for ln in lines)


def _rows(table: Path):
    import csv

    if not table.exists():
        return []
    with open(table, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("workers", [0, 2])
def test_sweep_ctrl_c_records_no_interrupted_case_and_resumes(cli, build_dir, tmp_path,
                                                              workers):
    """SIGINT to a real ``spacerobot sweep`` child (its own Dask workers for 2) once its first
    row is on disk; the resume is the same command through ``main`` in this process."""
    args = ["sweep", "--grid", "m_payload=0:20:6", "--stop-time", "2", "--workers", workers,
            "--out", tmp_path, "--build-dir", build_dir, "--no-plots", "--no-progress"]
    p = start(*args)
    rc, out, err, took = interrupt(p, lambda: len(_rows(tmp_path / "sweep.csv")) >= 1,
                                   timeout=180)
    assert rc == 130, err
    assert took < 15
    assert "interrupted" in err and "resume" in err
    # the user sees our lines only: no log of Dask's workers or scheduler shutting down
    # (cancelled tasks, a heartbeat racing the scheduler's close)
    assert not [ln for ln in err.splitlines() if " - distributed." in ln], err[-3000:]
    rows = _rows(tmp_path / "sweep.csv")
    assert 1 <= len(rows) < 6
    assert all(r["status"] == "ok" for r in rows), rows      # no 'failed' or 'interrupted'
    again = cli(*args)
    assert again.returncode == 0, again.stderr
    assert f"{len(rows)} already in" in again.stderr
    final = _rows(tmp_path / "sweep.csv")
    assert len(final) == 6 and all(r["status"] == "ok" for r in final)


@pytest.mark.parametrize("tool", TOOLS)
def test_run_ssp_ctrl_c_in_every_tool(archives, tmp_path, tool):
    p = start_with_progress(tmp_path / "stderr.txt", "run-ssp", archives / "ok.ssp", "--tool",
                            tool, "--stop-time", "10", "--out", tmp_path, "--name", "int")
    rc, out, err, took, t_seen = interrupt_when_stepping(p, tmp_path / "stderr.txt",
                                                         f"run-ssp {tool}")
    assert rc == 130, err
    assert took < 10
    meta = json.loads((tmp_path / "int.json").read_text())
    assert meta["status"] == "interrupted"
    rows = (tmp_path / "int.csv").read_text().splitlines()
    # what the tool had computed when the SIGINT came is kept, and the run did stop early
    assert len(rows) > 2 and t_seen <= float(rows[-1].split(",")[0]) < 10


# ================================================================ bounded work
def test_sweep_case_timeout_records_timeout_rows(cli, build_dir, tmp_path):
    """Cases slower than --case-timeout are 'timeout' rows (stopped at a step boundary);
    the sweep goes on, exits 0, and --retry-failed would run them again.

    A case of 1000 s is a million steps of 1 ms: 20 s on a fast host (about 20 us a step),
    40 times the limit; a case of 20 s took less than the 0.5 s on one."""
    r = cli("sweep", "--grid", "m_payload=0,5", "--stop-time", "1000", "--workers", "0",
            "--case-timeout", "0.5", "--out", tmp_path, "--build-dir", build_dir,
            "--no-plots", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "2 timeout" in r.stdout
    rows = _rows(tmp_path / "sweep.csv")
    assert [x["status"] for x in rows] == ["timeout", "timeout"]
    assert all("wall-time limit" in x["error"] for x in rows)
    assert all(float(x["wall_time"]) < 10 for x in rows)
    meta = json.loads((tmp_path / "sweep.json").read_text())
    assert meta["summary"]["case_timeout_s"] == 0.5


def test_default_case_timeout_follows_the_stop_time():
    from orchestrator.sweep.run import default_case_timeout

    assert default_case_timeout(0.5) == 60.0 and default_case_timeout(20.0) == 600.0


HANGING_INTERFACE = '''\
"""A fake plant whose doStep can hang (one FMU call that never returns in time)."""
MODEL_NAME = "HangingPlant"
MODEL_DESCRIPTION = "Zero outputs; doStep sleeps `hang` s once t >= 0.05 s (hang < 0: SIGKILL)"
_O = dict(causality="output", variability="continuous", type="Real", depends_on=())
VARIABLES = [dict(name=n, unit="rad", description=n, **_O) for n in
             ("q1", "q2", "dq1", "dq2", "theta1", "theta2", "dtheta1", "dtheta2", "q0")] + [
    dict(name="hang", causality="parameter", variability="fixed", type="Real", unit="s",
         description="seconds one doStep sleeps", start=0.0)]
'''

HANGING_SLAVE = '''\
import os
import signal
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

from fmu_hanging.interface import VARIABLES


class HangingPlant(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for v in VARIABLES:
            setattr(self, v["name"], 0.0)
            self.register_variable(Real(v["name"], causality=Fmi2Causality[v["causality"]],
                                        variability=Fmi2Variability[v["variability"]],
                                        description=v["description"]))

    def do_step(self, t, h):
        if t >= 0.05 and self.hang > 0:
            time.sleep(self.hang)
        if t >= 0.05 and self.hang < 0:          # a crash that takes its process along
            os.kill(os.getpid(), signal.SIGKILL)
        return True
'''


@pytest.fixture(scope="module")
def hanging_plant(tmp_path_factory):
    from spacerobot_build.build_fmus import build_fmu

    tmp = tmp_path_factory.mktemp("hanging")
    root = tmp / "src" / "fmu_hanging"
    root.mkdir(parents=True)
    (root / "interface.py").write_text(HANGING_INTERFACE)
    (root / "HangingPlant.py").write_text(HANGING_SLAVE)
    return build_fmu(root, tmp / "fmu")


def test_sweep_frees_a_worker_stuck_inside_one_fmu_call(built_fmus, hanging_plant, tmp_path,
                                                        monkeypatch):
    """A case stuck inside a single doStep (the between-steps check cannot stop it) is a
    timeout row after the limit + grace; its worker is restarted and the sweep finishes."""
    import orchestrator.sweep.run as sweep
    from orchestrator.sweep.design import Axis, Design, Settings

    plant = hanging_plant
    # the sweep's own LocalCluster of one real worker process; the grace is shortened (the
    # client's check runs every 0.5 s, so any grace shows the same)
    monkeypatch.setattr(sweep, "HARD_TIMEOUT_GRACE", 1.0)
    d = Design(grid=[Axis("plant.hang", [0.0, 1000.0, 1e-6])],
               settings=Settings(stop_time=0.5, t_from=0.0))
    t0 = time.monotonic()
    res = sweep.run_sweep(d, {"plant": plant, "controller": built_fmus["controller"]},
                          tmp_path / "out", workers=1, progress=False, plots=[],
                          case_timeout=2.0)
    took = time.monotonic() - t0
    assert res.ran == 3 and (res.counts["ok"], res.counts["timeout"]) == (2, 1), res.counts
    rows = _rows(tmp_path / "out" / "sweep.csv")
    by_hang = {float(x["plant.hang"]): x for x in rows}
    assert by_hang[1000.0]["status"] == "timeout", rows
    assert "worker was restarted" in by_hang[1000.0]["error"]
    assert float(by_hang[1000.0]["wall_time"]) >= 2.0 + sweep.HARD_TIMEOUT_GRACE
    assert by_hang[0.0]["status"] == "ok"
    # the case after the stuck one ran on the restarted worker (one worker only)
    assert by_hang[1e-6]["status"] == "ok" and by_hang[1e-6]["worker"] != \
        by_hang[0.0]["worker"]
    assert took < 2.0 + sweep.HARD_TIMEOUT_GRACE + 120    # not 1000 s


def test_sweep_frees_a_worker_stuck_inside_a_batch(built_fmus, hanging_plant, tmp_path,
                                                   monkeypatch, batch_sizes):
    """The stuck case is the third of a batch of eight: it is the timeout row, and the
    other seven (two of them ran before it, their outcomes went with the task) run again on
    the restarted worker."""
    import orchestrator.sweep.run as sweep
    from orchestrator.sweep.design import Axis, Design, Settings

    sizes = batch_sizes
    monkeypatch.setattr(sweep, "BATCH_SECONDS", 1e3)    # every case left in one batch
    monkeypatch.setattr(sweep, "HARD_TIMEOUT_GRACE", 1.0)
    hangs = [0.0, 1e-9, 2e-9, 3e-9, 1000.0, 4e-9, 5e-9, 6e-9, 7e-9, 8e-9]
    d = Design(grid=[Axis("plant.hang", hangs)], settings=Settings(stop_time=0.5, t_from=0.0))
    t0 = time.monotonic()
    res = sweep.run_sweep(d, {"plant": hanging_plant, "controller": built_fmus["controller"]},
                          tmp_path / "out", workers=1, progress=False, plots=[],
                          case_timeout=2.0)
    took = time.monotonic() - t0
    assert sizes[:3] == [1, 1, 8], sizes
    assert res.ran == 10 and (res.counts["ok"], res.counts["timeout"]) == (9, 1), res.counts
    rows = _rows(tmp_path / "out" / "sweep.csv")
    assert [float(r["plant.hang"]) for r in rows] == hangs          # design order, one each
    status = {float(r["plant.hang"]): r["status"] for r in rows}
    assert status.pop(1000.0) == "timeout" and set(status.values()) == {"ok"}
    assert took < 2.0 + sweep.HARD_TIMEOUT_GRACE + 120    # not 1000 s


def test_sweep_batch_lost_with_its_worker_runs_again(built_fmus, hanging_plant, tmp_path,
                                                     monkeypatch, batch_sizes):
    """A case that kills its worker process every time, inside a batch: the batch is lost
    (KilledWorker: no retry allowed here). Its cases run again, those from the last one the
    worker announced one at a time with nothing else in flight: only the killer is an error
    row."""
    import dask

    import orchestrator.sweep.run as sweep
    from orchestrator.sweep.design import Axis, Design, Settings

    sizes = batch_sizes
    monkeypatch.setattr(sweep, "BATCH_SECONDS", 1e3)    # every case left in one batch
    hangs = [0.0, 1e-9, 2e-9, -1.0, 3e-9, 4e-9]
    d = Design(grid=[Axis("plant.hang", hangs)], settings=Settings(stop_time=0.5, t_from=0.0))
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        res = sweep.run_sweep(d, {"plant": hanging_plant,
                                  "controller": built_fmus["controller"]},
                              tmp_path / "out", workers=1, progress=False, plots=[])
    # the lost batch again, its suspects one per task: all four, or the last three when
    # the announcement of the killer's start reached the client before the worker died
    # (then the first, which finished before it, is a batch of its own: the next is a
    # suspect)
    assert sizes[:3] == [1, 1, 4] and sizes[3:] == [1, 1, 1, 1], sizes
    assert res.ran == 6 and (res.counts["ok"], res.counts["error"]) == (5, 1), res.counts
    rows = _rows(tmp_path / "out" / "sweep.csv")
    assert [float(r["plant.hang"]) for r in rows] == hangs
    by_hang = {float(r["plant.hang"]): r for r in rows}
    assert by_hang[-1.0]["status"] == "error"
    assert "KilledWorker" in by_hang[-1.0]["error"], by_hang[-1.0]["error"]
    assert {r["status"] for h, r in by_hang.items() if h != -1.0} == {"ok"}


# ================================================================ divergence and windows
def test_divergence_is_not_a_bound_on_q(build_dir):
    """A loop that tracks at q1 = 60 rad is fine (the reference itself passes 50 rad after
    ~300 s); the old fixed |q| <= 50 rad bound stopped it at t = 0."""
    sc = Scenario(stop_time=1.0, parameters={
        "plant.q1_0": 60.0, "plant.theta1_0": 60.0, "controller.trajectory": 1,
        "controller.q1_target": 60.0, "controller.q2_target": 1.4})
    res = run_scenario(sc, build_dir)
    assert res.complete, res.error
    assert np.all(np.abs(res["plant.q1"] - 60.0) < 0.5)


def test_paper_short_run_says_the_window_does_not_fit(cli, build_dir, tmp_path):
    r = cli("paper", "--stop-time", "0.5", "--build-dir", build_dir, "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    on = s["metrics"]["tauf_on"]
    assert on["window"] == {"from": 2.0, "to": 0.5, "fits": False}
    assert on["joints"]["1"]["rms_e"] is None and on["joints"]["2"]["max_e"] is None
    report = (tmp_path / "report.md").read_text()
    assert "not measured (the run ends at 0.5 s)" in report
    assert "did not diverge within 0.5 s" in report


def test_master_refuses_non_finite_times(built_fmus):
    from orchestrator.errors import ConfigurationError

    m = Master(hosts.loop_slaves(built_fmus))
    for kw in ({"stop_time": float("nan")}, {"stop_time": float("inf")},
               {"stop_time": 1.0, "output_interval": float("nan")},
               {"stop_time": 1.0, "wall_time_limit": -1.0}):
        with pytest.raises(ConfigurationError):
            m.run(**kw)


def test_internal_errors_are_one_line(tmp_path):
    """The last resort: an unexpected exception prints one line, not a traceback (and the
    traceback on request)."""
    env = dict(os.environ, SPACEROBOT_TRACEBACK="")
    code = ("import sys, orchestrator.cli.main as c\n"
            "def boom(args): raise RuntimeError('boom\\nsecond line')\n"
            "p = c.make_parser\n"
            "def mp():\n"
            "    ap = p(); ap._subparsers._group_actions[0].choices['report']"
            ".set_defaults(fn=boom); return ap\n"
            "c.make_parser = mp\n"
            "sys.exit(c.main(['report', 'x']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        "spacerobot report: internal error: RuntimeError: boom | second line (set "
        "SPACEROBOT_TRACEBACK=1 for the traceback)"]
