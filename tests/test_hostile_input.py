"""Nothing computed is lost, nothing from a stranger is trusted blindly (issue 25): stop
signals, closed pipes, FMUs in the wrong role, FMUs that log errors and return OK, sweeps
fed bad files, mismatched resumes, oversized designs, absurd worker counts and schedulers
that are not schedulers, archive bombs, recorded rows of one instant, windows of one sample.

In the style of tests/test_bad_input.py (its helpers are used here): real ``spacerobot``
child processes and real signals where the case is about the process, ``main`` in this
process otherwise. The exit codes are those of docs/errors.md: 2 bad input, 3 a run (or
every case of a sweep) failed, 128 + signal stopped by a signal.
"""
from __future__ import annotations

import csv
import json
import os
import resource
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_bad_input import (
    SPACEROBOT,
    _rows,
    bad_input,
    interrupt_when_stepping,
    last_line,
    run,
    start,
)

from orchestrator.cli.main import main
from orchestrator.interop import ssp

STOPS = {signal.SIGTERM: 143, signal.SIGHUP: 129, signal.SIGINT: 130}


@pytest.fixture
def cli(capfd, monkeypatch):
    """``spacerobot ARGS`` through ``main`` in this process (as test_bad_input's ``cli``)."""
    def call(*args, cwd=None):
        argv = [str(a) for a in args]
        if cwd is not None:
            monkeypatch.chdir(cwd)
        capfd.readouterr()
        try:
            rc = main(argv)
        except SystemExit as exc:
            rc = 0 if exc.code is None else exc.code
        out, err = capfd.readouterr()
        assert "Traceback" not in err and "Traceback" not in out, err[-3000:]
        return subprocess.CompletedProcess(["spacerobot", *argv], rc, out, err)
    return call


@pytest.fixture(scope="module")
def build_dir(built_fmus):
    return built_fmus["plant"].parent


def signal_when_stepping(proc, stderr_file: Path, label: str, sig, timeout=300):
    """test_bad_input.interrupt_when_stepping with any signal ``sig``."""
    return interrupt_when_stepping(proc, stderr_file, label, timeout, sig)


def start_logged(stderr_file: Path, *args):
    with open(stderr_file, "w") as err:
        return subprocess.Popen([SPACEROBOT, *map(str, args)], stdout=subprocess.PIPE,
                                stderr=err, text=True)


# ================================================================ stop signals
@pytest.mark.parametrize("sig,fmi,interface", [
    (signal.SIGTERM, 2, "cs"), (signal.SIGHUP, 2, "cs"), (signal.SIGTERM, 3, "cs"),
    (signal.SIGHUP, 3, "me"), (signal.SIGINT, 3, "me")])
def test_simulate_stop_signal_keeps_the_samples_and_exits_128_plus_signal(
        build_dir_both, tmp_path, sig, fmi, interface):
    log = tmp_path / "stderr.txt"
    p = start_logged(log, "simulate", "--stop-time", "600", "--output-interval", "0.1",
                     "--fmi", fmi, "--plant-interface", interface, "--build-dir",
                     build_dir_both, "--out", tmp_path, "--name", "stopped", "--progress")
    rc, out, err, took, t_seen = signal_when_stepping(p, log, "simulate", sig)
    assert rc == STOPS[sig], err[-2000:]
    assert took < 15
    name = signal.Signals(sig).name
    assert "INTERRUPTED" in err and name in err and "failed" not in err
    meta = json.loads((tmp_path / "stopped.json").read_text())
    assert meta["status"] == "interrupted" and meta["complete"] is False
    assert name in meta["error"]
    rows = (tmp_path / "stopped.csv").read_text().splitlines()
    t_last = float(rows[-1].split(",")[0])
    assert 0 < t_seen <= t_last < 600 and meta["samples"] == len(rows) - 1
    assert all(np.isfinite([float(x) for x in rows[-1].split(",")]))


