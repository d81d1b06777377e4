"""The master with FMI 3.0 FMUs (docs/design.md, section 12), through the real builds.

* FMI 3.0 co-simulation loops, and mixed loops (FMI 3.0 plant with the FMI 2.0 controller and
  the reverse), equal the FMI 2.0 loop bit for bit: the FMUs call the same pure functions
  with the same numbers, and the master passes the same doubles through fmi3Get/SetFloat64.
* FMI 3.0 failures are handled like FMI 2.0 ones: fmi3Error/Discard and non-finite outputs
  stop the run with the FMU's message, the samples before the failure are kept; a bad
  parameter gives fmi3Error naming it; SIGINT stops between steps.
* The Model Exchange plant (CVode, rtol 1e-8, the controller sampled every 1 ms) tracks the
  co-simulation loop (short horizon here; the 20 s run: benchmarks/compare_me_cs.py).
* The paths that cannot take FMI 3.0 refuse it clearly (libcosim, SSP).
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest
from same_result import assert_same_result

from orchestrator.cli.main import main
from orchestrator.cosim.fmi import FMI2, FMI3
from orchestrator.cosim.master import INTERRUPT, Master, Slave
from orchestrator.cosim.me_loop import ModelExchangeSlave
from orchestrator.cosim.system import Scenario, build_master, run_scenario
from orchestrator.errors import ConfigurationError
from orchestrator.interop import hosts, ssp

pytestmark = pytest.mark.xdist_group("fmi3_master")

RUN = 1.0          # s: long enough for the network, the fast law and the trajectory to act


def _pair(fmi2, fmi3, plant: int, controller: int) -> dict:
    return {"plant": (fmi3 if plant == 3 else fmi2)["plant"],
            "controller": (fmi3 if controller == 3 else fmi2)["controller"]}


def _bitwise(a, b) -> list[str]:
    """Columns in which two results differ at all (empty: bit-identical)."""
    assert set(a.data) == set(b.data) and np.array_equal(a.time, b.time)
    return [k for k in a.data if not np.array_equal(a[k], b[k])]


def _maxdiff(a, b, keys=None) -> float:
    return max(float(np.max(np.abs(a[k] - b[k]))) for k in (keys or a.data))


@pytest.fixture(scope="module")
def ref2(built_fmus):
    """The FMI 2.0 closed loop (paper settings, Gauss-Seidel, 1 ms), recorded every step."""
    r = run_scenario(Scenario(stop_time=RUN, output_interval=1e-3), fmus=built_fmus)
    assert r.complete, r.error
    return r


# ------------------------------------------------------------------ version detection
def test_the_fmi_version_is_read_from_the_model_description(built_fmus, fmi3_fmus):
    s2, s3 = Slave("p", built_fmus["plant"]), Slave("p", fmi3_fmus["plant"])
    assert s2.api is FMI2 and s3.api is FMI3
    assert s2.vars["q1"].type == "Real" and s3.vars["q1"].type == "Float64"
    assert s2.types["q1"] == s3.types["q1"] == "Real"       # connectable across versions
    assert s2.feedthrough == s3.feedthrough is False
    c3 = Slave("c", fmi3_fmus["controller"])
    assert c3.feedthrough and c3.api.status_name(c3.api.ERROR) == "fmi3Error"


# ------------------------------------------------------------------ same numbers
@pytest.mark.parametrize("plant,controller", [(3, 3), (3, 2), (2, 3)])
def test_fmi3_and_mixed_loops_equal_the_fmi2_loop_bitwise(built_fmus, fmi3_fmus, ref2,
                                                          plant, controller):
    r = run_scenario(Scenario(stop_time=RUN, output_interval=1e-3),
                     fmus=_pair(built_fmus, fmi3_fmus, plant, controller))
    assert r.complete, r.error
    assert _maxdiff(r, ref2) <= 1e-12
    assert _bitwise(r, ref2) == []
    fmi = {k: v["fmi"] for k, v in r.meta["fmus"].items()}
    assert fmi == {"plant": f"{plant}.0", "controller": f"{controller}.0"}


def test_jacobi_and_multirate_fmi3_equal_fmi2_bitwise(built_fmus, fmi3_fmus):
    sc = Scenario(stop_time=0.5, algorithm="jacobi", controller_step=2e-3, output_interval=2e-3,
                  parameters={"plant.m_payload": 2.0, "controller.Kv1": 30.0})
    r2, r3 = run_scenario(sc, fmus=built_fmus), run_scenario(sc, fmus=fmi3_fmus)
    assert r2.complete and r3.complete, (r2.error, r3.error)
    assert _bitwise(r3, r2) == []
    assert r3.meta["fmus"]["plant"]["parameters"] == {"m_payload": 2.0}


# ------------------------------------------------------------------ failures
def test_bad_parameter_gives_fmi3error_naming_it(fmi3_fmus):
    r = run_scenario(Scenario(stop_time=0.1, parameters={"plant.max_substep": 1e-9}),
                     fmus=fmi3_fmus)
    assert not r.complete and len(r.time) == 0
    assert "FMU 'plant' failed" in r.error and "max_substep" in r.error, r.error
    assert re.search(r"fmi3\w+ failed with status 3 \(error\)", r.error), r.error


FAULTY3 = '''\
from pythonfmu3 import (DefaultExperiment, Fmi3Causality, Fmi3Slave, Fmi3Status,
                        Fmi3StepResult, Fmi3Variability, Float64)


class FaultyTorque3(Fmi3Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)
        self.time, self.fail_time, self.fail_mode = 0.0, 0.5, 1.0
        self.tau1 = self.tau2 = 1.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        for name in ("fail_time", "fail_mode"):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter,
                                           variability=Fmi3Variability.fixed))
        for name in ("tau1", "tau2"):
            self.register_variable(Float64(name, causality=Fmi3Causality.output,
                                           variability=Fmi3Variability.continuous))

    def do_step(self, t, h):
        self.time = t + h
        if t + h > self.fail_time:
            if self.fail_mode == 1:
                self.log(f"injected failure at t = {t}", Fmi3Status.error)
                return Fmi3StepResult(status=Fmi3Status.error)
            if self.fail_mode == 2:
                self.log(f"injected discard at t = {t}", Fmi3Status.discard)
                return Fmi3StepResult(status=Fmi3Status.discard)
            if self.fail_mode == 3:
                self.tau1 = float("nan")
            if self.fail_mode == 4:
                return Fmi3StepResult(status=Fmi3Status.ok, terminateSimulation=True)
        return True
'''


@pytest.fixture(scope="module")
def faulty3(tmp_path_factory):
    """A tiny FMI 3.0 torque source (pythonfmu3, no shim) that fails at fail_time."""
    src = tmp_path_factory.mktemp("faulty3_src")
    (src / "FaultyTorque3.py").write_text(FAULTY3)
    out = tmp_path_factory.mktemp("faulty3")
    subprocess.run([sys.executable, "-c", textwrap.dedent(f"""\
        from pythonfmu3 import FmuBuilder
        FmuBuilder.build_FMU({str(src / 'FaultyTorque3.py')!r}, dest={str(out)!r},
                             canHandleVariableCommunicationStepSize=True)""")],
                   check=True, capture_output=True, cwd=src)
    return out / "FaultyTorque3.fmu"


@pytest.mark.parametrize("mode,needle", [(1, "returned fmi3Error | FMU log: injected failure"),
                                         (2, "returned fmi3Discard | FMU log: injected discard"),
                                         (3, "non-finite value of src.tau1"),
                                         (4, "terminateSimulation = true")])
def test_failure_mid_run_keeps_results(built_fmus, faulty3, mode, needle):
    """An FMI 3.0 source failing at 0.5 s feeds the FMI 2.0 plant: the run stops there with
    the FMU's message, and every sample before it is kept (as for FMI 2.0)."""
    plant = Slave("plant", built_fmus["plant"])
    src = Slave("src", faulty3, parameters={"fail_mode": float(mode), "fail_time": 0.5})
    r = Master([plant, src]).run(1.0, output_interval=0.01)
    assert not r.complete and r.status == "failed"
    assert "FMU 'src' failed at t = " in r.error and needle in r.error, r.error
    assert 0.45 <= r.time[-1] <= 0.51
    assert np.all(np.isfinite(r["plant.q1"][:-1]))


