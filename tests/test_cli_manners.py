"""The command line's manners (issue 26): "did you mean", --version, defaults and help on
every option, one progress convention, one-line usage errors, ``validate`` on any FMU or
SSP, nothing overwritten silently.

Commands run through ``orchestrator.cli.main.main`` in this process (what the console
script runs) or, where the terminal matters, as a child process on a pseudo-terminal.
"""
from __future__ import annotations

import argparse
import os
import pty
import subprocess
import sys
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

from orchestrator.cli.main import main, make_parser

SPACEROBOT = str(Path(sys.executable).with_name("spacerobot"))


@pytest.fixture
def cli(capfd, monkeypatch):
    """``cli(*args)``: (exit code, stdout, stderr) of ``spacerobot ARGS`` run by ``main``."""
    def call(*args, cwd=None):
        if cwd is not None:
            monkeypatch.chdir(cwd)
        capfd.readouterr()
        try:
            rc = main([str(a) for a in args])
        except SystemExit as exc:               # argparse: --help, --version, usage errors
            rc = 0 if exc.code is None else exc.code
        out, err = capfd.readouterr()
        assert "Traceback" not in err, err[-3000:]
        return rc, out, err
    return call


@pytest.fixture(scope="module")
def build_dir(built_fmus):
    return built_fmus["plant"].parent


def one_line_error(rc, err, command="spacerobot"):
    """Exit 2, one line on stderr: '<command>: error: ... (see '<command> --help')'."""
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, (rc, err)
    assert lines[0].startswith(f"{command}: error: "), lines[0]
    assert "usage:" not in err
    return lines[0]


# ------------------------------------------------------------------ did you mean
def test_misspelt_command_option_and_choice(cli):
    line = one_line_error(*cli("simulat")[::2])
    assert "did you mean 'simulate'?" in line and line.endswith("(see 'spacerobot --help')")
    line = one_line_error(*cli("simulate", "--stop-tme", "1")[::2], "spacerobot simulate")
    assert "--stop-tme (did you mean '--stop-time'" in line
    assert line.endswith("(see 'spacerobot simulate --help')")
    line = one_line_error(*cli("sweep", "--grid", "m_payload=0:1:2", "--dryrun")[::2],
                          "spacerobot sweep")
    assert "did you mean '--dry-run'?" in line
    line = one_line_error(*cli("simulate", "--algorithm", "jacobbi")[::2], "spacerobot simulate")
    assert "did you mean 'jacobi'?" in line
    one_line_error(*cli("simulate", "--fmi", "4")[::2], "spacerobot simulate")
    one_line_error(*cli("plot")[::2], "spacerobot plot")          # a missing argument


@pytest.mark.parametrize("args,needle", [
    (["--set", "plant.m_paylod=1"], "did you mean 'plant.m_payload'?"),
    (["--set", "Kf=10"], "did you mean 'controller.Kf1' or 'controller.Kf2'?"),
    (["--set", "plnt.K1=10"], "did you mean 'plant'?"),
    (["--record", "plant.q11"], "did you mean 'plant.q1'"),
])
def test_misspelt_parameter_or_signal(cli, build_dir, tmp_path, args, needle):
    rc, out, err = cli("simulate", "--stop-time", "0.01", "--build-dir", build_dir,
                       "--out", tmp_path, *args)
    assert needle in one_line_error(rc, err, "spacerobot simulate")
    assert not list(tmp_path.iterdir())                   # refused before anything ran


def test_misspelt_sweep_axis_and_metric(cli, build_dir, tmp_path):
    rc, _, err = cli("sweep", "--grid", "m_paylod=0:1:2", "--dry-run", "--build-dir",
                     build_dir, "--out", tmp_path)
    assert "did you mean 'plant.m_payload'?" in one_line_error(rc, err, "spacerobot sweep")
    rc, _, err = cli("sweep", "--random", "controller.Kf=1:2", "--samples", "2", "--dry-run",
                     "--build-dir", build_dir, "--out", tmp_path)
    assert "did you mean 'controller.Kf1' or 'controller.Kf2'?" in err
    rc, _, err = cli("sweep", "--grid", "m_payload=0:1:2", "--plot", "joints.1.rms", "--workers",
                     "0", "--build-dir", build_dir, "--out", tmp_path, "--stop-time", "0.01")
    assert "did you mean 'joints.1.rms_e'" in one_line_error(rc, err, "spacerobot sweep")


