"""The command line and the main job (paper reproduction) through the built FMUs."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fmu_controller.laws import ControllerParams
from fmu_plant.dynamics import PlantParams
from orchestrator.analysis import stability
from orchestrator.cli.main import main

SPACEROBOT = str(Path(sys.executable).with_name("spacerobot"))


# pytest-xdist (--dist loadgroup): one worker runs the paper job once (module fixture
# paper_out) for all its tests.
pytestmark = pytest.mark.xdist_group("cli_paper")


@pytest.fixture(scope="module")
def build_dir(built_fmus):
    return str(built_fmus["plant"].parent)


@pytest.fixture(scope="module")
def paper_out(build_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--out", str(out), "--build-dir", build_dir]) == 0
    return out


def test_every_command_has_help(capsys):
    """The installed script's --help lists every command; each command's --help (main() in
    this process, which is what the script runs) exits 0 with its usage line."""
    r = subprocess.run([SPACEROBOT, "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    from orchestrator.cli.main import make_parser

    sub = next(a for a in make_parser()._actions if a.dest == "command")
    cmds = list(sub.choices)
    assert {"build", "simulate", "plot", "animate", "report", "validate", "paper", "export-ssp",
            "env", "sweep"} <= set(cmds)
    for c in cmds:
        assert c in r.stdout
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_:
            main([c, "--help"])
        assert exit_.value.code == 0, c
        assert "usage: spacerobot " + c in capsys.readouterr().out, c


def test_paper_targets_tau_f_on(paper_out):
    m = json.loads((paper_out / "summary.json").read_text())["metrics"]["tauf_on"]
    for j in ("1", "2"):
        jm = m["joints"][j]
        assert jm["settle_005"] <= 1.0                  # joints into 0.05 rad within 1 s
        assert jm["settle_defl"] is not None and jm["settle_defl"] <= 3.0   # rotors, 0.01 rad
        assert jm["rms_e"] < 0.01                      # RMS e over [2 s, 20 s]
    assert m["complete"] and not m["diverged"]


def test_paper_tau_f_off_is_detected_unstable_with_reason(paper_out):
    s = json.loads((paper_out / "summary.json").read_text())
    off = s["metrics"]["tauf_off"]
    assert off["diverged"] and off["diverged_at"] < 20.0
    assert s["stable"]["tauf_off"] is False
    report = (paper_out / "report.md").read_text()
    assert "UNSTABLE" in report and "coefficient of s^3 is zero" in report
    assert "cannot hold on its own model" in report
    # with joint damping B = 5 the tau_f-off loop is stable and tracks
    assert s["stable"]["tauf_off_B5"] is True
    b5 = s["metrics"]["tauf_off_B5"]
    assert b5["complete"] and all(b5["joints"][j]["rms_e"] < 0.01 for j in ("1", "2"))


def test_paper_shows_what_each_part_contributes(paper_out):
    m = json.loads((paper_out / "summary.json").read_text())["metrics"]
    for case in ("nn_off", "frozen_c_sigma", "design_K1_6"):
        assert m[case]["complete"], case
    # the network improves tracking over the Kv*s baseline
    for j in ("1", "2"):
        assert m["tauf_on"]["joints"][j]["rms_e"] < 0.7 * m["nn_off"]["joints"][j]["rms_e"]
    for f in ("fig3_joints_tauf_on.png", "fig4_rotors_tauf_on.png", "fig5_joints_tauf_off.png",
              "fig6_rotors_tauf_off.png", "paper_summary.png", "report.md",
              "tauf_on/tauf_on.csv", "tauf_on/tauf_on.json"):
        assert (paper_out / f).stat().st_size > 0, f


def test_linear_analysis_matches_design_fact():
    """tau_f off, B = 0: no s^3 term for every gain choice; Kf or B restores it."""
    for Kv, Lam in ((25, 5), (5, 1), (100, 20)):
        a = stability.joint_polynomial(10.0, 0.5, 200.0, 0.0, Kv, Lam, 0.0)
        assert a[1] == 0.0 and not stability.hurwitz(a)[0]
    assert stability.hurwitz(stability.joint_polynomial(10.0, 0.5, 200.0, 0.0, 25, 5, 10))[0]
    assert stability.hurwitz(stability.joint_polynomial(10.0, 0.5, 200.0, 5.0, 25, 5, 0.0))[0]
    ev = stability.frozen_time_eigenvalues(PlantParams(), ControllerParams(enable_fast=False),
                                           0.0)
    assert ev.real.max() > 0.5


def test_simulate_then_plot_animate_report(build_dir, tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(["simulate", "--stop-time", "1", "--set", "plant.m_payload=2",
               "--set", "Kv1=30", "--tau-f", "on", "--nn", "on", "--out", str(out),
               "--name", "demo", "--build-dir", build_dir])
    assert rc == 0
    text = capsys.readouterr().out
    assert "demo" in text and "settle 0.05" in text
    meta = json.loads((out / "demo.json").read_text())
    assert meta["fmus"]["plant"]["parameters"]["m_payload"] == 2.0
    assert meta["fmus"]["controller"]["parameters"]["Kv1"] == 30.0
    assert main(["plot", str(out / "demo.csv")]) == 0        # named after the result
    assert (out / "demo_joints.png").exists() and (out / "demo_rotors.png").exists()
    assert f"wrote {out / 'demo_joints.png'}" in capsys.readouterr().out
    assert main(["animate", str(out / "demo.csv"), "--duration", "0.5", "--fps", "10"]) == 0
    assert (out / "demo.gif").stat().st_size > 1000
    assert f"wrote {out / 'demo.gif'}" in capsys.readouterr().out
    assert main(["report", str(out / "demo.csv")]) == 0
    assert "| demo | 1 |" in capsys.readouterr().out


def test_simulate_records_chosen_signals(build_dir, tmp_path):
    rc = main(["simulate", "--stop-time", "0.2", "--record", "plant.Lz,plant.xe",
               "--record", "controller.w_norm", "--out", str(tmp_path), "--build-dir", build_dir])
    assert rc == 0
    header = (tmp_path / "run.csv").read_text().splitlines()[0]
    cols = [h.split(" [")[0] for h in header.split(",")[1:]]
    assert cols[:3] == ["plant.Lz", "plant.xe", "controller.w_norm"]
    assert "plant.q1" in cols and "controller.tau1" in cols       # needed by the metrics
    assert "plant.energy" not in cols and "controller.s1" not in cols
    assert main(["simulate", "--stop-time", "0.2", "--record", "plant.nope", "--out",
                 str(tmp_path), "--build-dir", build_dir]) == 2


def test_simulate_reports_divergence_with_exit_code(build_dir, tmp_path, capsys):
    rc = main(["simulate", "--tau-f", "off", "--out", str(tmp_path), "--build-dir", build_dir])
    assert rc == 3
    err = capsys.readouterr().err
    assert "INCOMPLETE" in err and "exceeds the bound" in err
    meta = json.loads((tmp_path / "run.json").read_text())
    assert meta["complete"] is False and meta["diverged"]["time"] > 1.0


@pytest.mark.parametrize("args,needle", [
    (["--set", "K1=5"], "ambiguous"),
    (["--set", "nonsense=1"], "unknown parameter 'nonsense'"),
    (["--set", "controller.enable_fast=maybe"], "enable_fast"),
    (["--controller-step", "0.0015"], "integer multiple"),
])
def test_simulate_bad_options_give_clear_errors(build_dir, tmp_path, capsys, args, needle):
    rc = main(["simulate", "--stop-time", "0.1", "--out", str(tmp_path), "--build-dir",
               build_dir] + args)
    assert rc == 2
    assert needle in capsys.readouterr().err


def test_validate_command(build_dir, capsys):
    assert main(["validate", "--build-dir", build_dir]) == 0
    assert "0 problem(s)" in capsys.readouterr().out