SIGINT_AT = 1.0     # s of simulated time at which the test sends itself SIGINT


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_sigint_stops_between_steps_and_keeps_the_samples(fmi3_fmus, interface):
    """Ctrl-C during an FMI 3.0 run (co-simulation or the Model Exchange plant): the run
    stops at the next step boundary as 'interrupted', never inside an FMU call.

    The real SIGINT is sent by the process to itself when the sample at SIGINT_AT has been
    recorded (the ``progress`` callback), not after some wall-clock time: on a fast, idle
    machine the whole 20 s run takes less than a second."""
    m = build_master(Scenario(stop_time=20.0), fmus=fmi3_fmus, plant_interface=interface)
    sent = []

    def progress(t):
        if t >= SIGINT_AT and not sent:
            sent.append(t)
            os.kill(os.getpid(), signal.SIGINT)

    with INTERRUPT:
        r = m.run(20.0, output_interval=1e-2, progress=progress)
    assert sent == [pytest.approx(SIGINT_AT)], sent
    assert r.status == "interrupted" and "SIGINT" in r.error, r.error
    # stopped at the step boundary right after the signal: no sample after the next one
    assert SIGINT_AT <= r.time[-1] <= SIGINT_AT + 1e-2 + 1e-12, r.time[-1]
    assert all(np.all(np.isfinite(v)) for v in r.data.values())
    assert not any(s.fatal for s in m.slaves)