# ------------------------------------------------------------------ --version, --help
def test_version_is_the_installed_distributions(cli):
    rc, out, _ = cli("--version")
    assert rc == 0 and out.strip() == f"spacerobot {metadata.version('spacerobot')}"


def test_every_option_has_help_and_shows_its_default():
    sub = next(a for a in make_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert len(sub.choices) >= 12
    for name, p in sub.choices.items():
        fmt = p._get_formatter()
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            assert a.help, (name, a.dest)
            if a.option_strings and a.nargs != 0:        # an option that takes a value
                assert "default" in fmt._get_help_string(a).lower(), (name, a.option_strings)


# ------------------------------------------------------------------ progress
def _on_a_terminal(args, cwd):
    """Run ``spacerobot ARGS`` with stderr on a pseudo-terminal; (exit code, stderr)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([SPACEROBOT, *map(str, args)], stdout=subprocess.DEVNULL,
                            stderr=slave, cwd=cwd)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:                 # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return proc.wait(timeout=300), b"".join(chunks).decode()


def test_progress_is_on_for_a_terminal_and_off_otherwise(build_dir, tmp_path):
    args = ["simulate", "--stop-time", "0.2", "--build-dir", build_dir, "--out", tmp_path]
    rc, err = _on_a_terminal(args, tmp_path)
    assert rc == 0 and "simulate: t = 0.2 s of 0.2 s (100 %)" in err, err
    rc, err = _on_a_terminal([*args, "--no-progress"], tmp_path)
    assert rc == 0 and "simulate: t =" not in err, err
    r = subprocess.run([SPACEROBOT, *map(str, args)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and r.stderr == "", r.stderr      # not a terminal: quiet
    r = subprocess.run([SPACEROBOT, *map(str, args), "--progress"], capture_output=True,
                       text=True, timeout=300)
    assert "simulate: t = 0.2 s of 0.2 s (100 %)" in r.stderr
    assert sorted(p.name for p in tmp_path.glob("*.csv")) == \
        ["run-2.csv", "run-3.csv", "run-4.csv", "run.csv"]


@pytest.mark.parametrize("command", ["simulate", "paper", "run-ssp", "sweep", "build",
                                     "animate", "export-ssp"])
def test_every_long_command_has_progress_and_no_progress(command):
    sub = next(a for a in make_parser()._actions if isinstance(a, argparse._SubParsersAction))
    opts = {o for a in sub.choices[command]._actions for o in a.option_strings}
    assert {"--progress", "--no-progress"} <= opts


def test_animate_tells_its_progress(cli, build_dir, tmp_path):
    assert cli("simulate", "--stop-time", "0.5", "--build-dir", build_dir, "--out",
               tmp_path)[0] == 0
    rc, out, err = cli("animate", tmp_path / "run.csv", "--fps", "10", "--progress")
    assert rc == 0 and f"wrote {tmp_path / 'run.gif'}" in out
    assert "animate: t = 0.5 s of 0.5 s (100 %)" in err, err


def test_a_build_is_announced(tmp_path):
    r = subprocess.run([SPACEROBOT, "simulate", "--stop-time", "0.01", "--build-dir",
                        tmp_path / "b", "--out", tmp_path / "r"], capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert f"building the FMI 2.0 FMUs into {tmp_path / 'b'} (missing)" in r.stderr
    assert f"built {tmp_path / 'b' / 'SpaceRobotPlant.fmu'} and " in r.stderr


# ------------------------------------------------------------------ nothing overwritten
def test_runs_get_distinct_names_and_a_taken_name_is_refused(cli, build_dir, tmp_path):
    sim = ["simulate", "--stop-time", "0.01", "--build-dir", build_dir, "--out", tmp_path]
    rc, out, _ = cli(*sim)
    assert rc == 0 and f"wrote {tmp_path / 'run.csv'} and {tmp_path / 'run.json'}" in out
    rc, out, _ = cli(*sim)
    assert rc == 0 and f"wrote {tmp_path / 'run-2.csv'}" in out
    first = (tmp_path / "run.csv").read_bytes()
    rc, _, err = cli(*sim, "--name", "run", "--stop-time", "0.02")
    assert "run.csv" in one_line_error(rc, err, "spacerobot simulate") and "--overwrite" in err
    assert (tmp_path / "run.csv").read_bytes() == first
    assert cli(*sim, "--name", "run", "--stop-time", "0.02", "--overwrite")[0] == 0
    assert (tmp_path / "run.csv").read_bytes() != first


def test_plot_animate_export_refuse_existing_files(cli, build_dir, tmp_path):
    assert cli("simulate", "--stop-time", "0.1", "--build-dir", build_dir, "--out",
               tmp_path)[0] == 0
    res = tmp_path / "run.csv"
    rc, out, _ = cli("plot", res)
    assert rc == 0 and f"wrote {tmp_path / 'run_joints.png'}" in out
    stamp = (tmp_path / "run_joints.png").stat().st_mtime_ns
    rc, _, err = cli("plot", res)
    assert "run_joints.png" in one_line_error(rc, err, "spacerobot plot")
    assert (tmp_path / "run_joints.png").stat().st_mtime_ns == stamp
    assert cli("plot", res, "--overwrite")[0] == 0
    assert cli("animate", res, "--fps", "5")[0] == 0
    rc, _, err = cli("animate", res, "--fps", "5")
    assert "run.gif" in one_line_error(rc, err, "spacerobot animate")
    ssp = tmp_path / "loop.ssp"
    assert cli("export-ssp", "--out", ssp, "--build-dir", build_dir)[0] == 0
    rc, _, err = cli("export-ssp", "--out", ssp, "--build-dir", build_dir)
    assert "loop.ssp" in one_line_error(rc, err, "spacerobot export-ssp")


def test_report_on_a_folder_of_several_results_names_them(cli, build_dir, tmp_path):
    sim = ["simulate", "--stop-time", "0.01", "--build-dir", build_dir, "--out", tmp_path]
    assert cli(*sim)[0] == 0
    assert cli("report", tmp_path)[0] == 0                       # one CSV: that one
    assert cli(*sim)[0] == 0
    for command in ("report", "plot", "animate"):
        rc, _, err = cli(command, tmp_path)
        line = one_line_error(rc, err, f"spacerobot {command}")
        assert "2 CSV files" in line and "run.csv" in line and "run-2.csv" in line


def test_paper_says_when_it_replaces_an_earlier_run(cli, build_dir, tmp_path):
    common = ["paper", "--stop-time", "0.05", "--jobs", "1", "--build-dir", build_dir,
              "--out", tmp_path / "paper"]
    rc, out, err = cli(*common)
    assert rc == 0 and "earlier paper run" not in err and "wrote" in out, err
    rc, out, err = cli(*common)
    assert rc == 0 and f"{tmp_path / 'paper'} holds an earlier paper run" in err, err
    assert "wrote" in out


def test_sweep_refuses_a_folder_of_another_study(cli, build_dir, tmp_path):
    common = ["--workers", "0", "--no-plots", "--stop-time", "0.05", "--build-dir", build_dir,
              "--out", tmp_path]
    assert cli("sweep", "--grid", "m_payload=0,1", *common)[0] == 0
    rc, out, _ = cli("sweep", "--grid", "m_payload=0,1", *common)       # the same: resumes
    assert rc == 0 and "2 from an earlier run, 0 run" in out
    # the same columns, another design (the README's grid and Monte Carlo examples)
    rc, _, err = cli("sweep", "--random", "m_payload=0:1", "--samples", "2", *common)
    assert "holds another study" in one_line_error(rc, err, "spacerobot sweep")
    rc, out, _ = cli("sweep", "--random", "m_payload=0:1", "--samples", "2", *common,
                     "--overwrite")
    assert rc == 0 and "2 run" in out


# ------------------------------------------------------------------ validate
def _foreign_fmu(tmp_path) -> Path:
    """An FMU of another tool: pythonfmu's own build of a gain block (no spacerobot build
    step), which fmpy can run."""
    script = tmp_path / "Gain.py"
    script.write_text(
        "from pythonfmu import Fmi2Causality, Fmi2Slave, Real\n\n\n"
        "class Gain(Fmi2Slave):\n"
        "    def __init__(self, **kwargs):\n"
        "        super().__init__(**kwargs)\n"
        "        self.u, self.k, self.y = 0.0, 2.0, 0.0\n"
        "        self.register_variable(Real('u', causality=Fmi2Causality.input))\n"
        "        self.register_variable(Real('k', causality=Fmi2Causality.parameter,\n"
        "                                    variability='tunable'))\n"
        "        self.register_variable(Real('y', causality=Fmi2Causality.output))\n\n"
        "    def do_step(self, t, h):\n"
        "        self.y = self.k * self.u\n"
        "        return True\n")
    subprocess.run([str(Path(sys.executable).with_name("pythonfmu")), "build", "-f",
                    str(script), "-d", str(tmp_path / "foreign")], check=True,
                   capture_output=True, timeout=300)
    return tmp_path / "foreign" / "Gain.fmu"


def _handmade_fmu(tmp_path) -> Path:
    """An FMU with several problems: a Windows binary only and a model description fmpy
    finds faults in."""
    md = ('<?xml version="1.0" encoding="UTF-8"?>\n'
          '<fmiModelDescription fmiVersion="2.0" modelName="Foreign" '
          'guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}" generationTool="handmade">\n'
          '  <CoSimulation modelIdentifier="Foreign"/>\n  <ModelVariables>\n'
          '    <ScalarVariable name="y" valueReference="1" causality="output" '
          'variability="continuous"><Real/></ScalarVariable>\n'
          '    <ScalarVariable name="k" valueReference="2" causality="parameter" '
          'variability="tunable" initial="calculated"><Real start="1"/></ScalarVariable>\n'
          '  </ModelVariables>\n  <ModelStructure><Outputs><Unknown index="1"/></Outputs>'
          '</ModelStructure>\n</fmiModelDescription>\n')
    path = tmp_path / "handmade.fmu"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", md)
        z.writestr("binaries/win64/Foreign.dll", b"MZ")
    return path


def test_validate_any_fmu_or_ssp(cli, build_dir, built_fmus, tmp_path):
    rc, out, _ = cli("validate", "--build-dir", build_dir)            # the build, as before
    assert rc == 0 and "plant: SpaceRobotPlant.fmu: 0 problem(s)" in out
    rc, out, _ = cli("validate", built_fmus["plant"], built_fmus["controller"])
    assert rc == 0 and f"{built_fmus['plant']}: 0 problem(s)" in out
    foreign = _foreign_fmu(tmp_path)
    from fmpy import simulate_fmu

    assert simulate_fmu(str(foreign), stop_time=0.01)["time"][-1] == pytest.approx(0.01)
    rc, out, _ = cli("validate", foreign)
    assert rc == 1 and f"{foreign}: 1 problem(s)" in out and "InitialUnknowns" in out
    rc, out, _ = cli("validate", _handmade_fmu(tmp_path))
    assert rc == 1 and "no binary for this platform" in out            # spacerobot's check
    assert 'initial="calculated" but provides a start value' in out     # and fmpy's
    truncated = tmp_path / "truncated.fmu"
    truncated.write_bytes(built_fmus["plant"].read_bytes()[:50_000])
    corrupt = tmp_path / "corrupt.fmu"
    data = bytearray(built_fmus["plant"].read_bytes())
    with zipfile.ZipFile(built_fmus["plant"]) as z:
        info = z.getinfo("modelDescription.xml")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start + 100:start + 110] = bytes(10)                         # CRC no longer fits
    corrupt.write_bytes(bytes(data))
    rc, out, _ = cli("validate", truncated, corrupt, built_fmus["plant"])
    assert rc == 1
    assert f"{truncated}: 1 problem(s)" in out and "not a zip archive" in out
    assert f"{corrupt}: 1 problem(s)" in out and "cannot read the archive" in out and "decompressing" in out
    assert f"{built_fmus['plant']}: 0 problem(s)" in out                # every path reported
    ssp = tmp_path / "loop.ssp"
    assert cli("export-ssp", "--out", ssp, "--build-dir", build_dir)[0] == 0
    rc, out, _ = cli("validate", ssp)
    assert rc == 0 and f"{ssp}: 0 problem(s)" in out
    broken = tmp_path / "broken.ssp"
    with zipfile.ZipFile(ssp) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            if item.filename != "SystemStructure.ssd":
                dst.writestr(item, src.read(item))
    rc, out, _ = cli("validate", broken)
    assert rc == 1 and "SystemStructure.ssd is missing" in out
    rc, _, err = cli("validate", tmp_path / "nothere.fmu")
    assert "nothere.fmu: no such file" in one_line_error(rc, err, "spacerobot validate")