@pytest.mark.parametrize("workers", [0, 2])
def test_sweep_sigterm_keeps_the_finished_rows_and_resumes(cli, build_dir, tmp_path, workers):
    args = ["sweep", "--grid", "m_payload=0:20:6", "--stop-time", "2", "--workers", workers,
            "--out", tmp_path, "--build-dir", build_dir, "--no-plots", "--no-progress"]
    p = start(*args)
    t0 = time.monotonic()
    while len(_rows(tmp_path / "sweep.csv")) < 1:
        assert p.poll() is None, p.communicate()
        assert time.monotonic() - t0 < 180
        time.sleep(0.1)
    kids = _descendants(p.pid)
    assert kids or not workers          # its own cluster: scheduler, nannies, workers
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 143, err[-3000:]
    assert "Traceback" not in err and "interrupted" in err and "resume" in err
    rows = _rows(tmp_path / "sweep.csv")
    assert 1 <= len(rows) < 6 and all(r["status"] == "ok" for r in rows)
    t0 = time.monotonic()               # the processes it started went with it
    while [k for k in kids if _alive(k)] and time.monotonic() - t0 < 15:
        time.sleep(0.2)
    assert not [k for k in kids if _alive(k)], kids
    again = cli(*args)
    assert again.returncode == 0, again.stderr
    assert len(_rows(tmp_path / "sweep.csv")) == 6


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (from /proc)."""
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = [], [pid]
    while todo:
        cur = todo.pop()
        kids = [k for k, par in parents.items() if par == cur]
        out += kids
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_paper_sigterm_marks_the_running_case_and_exits_143(build_dir, tmp_path):
    log = tmp_path / "stderr.txt"
    p = start_logged(log, "paper", "--stop-time", "10", "--build-dir", build_dir, "--out",
                     tmp_path, "--progress")
    rc, out, err, took, t_seen = signal_when_stepping(p, log, "paper tauf_off_B5",
                                                      signal.SIGTERM)
    assert rc == 143, err[-2000:]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["interrupted"] is True and s["cases"]["tauf_off_B5"] == "interrupted"
    meta = json.loads((tmp_path / "tauf_off_B5" / "tauf_off_B5.json").read_text())
    assert meta["status"] == "interrupted" and "SIGTERM" in meta["error"]
    assert "INTERRUPTED" in (tmp_path / "report.md").read_text()


def test_run_ssp_sigterm(build_dir, built_fmus, tmp_path):
    arc = ssp.export_ssp(tmp_path / "ok.ssp", None, stop_time=4.0, fmus=built_fmus)
    log = tmp_path / "stderr.txt"
    p = start_logged(log, "run-ssp", arc, "--tool", "fmpy", "--stop-time", "60", "--out",
                     tmp_path, "--name", "int", "--progress")
    rc, out, err, took, t_seen = signal_when_stepping(p, log, "run-ssp fmpy", signal.SIGTERM)
    assert rc == 143, err[-2000:]
    meta = json.loads((tmp_path / "int.json").read_text())
    assert meta["status"] == "interrupted"
    rows = (tmp_path / "int.csv").read_text().splitlines()
    assert len(rows) > 2 and t_seen <= float(rows[-1].split(",")[0]) < 60


def test_a_signal_while_the_results_are_written_is_still_an_interrupted_exit(
        cli, build_dir, tmp_path, monkeypatch):
    """A real SIGTERM to this process after the run's last step, while its CSV is being
    written: the results are written in full, and the exit is 143, never 0."""
    import orchestrator.output.results as results

    real = results.write_result

    def write_and_signal(*a, **kw):
        os.kill(os.getpid(), signal.SIGTERM)     # caught by INTERRUPT: a flag, no exception
        return real(*a, **kw)

    monkeypatch.setattr(results, "write_result", write_and_signal)
    r = cli("simulate", "--stop-time", "0.5", "--build-dir", build_dir, "--out", tmp_path,
            "--name", "late")
    assert r.returncode == 143, r.stderr
    assert "INTERRUPTED" in r.stderr and "written in full" in r.stderr
    meta = json.loads((tmp_path / "late.json").read_text())
    assert meta["complete"] is True and meta["samples"] == 51


@pytest.mark.parametrize("reader", ["head -1", "true"])
@pytest.mark.parametrize("command", ["simulate", "paper"])
def test_a_closed_stdout_ends_quietly(build_dir, tmp_path, reader, command):
    """``spacerobot ... | head -1`` (and a reader that reads nothing): no 'Broken pipe',
    no traceback, the command finishes its files and exits as it would have."""
    args = {"simulate": f"simulate --stop-time 1 --name piped --out {tmp_path}",
            "paper": f"paper --stop-time 1 --out {tmp_path}"}[command]
    sh = (f"set -o pipefail; (sleep 0.5; {SPACEROBOT} {args} --build-dir {build_dir}) "
          f"| {reader}")
    r = subprocess.run(["bash", "-c", sh], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Broken pipe" not in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert "BrokenPipeError" not in r.stderr and "Exception ignored" not in r.stderr
    if command == "simulate":
        assert json.loads((tmp_path / "piped.json").read_text())["complete"] is True
    else:
        assert (tmp_path / "report.md").exists() and (tmp_path / "tauf_on" / "tauf_on.csv").exists()


def test_a_full_disk_is_exit_2_naming_the_file(cli, build_dir, tmp_path):
    """ENOSPC (/dev/full stands for a full disk) while the results or the sweep table are
    written: exit 2 naming the file, no traceback; a device is never read as a table."""
    out = tmp_path / "full"
    out.mkdir()
    (out / "run.csv").symlink_to("/dev/full")
    bad_input(cli("simulate", "--stop-time", "0.2", "--build-dir", build_dir, "--out", out,
                  "--name", "run", "--overwrite"),                  # run.csv: a full disk
              str(out / "run.csv"), "No space left")
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "sweep.csv").symlink_to("/dev/zero")
    bad_input(cli("sweep", "--grid", "m_payload=0,1", "--stop-time", "0.2", "--workers", 0,
                  "--build-dir", build_dir, "--out", sweep, "--no-plots"),
              str(sweep / "sweep.csv"), "not a regular file")


# ================================================================ FMUs in the wrong role
def test_fmus_in_the_wrong_role_are_refused_naming_what_is_missing(cli, build_dir_both,
                                                                   tmp_path):
    d = Path(build_dir_both)
    plant2, ctrl2 = d / "SpaceRobotPlant.fmu", d / "FlexJointController.fmu"
    plant3, ctrl3 = d / "fmi3" / "SpaceRobotPlant.fmu", d / "fmi3" / "FlexJointController.fmu"
    for args, needles in (
            (["--plant-fmu", ctrl2], ["FlexJointController.fmu", "plant", "q1", "theta1"]),
            (["--controller-fmu", plant2], ["SpaceRobotPlant.fmu", "controller", "tau1"]),
            (["--plant-fmu", ctrl3, "--controller-fmu", plant3], ["plant", "controller"]),
            (["--fmi", "3", "--plant-fmu", ctrl2], ["plant", "q1"])):
        r = cli("simulate", "--stop-time", "0.1", "--build-dir", d, "--out", tmp_path, *args)
        line = bad_input(r, *needles)
        assert "internal error" not in line and "KeyError" not in line
    swapped = tmp_path / "swapped"
    swapped.mkdir()
    shutil.copy(ctrl2, swapped / "SpaceRobotPlant.fmu")
    shutil.copy(plant2, swapped / "FlexJointController.fmu")
    bad_input(cli("sweep", "--grid", "m_payload=0,1", "--stop-time", "0.1", "--workers", 0,
                  "--build-dir", swapped, "--out", tmp_path / "sw", "--no-plots"),
              "cannot be the plant FMU")


@pytest.fixture(scope="module")
def no_shim_plants(tmp_path_factory):
    """The plant built without the status shim (pythonfmu returns OK after logging an
    error): FMI 2.0 and FMI 3.0 (CS and ME in one FMU)."""
    from spacerobot_build.build_fmus import build_fmu

    d = tmp_path_factory.mktemp("noshim")
    with pytest.warns(UserWarning, match="without the FMI status shim"):
        return {2: build_fmu("fmu_plant", d, shim=False, fmi_version=2),
                3: build_fmu("fmu_plant", d, shim=False, fmi_version=3)}


@pytest.mark.parametrize("fmi,interface", [(2, "cs"), (3, "cs"), (3, "me")])
@pytest.mark.parametrize("setting", ["plant.K1=-1", "plant.m0=-5", "plant.max_substep=0"])
def test_an_error_logged_with_status_ok_is_a_failure(cli, build_dir_both, no_shim_plants,
                                                     tmp_path, fmi, interface, setting):
    r = cli("simulate", "--stop-time", "0.5", "--fmi", fmi, "--plant-interface", interface,
            "--plant-fmu", no_shim_plants[fmi], "--build-dir", build_dir_both, "--set",
            setting, "--out", tmp_path, "--name", "bad")
    assert r.returncode == 3, (r.stdout[-2000:], r.stderr[-2000:])
    assert "INCOMPLETE" in r.stderr and setting.split("=")[0].split(".")[1] in r.stderr
    meta = json.loads((tmp_path / "bad.json").read_text())
    assert meta["complete"] is False and meta["status"] == "failed"
    assert "logged" in meta["error"]


def test_a_no_shim_plant_with_good_parameters_still_runs(cli, build_dir_both, no_shim_plants,
                                                        tmp_path):
    r = cli("simulate", "--stop-time", "0.5", "--fmi", 3, "--plant-interface", "me",
            "--plant-fmu", no_shim_plants[3], "--build-dir", build_dir_both, "--out",
            tmp_path, "--name", "good")
    assert r.returncode == 0, r.stderr
    q1 = [float(row["plant.q1 [rad]"]) for row in csv.DictReader(open(tmp_path / "good.csv"))]
    assert len(q1) == 51 and q1[-1] != q1[0]           # the plant moves


def test_an_error_logged_mid_run_stops_the_compiled_loop_too(built_fmus):
    """Both stepping loops read the slave's count of logged errors after each FMI call: a
    message logged with status Error while the run steps (here the count is raised from
    another thread, as the FMU's logger callback raises it) stops the run at that call,
    kept and marked failed, whichever loop runs."""
    from orchestrator.cosim.master import Master, Slave

    for compiled in (True, False):
        slaves = [Slave("plant", built_fmus["plant"]),
                  Slave("controller", built_fmus["controller"])]
        m = Master(slaves)
        m.compiled_loop = compiled
        ticks: list = []

        def progress(t, s=slaves[1], ticks=ticks):
            ticks.append(t)
            if len(ticks) == 200:          # 2 s simulated: the FMU "logs" an error now
                threading.Timer(0.05, lambda: setattr(s.logged_errors, "value", 1)).start()

        res = m.run(200.0, output_interval=0.01, progress=progress)
        assert m.ran_compiled is compiled
        assert not res.complete and res.status == "failed", res.error
        assert "controller" in res.error and "logged" in res.error
        assert 1.9 < res.time[-1] < 199.0 and np.all(np.isfinite(res["plant.q1"]))


# ================================================================ sweeps
def test_sweep_files_that_are_not_utf8_are_usage_errors(cli, build_dir, tmp_path):
    cfg = tmp_path / "study.toml"
    cfg.write_bytes(b"\xff\xfe[grid]\x00m_payload = [0, 1]\n")
    bad_input(cli("sweep", cfg, "--build-dir", build_dir, "--out", tmp_path / "o"),
              str(cfg), "UTF-8")
    out = tmp_path / "t"
    out.mkdir()
    (out / "sweep.csv").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00binary")
    for extra in ([], ["--dry-run"]):
        bad_input(cli("sweep", "--grid", "m_payload=0,1", "--stop-time", "0.2", "--workers", 0,
                      "--build-dir", build_dir, "--out", out, "--no-plots", *extra),
                  str(out / "sweep.csv"), "UTF-8")
    (out / "sweep.csv").write_bytes(b"case,case_id\n1,\x00\x00\n")
    r = cli("sweep", "--grid", "m_payload=0,1", "--stop-time", "0.2", "--workers", 0,
            "--build-dir", build_dir, "--out", out, "--no-plots")
    bad_input(r, str(out / "sweep.csv"))
    r = cli("sweep", "--grid", "m_payload=0,1", "--stop-time", "0.2", "--workers", 0,
            "--build-dir", build_dir, "--out", out, "--no-plots", "--overwrite")
    assert r.returncode == 0, r.stderr
    assert (out / "sweep.csv.bak").read_bytes().startswith(b"case,case_id")


@pytest.mark.parametrize("change,needle", [
    (["--stop-time", "0.3"], "stop_time"),
    (["--step", "0.0005"], "base_step"),
    (["--algorithm", "jacobi"], "algorithm"),
    (["--output-interval", "0.02"], "output_interval"),
    (["--plant-step", "0.002"], "plant_step"),
    (["--t-from", "0.1"], "t_from"),
    (["--set", "plant.B1=0.5"], "plant.B1"),
])
def test_sweep_resume_refuses_other_settings(cli, build_dir, tmp_path, change, needle):
    base = ["sweep", "--grid", "m_payload=0,1", "--stop-time", "0.2", "--workers", 0,
            "--build-dir", build_dir, "--out", tmp_path, "--no-plots", "--no-progress",
            "--set", "plant.B1=0.25"]
    assert cli(*base).returncode == 0
    before = (tmp_path / "sweep.csv").read_bytes()
    args = list(base)
    if change[0] == "--set":
        args[-1] = change[1]
    elif change[0] in args:
        args[args.index(change[0]) + 1] = change[1]
    else:
        args += change
    line = bad_input(cli(*args), needle, "--overwrite", str(tmp_path / "sweep.csv"))
    assert "internal error" not in line
    assert (tmp_path / "sweep.csv").read_bytes() == before      # untouched
    r = cli(*args, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert len(_rows(tmp_path / "sweep.csv")) == 2
    # the same settings resume, also with a larger design
    r = cli(*[a if a != "m_payload=0,1" else "m_payload=0,1,2" for a in args])
    assert r.returncode == 0 and "2 already in" in r.stderr, r.stderr


def test_sweep_resume_refuses_another_fmi_version(cli, build_dir_both, tmp_path):
    base = ["sweep", "--grid", "m_payload=0,1", "--stop-time", "0.2", "--workers", 0,
            "--out", tmp_path, "--no-plots", "--no-progress"]
    assert cli(*base, "--build-dir", build_dir_both).returncode == 0
    bad_input(cli(*base, "--build-dir", Path(build_dir_both) / "fmi3"), "FMI version",
              "--overwrite")


@pytest.mark.parametrize("args,needles", [
    (["--grid", "m_payload=0:1:100000000"], ["100,000,000", "--max-cases"]),
    (["--grid", "m_payload=0:1:1000", "--grid", "plant.K1=1:2:1000"],
     ["1,000,000 cases", "--max-cases"]),
    (["--random", "m_payload=0:1", "--samples", "1000000000000"], ["samples", "--max-cases"]),
    (["--grid", "m_payload=0:1:1e300"], ["m_payload"]),
    (["--grid", "m_payload=0:1:inf"], ["m_payload"]),
    (["--grid", "m_payload=0:1:50", "--max-cases", "10"], ["50", "10"]),
])
def test_sweep_design_size_is_capped_before_anything_is_made(tmp_path, build_dir, args,
                                                             needles):
    t0 = time.monotonic()
    r = run("sweep", *args, "--dry-run", "--build-dir", build_dir, "--out", tmp_path,
            timeout=60)
    took = time.monotonic() - t0
    bad_input(r, *needles)
    assert took < 30
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss      # kB, largest child
    assert peak < 1_000_000, peak


def test_sweep_design_size_in_a_toml_file_and_raised_limit(cli, build_dir, tmp_path):
    cfg = tmp_path / "big.toml"
    cfg.write_text("[grid]\nm_payload = {start = 0, stop = 1, num = 100000000}\n")
    bad_input(cli("sweep", cfg, "--dry-run", "--build-dir", build_dir), "m_payload",
              "--max-cases")
    cfg.write_text("[sweep]\nmax_cases = 120000\n[grid]\nm_payload = {start = 0, stop = 1, "
                   "num = 300}\n\"plant.K1\" = {start = 100, stop = 300, num = 400}\n")
    r = cli("sweep", cfg, "--dry-run", "--build-dir", build_dir, "--out", tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("120000 cases"), r.stderr
    bad_input(cli("sweep", cfg, "--dry-run", "--max-cases", "1000", "--build-dir",
                  build_dir), "120,000", "1,000")


@pytest.mark.parametrize("workers", ["100000", "99999999999"])
def test_sweep_workers_beyond_the_machine_are_refused(tmp_path, build_dir, workers):
    t0 = time.monotonic()
    r = run("sweep", "--grid", "m_payload=0,1", "--workers", workers, "--build-dir",
            build_dir, "--out", tmp_path, timeout=60)
    bad_input(r, "--workers", "at most")
    assert time.monotonic() - t0 < 30
    assert not (tmp_path / "sweep.csv").exists()


class _Server:
    """A loopback server that is not a Dask scheduler: 'http' answers HTTP (garbage to
    Dask), 'silent' accepts and never answers. Stops itself after ``life`` s."""

    def __init__(self, kind: str, life: float = 120.0):
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.sock.settimeout(0.5)
        self.port = self.sock.getsockname()[1]
        self.kind, self.end, self.conns = kind, time.monotonic() + life, []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        while time.monotonic() < self.end:
            try:
                c, _ = self.sock.accept()
            except OSError:
                continue
            self.conns.append(c)
            if self.kind == "http":
                try:
                    c.recv(4096)
                    c.sendall(b"HTTP/1.0 400 Bad Request\r\nContent-Type: text/html\r\n\r\n"
                              + b"<html>" + b"\xff" * 4096 + b"</html>")
                except OSError:
                    pass
        for c in self.conns:
            c.close()
        self.sock.close()


@pytest.mark.parametrize("address,needle", [
    ("foo", "HOST:PORT"), ("tcp://", "HOST:PORT"), ("tcp://127.0.0.1:99999", "port"),
    ("http://127.0.0.1:8786", "protocol"), ("tcp://127.0.0.1:80:80", "HOST:PORT"),
    ("tcp://bad host:8786", "HOST:PORT"),
])
def test_sweep_malformed_scheduler_address(cli, build_dir, tmp_path, address, needle):
    bad_input(cli("sweep", "--grid", "m_payload=0,1", "--scheduler", address, "--build-dir",
                  build_dir, "--out", tmp_path), "--scheduler", needle)


@pytest.mark.parametrize("kind", ["http", "silent", "closed"])
def test_sweep_scheduler_that_is_not_one_gives_an_error_within_the_timeout(
        tmp_path, build_dir, kind):
    if kind == "closed":
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        s.close()                               # nothing listens there
    else:
        port = _Server(kind).port
    t0 = time.monotonic()
    r = run("sweep", "--grid", "m_payload=0,1", "--stop-time", "0.2", "--scheduler",
            f"tcp://127.0.0.1:{port}", "--connect-timeout", "4", "--build-dir", build_dir,
            "--out", tmp_path, "--no-plots", timeout=120)
    took = time.monotonic() - t0
    line = bad_input(r, f"127.0.0.1:{port}")
    assert "internal error" not in line and "EiB" not in line
    assert took < 4 + 25, took          # the timeout, the start-up and the FMU checks


def test_sweep_ctrl_c_while_connecting(tmp_path, build_dir):
    srv = _Server("silent")
    p = start("sweep", "--grid", "m_payload=0,1", "--stop-time", "0.2", "--scheduler",
              f"tcp://127.0.0.1:{srv.port}", "--connect-timeout", "100", "--build-dir",
              build_dir, "--out", tmp_path, "--no-plots")
    t0 = time.monotonic()
    while not srv.conns:
        assert p.poll() is None, p.communicate()
        assert time.monotonic() - t0 < 60
        time.sleep(0.1)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    t1 = time.monotonic()
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert time.monotonic() - t1 < 10
    assert "Traceback" not in err and "interrupted" in err


@pytest.mark.parametrize("workers", [0, 2])
def test_sweep_of_which_every_case_failed_exits_3(cli, build_dir, tmp_path, workers):
    r = cli("sweep", "--grid", "m_payload=0,1", "--set", "plant.K1=-1", "--stop-time", "0.2",
            "--workers", workers, "--build-dir", build_dir, "--out", tmp_path, "--no-plots",
            "--no-progress")
    assert r.returncode == 3, r.stderr
    assert "every case" in last_line(r) and "K1" in last_line(r)
    assert [row["status"] for row in _rows(tmp_path / "sweep.csv")] == ["failed", "failed"]
    # some cases fine: the table tells which failed, the sweep itself ran
    r = cli("sweep", "--grid", "plant.K1=-1,200", "--stop-time", "0.2", "--workers", 0,
            "--build-dir", build_dir, "--out", tmp_path / "mixed", "--no-plots",
            "--no-progress")
    assert r.returncode == 0, r.stderr


# ================================================================ archives from strangers
def _with_member(src: Path, dest: Path, name: str, data: bytes = b"x", mode: int | None = None,
                 compress=zipfile.ZIP_DEFLATED) -> Path:
    shutil.copy(src, dest)
    with zipfile.ZipFile(dest, "a", compress) as z:
        zi = zipfile.ZipInfo(name)
        zi.compress_type = compress
        if mode is not None:
            zi.create_system, zi.external_attr = 3, mode << 16
        z.writestr(zi, data)
    return dest


def _zeros_member(src: Path, dest: Path, megabytes: int) -> Path:
    shutil.copy(src, dest)
    with zipfile.ZipFile(dest, "a", zipfile.ZIP_DEFLATED) as z, \
            z.open("resources/zeros.bin", "w") as f:
        chunk = bytes(1 << 20)
        for _ in range(megabytes):
            f.write(chunk)
    return dest


def _claiming(src: Path, dest: Path, claimed: int) -> Path:
    """A copy of ``src`` with a small member whose headers claim ``claimed`` bytes."""
    _with_member(src, dest, "resources/claim.bin", bytes(1000))
    data = bytearray(dest.read_bytes())
    struct.pack_into("<I", data, data.rfind(b"PK\x01\x02") + 24, claimed)
    struct.pack_into("<I", data, data.rfind(b"PK\x03\x04") + 22, claimed)
    dest.write_bytes(bytes(data))
    return dest


@pytest.fixture(scope="module")
def hostile(built_fmus, tmp_path_factory):
    d = tmp_path_factory.mktemp("hostile")
    plant = built_fmus["plant"]
    out = {
        "bomb": _zeros_member(plant, d / "bomb.fmu", 200),     # 200 MB of zeros, ~0.2 MB
        "claims": _claiming(plant, d / "claims.fmu", 4_000_000_000),
        "link": _with_member(plant, d / "link.fmu", "resources/passwd", b"/etc/passwd",
                             0o120777),
        "fifo": _with_member(plant, d / "fifo.fmu", "resources/fifo", b"", 0o010644),
        "chardev": _with_member(plant, d / "chardev.fmu", "resources/null", b"", 0o020666),
        "dotdot": _with_member(plant, d / "dotdot.fmu", "resources/../../escaped.txt"),
        "absolute": _with_member(plant, d / "absolute.fmu", "/tmp/spacerobot-escaped.txt"),
    }
    shutil.copy(plant, d / "many.fmu")
    with zipfile.ZipFile(d / "many.fmu", "a") as z:
        for i in range(10_001):
            z.writestr(f"resources/many/{i}", b"")
    out["many"] = d / "many.fmu"
    assert out["bomb"].stat().st_size < 2_000_000
    return out


@pytest.mark.parametrize("kind,needle,env", [
    ("bomb", "unpacks to", {"SPACEROBOT_MAX_ARCHIVE_BYTES": "50M"}),
    ("claims", "unpacks to", {}),                         # the default limit
    ("link", "symbolic link", {}),
    ("fifo", "device, FIFO", {}),
    ("chardev", "device, FIFO", {}),
    ("dotdot", "outside the archive", {}),
    ("absolute", "outside the archive", {}),
    ("many", "members", {}),
    ("many", "members", {"SPACEROBOT_MAX_ARCHIVE_ENTRIES": "100"}),
])
def test_hostile_fmu_archives_are_refused_before_extraction(cli, build_dir, hostile, tmp_path,
                                                            monkeypatch, kind, needle, env):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)
    t0 = time.monotonic()
    r = cli("simulate", "--stop-time", "0.1", "--plant-fmu", hostile[kind], "--build-dir",
            build_dir, "--out", tmp_path / "o")
    assert time.monotonic() - t0 < 20
    bad_input(r, str(hostile[kind]), needle)
    assert not list((tmp_path / "tmp").iterdir())        # nothing was extracted
    assert not Path("/tmp/spacerobot-escaped.txt").exists()


def test_the_limits_can_be_raised(build_dir, hostile, tmp_path):
    def simulate(fmu, **env):
        r = subprocess.run([SPACEROBOT, "simulate", "--stop-time", "0.1", "--plant-fmu", fmu,
                            "--build-dir", build_dir, "--out", tmp_path],
                           capture_output=True, text=True, timeout=300,
                           env=dict(os.environ, **env))
        assert "Traceback" not in r.stderr, r.stderr
        return r

    assert simulate(hostile["many"], SPACEROBOT_MAX_ARCHIVE_ENTRIES="20000").returncode == 0
    r = simulate(hostile["bomb"], SPACEROBOT_MAX_ARCHIVE_BYTES="300M")
    assert r.returncode == 0, r.stderr
    bad_input(simulate(hostile["bomb"], SPACEROBOT_MAX_ARCHIVE_BYTES="lots"),
              "SPACEROBOT_MAX_ARCHIVE_BYTES")
    bad_input(simulate(hostile["bomb"], SPACEROBOT_MAX_ARCHIVE_ENTRIES="-3"),
              "SPACEROBOT_MAX_ARCHIVE_ENTRIES")


def test_hostile_fmus_inside_an_ssp_and_a_sweep(cli, build_dir, built_fmus, hostile, tmp_path,
                                                monkeypatch):
    good = ssp.export_ssp(tmp_path / "ok.ssp", None, stop_time=4.0, fmus=built_fmus)
    for kind in ("claims", "link", "dotdot"):
        arc = tmp_path / f"{kind}.ssp"
        with zipfile.ZipFile(good) as zin, zipfile.ZipFile(arc, "w") as z:
            for item in zin.namelist():
                blob = zin.read(item)
                if item.endswith("Plant.fmu"):
                    blob = hostile[kind].read_bytes()
                z.writestr(item, blob)
        for tool in ("fmpy", "libcosim"):
            bad_input(cli("run-ssp", arc, "--tool", tool, "--stop-time", "0.1", "--out",
                          tmp_path / "o"), str(arc))
        r = cli("validate-ssp", arc)
        assert r.returncode == 1 and str(arc) in r.stdout, r.stdout
    zipped = tmp_path / "zipped.ssp"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(zipped, "w") as z:
        for item in zin.namelist():
            z.writestr(item, zin.read(item))
        z.writestr("resources/../../up.txt", b"x")
    bad_input(cli("run-ssp", zipped, "--tool", "fmpy", "--stop-time", "0.1", "--out",
                  tmp_path / "o"), "outside the archive")
    folder = tmp_path / "build"
    folder.mkdir()
    shutil.copy(hostile["claims"], folder / "SpaceRobotPlant.fmu")
    shutil.copy(built_fmus["controller"], folder / "FlexJointController.fmu")
    bad_input(cli("sweep", "--grid", "m_payload=0,1", "--workers", 0, "--build-dir", folder,
                  "--out", tmp_path / "sw"), "unpacks to")


def test_a_sound_fmu_is_extracted_as_before(built_fmus, tmp_path):
    from orchestrator.checks import safe_extract

    safe_extract(built_fmus["plant"], tmp_path)
    with zipfile.ZipFile(built_fmus["plant"]) as z:
        names = [n for n in z.namelist() if not n.endswith("/")]
    assert all((tmp_path / n).is_file() for n in names)


# ================================================================ recorded rows
@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("fmi", [2, 3])
def test_each_recorded_row_is_one_instant(cli, build_dir_both, tmp_path, algorithm, fmi):
    r = cli("simulate", "--stop-time", "5", "--algorithm", algorithm, "--fmi", fmi,
            "--build-dir", build_dir_both, "--out", tmp_path, "--name", "rows")
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(open(tmp_path / "rows.csv")))
    assert len(rows) == 501
    for i in (1, 2):
        tau = np.array([float(x[f"controller.tau{i} [N.m]"]) for x in rows])
        ts = np.array([float(x[f"controller.tau_s{i} [N.m]"]) for x in rows])
        tf = np.array([float(x[f"controller.tau_f{i} [N.m]"]) for x in rows])
        assert np.any(tf != 0)
        assert np.array_equal(tau, ts + tf), np.abs(tau - ts - tf).max()     # bit-exact


def test_a_window_of_one_sample_is_not_measured(cli, build_dir, tmp_path):
    """``paper --stop-time 2``: the RMS window [2 s, 2 s] has one sample: n/a, never
    PASS."""
    r = cli("paper", "--stop-time", "2", "--build-dir", build_dir, "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "report.md").read_text()
    rms = [ln for ln in text.splitlines() if ln.startswith("| RMS e over")]
    assert len(rms) == 2 and all(ln.rstrip().endswith("| n/a |") for ln in rms), rms
    assert "PASS" not in "".join(rms)
    m = json.loads((tmp_path / "tauf_on" / "tauf_on.json").read_text())["metrics"]
    assert m["joints"]["1"]["rms_e"] is None and m["window"]["fits"] is False


def test_window_metrics_need_two_samples():
    from orchestrator.analysis.metrics import joint_metrics

    t = np.array([0.0, 1.0, 2.0])
    one = joint_metrics(t, np.ones(3), np.ones(3), np.ones(3), t_from=2.0)
    assert one["rms_e"] is None and one["max_e"] is None and one["rms_defl"] is None
    two = joint_metrics(t, np.ones(3), np.ones(3), np.ones(3), t_from=1.0)
    assert two["rms_e"] == 1.0 and two["max_e"] == 1.0
    none = joint_metrics(t, np.ones(3), np.ones(3), np.ones(3), t_from=3.0)
    assert none["rms_e"] is None


def test_sweep_default_window_holds_two_samples():
    from orchestrator.sweep.design import Settings
    from orchestrator.sweep.run import check_settings, metrics_window

    assert metrics_window(Settings(stop_time=2.0))[0] == 0.0        # [2 s, 2 s]: one sample
    assert metrics_window(Settings(stop_time=2.01))[0] == 2.0
    from orchestrator.errors import ConfigurationError
    with pytest.raises(ConfigurationError, match="t_from"):
        check_settings(Settings(stop_time=2.0, t_from=2.0))
    check_settings(Settings(stop_time=2.0, t_from=1.99))


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