def test_compiled_loop_runs_fmi3_and_mixed_loops_as_the_python_loop(fmi3_fmus, built_fmus):
    """The compiled stepping loop drives FMI 3.0 co-simulation FMUs (fmi3SetFloat64,
    fmi3GetFloat64, fmi3DoStep) and mixed FMI 2.0 / 3.0 loops with bit-identical results;
    the Model Exchange plant (its own integrator in Python) always runs the Python loop."""
    for fmus in (fmi3_fmus, {"plant": fmi3_fmus["plant"], "controller": built_fmus["controller"]}):
        results = {}
        for compiled in (True, False):
            m = build_master(Scenario(stop_time=1.0), fmus=fmus)
            m.compiled_loop = compiled
            results[compiled] = m.run(1.0, output_interval=1e-2)
            assert m.ran_compiled is compiled
        assert results[True].complete, results[True].error
        assert_same_result(results[True], results[False])
    m = build_master(Scenario(stop_time=0.01), fmus=fmi3_fmus, plant_interface="me")
    assert m.run(0.01).complete and not m.ran_compiled


# ------------------------------------------------------------------ Model Exchange
ME_RUN = 0.3       # s of the closed loop with the ME plant (about 1 CPU-s per 0.1 s here)


def test_model_exchange_plant_tracks_the_cosimulation_loop(fmi3_fmus):
    """CVode (rtol 1e-8) between 1 ms samples vs the plant's RK4 (1 ms): same loop, same
    controller; the 20 s comparison is benchmarks/compare_me_cs.py (docs/fmi3.md)."""
    sc = Scenario(stop_time=ME_RUN, output_interval=1e-3)
    cs = run_scenario(sc, fmus=fmi3_fmus)
    me_master = build_master(sc, fmus=fmi3_fmus, plant_interface="me")
    me = me_master.run(sc.stop_time, output_interval=sc.output_interval, bounds=sc.bounds)
    assert cs.complete and me.complete, (cs.error, me.error)
    keys = ["plant.q0", "plant.q1", "plant.q2", "plant.theta1", "plant.theta2"]
    d = _maxdiff(me, cs, keys)
    assert 0.0 < d < 1e-5, d                         # different integrators, same solution
    assert _maxdiff(me, cs, ["controller.tau1", "controller.tau2"]) < 1e-2
    info = me.meta["fmus"]["plant"]
    assert info["interface"] == "model exchange" and info["rtol"] == 1e-8
    assert me_master.by_name["plant"].rhs_calls > len(me.time)


def test_model_exchange_refusals(built_fmus, fmi3_fmus):
    with pytest.raises(ConfigurationError, match="no Model Exchange interface|not a model"):
        ModelExchangeSlave("plant", built_fmus["plant"])          # FMI 2.0 CS only
    with pytest.raises(ConfigurationError, match="not a model exchange FMU"):
        ModelExchangeSlave("controller", fmi3_fmus["controller"])
    with pytest.raises(ConfigurationError, match="relative tolerance"):
        ModelExchangeSlave("plant", fmi3_fmus["plant"], rtol=2.0)
    with pytest.raises(ConfigurationError, match="Model Exchange plant only"):
        build_master(Scenario(), fmus=fmi3_fmus, rtol=1e-6)


def test_model_exchange_bad_parameter_names_it(fmi3_fmus):
    r = run_scenario(Scenario(stop_time=0.01, parameters={"plant.Jm1": -1.0}),
                     fmus=fmi3_fmus, plant_interface="me")
    assert not r.complete and "Jm1" in r.error, r.error


# ------------------------------------------------------------------ command line
def test_simulate_fmi3_cs_and_me_from_the_command_line(build_dir_both, tmp_path, capsys):
    import json

    for extra, interface in (([], "co-simulation"), (["--plant-interface", "me"],
                                                       "model exchange")):
        name = interface.split()[0].replace("-", "")
        assert main(["simulate", "--fmi", "3", "--stop-time", "0.05", "--build-dir",
                     str(build_dir_both), "--out", str(tmp_path), "--name", name, *extra]) == 0
        meta = json.loads((tmp_path / f"{name}.json").read_text())
        assert meta["fmus"]["plant"]["fmi"] == "3.0"
        assert meta["fmus"]["plant"]["interface"] == interface
    assert main(["simulate", "--plant-interface", "me", "--build-dir", str(build_dir_both),
                 "--out", str(tmp_path)]) == 2
    assert "add --fmi 3" in capsys.readouterr().err


def test_validate_fmi3_build_from_the_command_line(build_dir_both, capsys):
    assert main(["validate", "--fmi", "3", "--build-dir", str(build_dir_both)]) == 0
    out = capsys.readouterr().out
    assert "plant: SpaceRobotPlant.fmu: 0 problem(s)" in out and "controller:" in out


def test_simulate_mixed_loop_from_the_command_line(build_dir_both, fmi3_fmus, tmp_path):
    import json

    assert main(["simulate", "--stop-time", "0.05", "--build-dir", str(build_dir_both),
                 "--plant-fmu", str(fmi3_fmus["plant"]), "--out", str(tmp_path)]) == 0
    meta = json.loads((tmp_path / "run.json").read_text())
    assert (meta["fmus"]["plant"]["fmi"], meta["fmus"]["controller"]["fmi"]) == ("3.0", "2.0")


def test_paper_cases_run_on_fmi3(fmi3_fmus, tmp_path):
    """The paper's cases through the FMI 3.0 FMUs (two cases, 0.2 s: the figures and the
    stability analysis do not depend on the FMI version and cost most of a paper run)."""
    from orchestrator import paper

    results, table = paper.run_cases(None, tmp_path, stop_time=0.2, cases=paper.CASES[:2],
                                     fmus=fmi3_fmus)
    assert set(results) == {"tauf_on", "tauf_off"} and all(r.complete for r in results.values())
    assert paper._fmi_versions(results["tauf_on"]) == "FMI 3.0"
    assert (tmp_path / "tauf_on" / "tauf_on.csv").is_file()


def test_paper_command_runs_the_fmi3_build(build_dir_both, tmp_path, monkeypatch):
    """``spacerobot paper --fmi 3`` hands the FMI 3.0 build to the paper job (which is run by
    test_paper_cases_run_on_fmi3 above and by the README's command)."""
    from orchestrator import paper

    seen = {}

    def run_paper(build_dir, out, stop_time, step, fmus, progress=None, **options):  # jobs, ...: unused here
        seen.update(fmus)
        (out / "report.md").write_text("")
        return out / "report.md", "ok"

    monkeypatch.setattr(paper, "run_paper", run_paper)
    assert main(["paper", "--fmi", "3", "--build-dir", str(build_dir_both), "--out",
                 str(tmp_path)]) == 0
    assert {k: Slave(k, p).api.version for k, p in seen.items()} == {"plant": "3.0",
                                                                     "controller": "3.0"}


# ------------------------------------------------------------------ refusals
def test_libcosim_refuses_fmi3_before_loading(built_fmus, fmi3_fmus):
    for fmus in (fmi3_fmus, _pair(built_fmus, fmi3_fmus, 3, 2)):
        with pytest.raises(ConfigurationError, match="imports FMI 1.0 and 2.0 FMUs only"):
            hosts.run_libcosim(fmus=fmus, stop_time=0.01)


def test_ssp_path_stays_fmi2(built_fmus, fmi3_fmus, tmp_path):
    with pytest.raises(ssp.ExportError, match="FMI 3.0 FMU; spacerobot's SSP archives"):
        ssp.export_ssp(tmp_path / "x.ssp", None, fmus=fmi3_fmus, stop_time=1.0)
    good = ssp.export_ssp(tmp_path / "loop.ssp", None, fmus=built_fmus, stop_time=1.0)
    bad = tmp_path / "mixed.ssp"
    plant_member = f"resources/{built_fmus['plant'].name}"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = (fmi3_fmus["plant"].read_bytes() if item.filename == plant_member
                    else zin.read(item))
            zout.writestr(item, data)
    assert ssp.component_fmi_versions(bad) == {"plant": "3.0", "controller": "2.0"}
    problems = ssp.validate_ssp(bad)
    assert any("FMI 3.0 FMU" in p and "libcosim" in p for p in problems), problems
    with pytest.raises(ConfigurationError, match="FMI 3.0"):
        hosts.run_tool("libcosim", bad, stop_time=0.01, step=1e-3)
