"""The fmpy master through the real FMUs: semantics, checks, failures, results."""
import json
import math
import os

import numpy as np
import pytest
from same_result import assert_same_result

from orchestrator.analysis import metrics
from orchestrator.analysis.inprocess import run_inprocess
from orchestrator.cosim.master import Connection, Master, Slave
from orchestrator.cosim.system import E_BOUND, Scenario, build_master, run_scenario
from orchestrator.errors import ConfigurationError
from orchestrator.output.results import read_result, write_result
from spacerobot_build.build_fmus import build_fmu

# pytest-xdist (--dist loadgroup): the faulty FMU (module fixture) is built once.
pytestmark = pytest.mark.xdist_group("master")


@pytest.fixture(scope="module")
def build_dir(built_fmus):
    d = built_fmus["plant"].parent
    assert (d / "FlexJointController.fmu").exists()
    return d


def _maxdiff(a, b, keys=None):
    keys = keys or list(b.data)
    return max(float(np.max(np.abs(a[k] - b[k]))) for k in keys)


# ------------------------------------------------------------------ semantics
def test_gauss_seidel_equals_in_process_run(build_dir):
    sc = Scenario(stop_time=2.0, output_interval=1e-3)
    fmu = run_scenario(sc, build_dir)
    ref = run_inprocess(sc)
    assert fmu.complete, fmu.error
    assert set(ref.data) <= set(fmu.data)
    assert np.array_equal(fmu.time, ref.time)
    assert _maxdiff(fmu, ref) <= 1e-9


def test_jacobi_differs_by_order_h(build_dir):
    """Jacobi's one-step delay: difference to the delay-free run ~ h (halves with h)."""
    keys = ["plant.q1", "plant.q2", "plant.theta1", "plant.theta2"]
    diffs = []
    for h in (2e-3, 1e-3, 5e-4):
        sc_j = Scenario(stop_time=2.0, base_step=h, output_interval=1e-2, algorithm="jacobi",
                        parameters={"plant.max_substep": h})
        sc_g = Scenario(stop_time=2.0, base_step=h, output_interval=1e-2,
                        parameters={"plant.max_substep": h})
        jac = run_scenario(sc_j, build_dir)
        assert jac.complete, jac.error
        diffs.append(_maxdiff(jac, run_inprocess(sc_g), keys))
    assert diffs[0] > 1e-4                       # a real, visible delay effect
    for a, b in zip(diffs, diffs[1:]):
        assert 1.6 < a / b < 2.5, diffs


def test_default_connections_are_by_equal_name(build_dir):
    m = build_master(Scenario(), build_dir)
    got = {str(c) for c in m.connections}
    want = {f"plant.{n} -> controller.{n}" for n in ("q1", "q2", "dq1", "dq2", "dtheta1",
                                                     "dtheta2")}
    want |= {"controller.tau1 -> plant.tau1", "controller.tau2 -> plant.tau2"}
    assert got == want
    assert [s.name for s in m.order] == ["controller", "plant"]   # feedthrough first


def test_multi_rate_controller_at_200_hz(build_dir):
    sc = Scenario(stop_time=4.0, base_step=1e-3, controller_step=5e-3, output_interval=1e-3,
                  parameters={"plant.max_substep": 5e-4})
    r = run_scenario(sc, build_dir)
    assert r.complete, r.error
    tau = r["controller.tau1"]
    # zero-order hold: the torque changes only at the controller's 5 ms points
    changes = np.flatnonzero(np.diff(tau) != 0.0) + 1
    assert changes.size > 100 and np.all(changes % 5 == 0)
    m = metrics.compute(r)
    assert m["joints"][1]["settle_005"] < 1.0 and m["joints"][2]["settle_005"] < 1.0


def test_step_multiples_must_divide_the_run(build_dir):
    with pytest.raises(ConfigurationError, match="multiple"):
        Scenario(base_step=1e-3, controller_step=2.5e-3).multiple(2.5e-3, "controller")
    m = build_master(Scenario(controller_step=3e-3), build_dir)
    with pytest.raises(ConfigurationError, match="step multiple 3"):
        m.run(1.0)
    with pytest.raises(ConfigurationError, match="output interval"):
        build_master(Scenario(), build_dir).run(1.0, output_interval=1.5e-3)


# ------------------------------------------------------------------ checks
def test_bad_connections_are_all_listed(build_dir):
    plant = Slave("plant", build_dir / "SpaceRobotPlant.fmu")
    ctrl = Slave("controller", build_dir / "FlexJointController.fmu")
    bad = [
        Connection("plant", "q1", "controller", "q1"),                 # fine
        Connection("plant", "nope", "controller", "q2"),              # unknown variable
        Connection("controller", "q1", "plant", "tau1"),              # input used as source
        Connection("plant", "q2", "plant", "x0"),                     # output as destination
        Connection("ghost", "y", "plant", "tau2"),                    # unknown FMU
        Connection("controller", "n_hidden", "plant", "d1"),          # parameter, Integer
    ]
    with pytest.raises(ConfigurationError) as ei:
        Master([plant, ctrl], connections=bad)
    msg = str(ei.value)
    assert "plant.q1 -> controller.q1" not in msg
    for needle in ("'nope' does not exist", "controller.q1 has causality input",
                   "plant.x0 has causality output", "unknown source FMU 'ghost'",
                   "controller.n_hidden has causality parameter"):
        assert needle in msg, msg


def test_unknown_and_ambiguous_parameters(build_dir):
    with pytest.raises(ConfigurationError, match="ambiguous.*plant.K1.*controller.K1"):
        build_master(Scenario(parameters={"K1": 100.0}), build_dir)
    with pytest.raises(ConfigurationError, match="unknown parameter 'bogus'"):
        build_master(Scenario(parameters={"bogus": 1.0}), build_dir)
    # refused when the system is built, before anything runs
    with pytest.raises(ConfigurationError, match="unknown parameter 'plant.bogus'"):
        build_master(Scenario(parameters={"plant.bogus": 1.0}), build_dir)


def test_corrupt_or_non_fmu_file_is_refused(tmp_path):
    txt = tmp_path / "notes.fmu"
    txt.write_text("not a zip")
    with pytest.raises(ConfigurationError, match="not an FMU"):
        Slave("x", txt)
    import zipfile

    z = tmp_path / "empty.fmu"
    with zipfile.ZipFile(z, "w") as f:
        f.writestr("readme.txt", "hello")
    with pytest.raises(ConfigurationError, match="modelDescription"):
        Slave("x", z)
    with pytest.raises(ConfigurationError, match="not found"):
        Slave("x", tmp_path / "missing.fmu")


# ------------------------------------------------------------------ failures
FAULTY_INTERFACE = '''\
"""Interface of a torque source that fails on purpose (master tests)."""
MODEL_NAME = "FaultyTorque"
MODEL_DESCRIPTION = "Constant torques that fail at fail_time in the way chosen by fail_mode"
_R = dict(variability="continuous", type="Real", depends_on=())
VARIABLES = [
    dict(name="tau1", causality="output", unit="N.m", description="torque 1", **_R),
    dict(name="tau2", causality="output", unit="N.m", description="torque 2", **_R),
    dict(name="torque", causality="parameter", unit="N.m", description="torque value",
         start=1.0, variability="fixed", type="Real"),
    dict(name="fail_time", causality="parameter", unit="s", description="when to fail",
         start=0.5, variability="fixed", type="Real"),
    dict(name="fail_mode", causality="parameter", unit="1",
         description="1 log error, 2 raise, 3 NaN output, 4 SIGINT to its own process once",
         start=1.0, variability="fixed",
         type="Real"),
]
'''

FAULTY_SLAVE = '''\
import os
import signal

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

from fmu_faulty.interface import VARIABLES


class FaultyTorque(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.torque, self.fail_time, self.fail_mode = 1.0, 0.5, 1.0
        self.tau1 = self.tau2 = 1.0
        for v in VARIABLES:
            self.register_variable(Real(v["name"], causality=Fmi2Causality[v["causality"]],
                                        variability=Fmi2Variability[v["variability"]],
                                        description=v["description"]))

    def exit_initialization_mode(self):
        self.tau1 = self.tau2 = self.torque

    def do_step(self, t, h):
        if t + h > self.fail_time:
            if self.fail_mode == 1:
                self.log(f"injected failure at t = {t}", Fmi2Status.error)
            elif self.fail_mode == 2:
                raise RuntimeError("injected exception")
            elif self.fail_mode == 4:
                if not getattr(self, "sent", False):
                    self.sent = True
                    os.kill(os.getpid(), signal.SIGINT)
            else:
                self.tau1 = float("nan")
        return True
'''


@pytest.fixture(scope="module")
def faulty_fmu(tmp_path_factory):
    root = tmp_path_factory.mktemp("faulty_src") / "fmu_faulty"
    root.mkdir()
    (root / "interface.py").write_text(FAULTY_INTERFACE)
    (root / "FaultyTorque.py").write_text(FAULTY_SLAVE)
    return build_fmu(root, tmp_path_factory.mktemp("faulty_fmu"))


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled-loop", "python-loop"])
@pytest.mark.parametrize("mode,call,needle", [(1, "doStep", "injected failure"),
                                              (2, "doStep", "injected exception"),
                                              (3, "getReal", "non-finite value of src.tau1")])
def test_failure_mid_run_keeps_results(build_dir, faulty_fmu, mode, call, needle, tmp_path,
                                       compiled):
    plant = Slave("plant", build_dir / "SpaceRobotPlant.fmu")
    src = Slave("src", faulty_fmu, parameters={"fail_mode": float(mode), "fail_time": 0.5})
    m = Master([plant, src])
    m.compiled_loop = compiled
    r = m.run(2.0, output_interval=0.01)
    assert m.ran_compiled is compiled
    assert not r.complete
    who = "src"
    assert f"FMU '{who}' failed at t = " in r.error and call in r.error and needle in r.error, \
        r.error
    assert 0.45 <= r.time[-1] <= 0.51                 # everything up to the failure is kept
    assert np.all(np.isfinite(r["plant.q1"][:-1]))
    paths = write_result(r, tmp_path, "failed")
    meta = json.loads(paths["json"].read_text())
    assert meta["complete"] is False and needle in meta["error"]
    back = read_result(paths["csv"])
    assert not back.complete and len(back.time) == len(r.time)


def test_divergence_is_detected_not_a_screen_of_nans(build_dir):
    sc = Scenario(stop_time=20.0, parameters={"controller.enable_fast": False})
    r = run_scenario(sc, build_dir)
    assert not r.complete
    # divergence is judged on the tracking error e = qd - q (issue 10), not on q
    assert r.diverged["variable"] in ("controller.e1", "controller.e2")
    assert abs(r.diverged["value"]) > r.diverged["bound"] == E_BOUND
    assert 1.0 < r.diverged["time"] < 20.0
    assert "exceeds the bound" in r.error
    assert all(np.all(np.isfinite(v)) for v in r.data.values())
    m = metrics.compute(r)
    assert m["diverged"] and m["diverged_at"] == r.diverged["time"]


# ------------------------------------------------------------------ results
def test_results_csv_and_json_have_units_and_rerun_info(build_dir, tmp_path):
    sc = Scenario(stop_time=0.5, parameters={"plant.m_payload": 2.0, "controller.Kv1": 30.0})
    r = run_scenario(sc, build_dir)
    paths = write_result(r, tmp_path, "run", extra={"scenario": sc.__dict__})
    header = paths["csv"].read_text().splitlines()[0]
    assert header.startswith("time [s],") and "plant.q1 [rad]" in header \
        and "controller.tau1 [N.m]" in header
    meta = json.loads(paths["json"].read_text())
    assert len(meta["fmus"]["plant"]["sha256"]) == 64
    assert meta["fmus"]["plant"]["parameters"] == {"m_payload": 2.0}
    assert meta["fmus"]["controller"]["parameters"] == {"Kv1": 30.0}
    assert meta["algorithm"] == "gauss-seidel" and meta["base_step"] == 1e-3
    assert meta["versions"]["fmpy"] and meta["wall_time_s"] > 0 and meta["complete"]
    back = read_result(paths["csv"])
    for k in r.data:
        assert np.array_equal(back[k], r[k]), k       # repr() round-trips floats exactly
    assert back.units["plant.Lz"] == "kg.m2/s"


def test_drift_free_time_grid(build_dir):
    r = run_scenario(Scenario(stop_time=1.0, base_step=1e-3, output_interval=1e-3), build_dir)
    assert np.array_equal(r.time, 1e-3 * np.arange(1001))
    assert r.time[-1] == 1.0 and math.isclose(r.time[1], 1e-3)


# ------------------------------------------------------------------ the compiled loop
def _both_loops(make_master, stop_time, **run):
    """{True: (master, result) of the compiled loop, False: ... of the Python loop}."""
    out = {}
    for compiled in (True, False):
        m = make_master()
        m.compiled_loop = compiled
        out[compiled] = (m, m.run(stop_time, **run))
        assert m.ran_compiled is compiled
    return out


@pytest.mark.parametrize("settings", [
    dict(),                                                    # the paper's loop
    dict(algorithm="jacobi"),
    dict(controller_step=5e-3, output_interval=3e-3),          # multi-rate, odd recording
    dict(output_interval=0.2),                                 # chunks cut at 64 steps
], ids=["gauss-seidel", "jacobi", "multi-rate", "long-interval"])
def test_compiled_loop_equals_the_python_loop(build_dir, settings):
    """The compiled stepping loop (orchestrator/cosim/stepper.py) makes the Python loop's
    calls: every recorded sample is bit-identical, whatever the algorithm, the step
    multiples and the recording interval."""
    sc = Scenario(stop_time=2.0, **settings)
    runs = _both_loops(lambda: build_master(sc, build_dir), sc.stop_time,
                       output_interval=sc.output_interval)
    (_, a), (_, b) = runs[True], runs[False]
    assert a.complete, a.error
    assert_same_result(a, b)


def test_compiled_loop_stops_where_the_python_loop_does(build_dir, faulty_fmu):
    """A divergence bound, a failing FMU: the same ending, at the same sample, with the
    same message in both loops."""
    sc = Scenario(stop_time=20.0, parameters={"controller.enable_fast": False})
    runs = _both_loops(lambda: build_master(sc, build_dir), 20.0,
                       output_interval=sc.output_interval, bounds=sc.bounds)
    assert runs[True][1].diverged is not None
    assert_same_result(runs[True][1], runs[False][1])

    def faulty():
        return Master([Slave("plant", build_dir / "SpaceRobotPlant.fmu"),
                       Slave("src", faulty_fmu, parameters={"fail_mode": 1.0,
                                                            "fail_time": 0.3})])
    runs = _both_loops(faulty, 1.0, output_interval=0.01)
    assert "injected failure" in runs[True][1].error
    assert_same_result(runs[True][1], runs[False][1])
    assert [s.fatal for s in runs[True][0].slaves] == [s.fatal for s in runs[False][0].slaves]


def test_sigint_stops_both_loops_at_the_same_step(build_dir):
    """A real SIGINT, sent by the process to itself after the sample at 0.5 s: both loops
    stop at that step boundary as 'interrupted' and keep the same samples."""
    import signal

    from orchestrator.cosim.master import INTERRUPT

    results = {}
    for compiled in (True, False):
        m = build_master(Scenario(stop_time=2.0), build_dir)
        m.compiled_loop = compiled
        sent = []

        def progress(t, sent=sent):
            if t >= 0.5 and not sent:
                sent.append(t)
                os.kill(os.getpid(), signal.SIGINT)

        with INTERRUPT:
            results[compiled] = m.run(2.0, output_interval=1e-2, progress=progress)
        assert m.ran_compiled is compiled
    a, b = results[True], results[False]
    assert a.stop_reason == "interrupted" and "SIGINT" in a.error, a.error
    assert a.time[-1] == pytest.approx(0.5)
    assert_same_result(a, b)


def test_without_the_compiled_loop_the_python_loop_runs(build_dir, monkeypatch):
    """No compiled loop (no compiler, or SPACEROBOT_PURE_PYTHON=1): the Python loop runs,
    with the same results."""
    import subprocess
    import sys

    from orchestrator.cosim import stepper

    env = dict(os.environ, SPACEROBOT_PURE_PYTHON="1")
    out = subprocess.run([sys.executable, "-c", "from orchestrator.cosim import stepper; "
                          "print(stepper.library())"], env=env, capture_output=True,
                         text=True, check=True).stdout
    assert out.strip() == "None"
    assert stepper.library() is not None            # this process has it
    sc = Scenario(stop_time=0.5)
    with_it = build_master(sc, build_dir)
    a = with_it.run(0.5)
    monkeypatch.setattr(stepper, "_LIB", [None])    # as if it had not compiled
    without = build_master(sc, build_dir)
    b = without.run(0.5)
    assert with_it.ran_compiled and not without.ran_compiled
    # the result's metadata (and so its JSON) says which loop made it
    assert (a.meta["stepping_loop"], b.meta["stepping_loop"]) == ("compiled", "python")
    assert_same_result(a, b)


def test_compiled_loop_keeps_the_gil_only_for_python_fmus(build_dir, monkeypatch):
    """PythonFMU FMUs: the chunk runs holding the GIL (their Python hands it over at the
    switch interval). Any other FMU: the chunk releases it, as fmpy's calls do; the same
    results either way (here the project's FMUs driven as if they were not PythonFMU ones)."""
    from orchestrator.cosim import stepper

    plans = []
    real_plan = stepper.plan

    def spy(*args):
        plans.append(real_plan(*args))
        return plans[-1]

    monkeypatch.setattr(stepper, "plan", spy)
    sc = Scenario(stop_time=0.5)
    a = build_master(sc, build_dir).run(0.5)
    monkeypatch.setattr(stepper, "runs_python", lambda slave: False)
    b = build_master(sc, build_dir).run(0.5)
    assert [p.holds_gil for p in plans] == [True, False]
    assert_same_result(a, b)


@pytest.mark.parametrize("record_in_c", [True, False], ids=["c-records", "python-records"])
def test_sigint_inside_an_fmu_call_stops_both_loops_at_the_next_boundary(build_dir, faulty_fmu,
                                                                        record_in_c):
    """A real SIGINT that arrives while an FMU steps (the FMU sends it to its own process in
    the doStep that ends past 0.3 s): the handler runs inside the FMU's Python, and both
    loops stop at the next step boundary with the same samples. Without a progress callback
    the compiled loop also records; with one, Python records."""
    from orchestrator.cosim.master import INTERRUPT

    results = {}
    for compiled in (True, False):
        m = Master([Slave("plant", build_dir / "SpaceRobotPlant.fmu"),
                    Slave("src", faulty_fmu, parameters={"fail_mode": 4.0, "fail_time": 0.3})])
        m.compiled_loop = compiled
        with INTERRUPT:
            results[compiled] = m.run(1.0, output_interval=0.01,
                                      progress=None if record_in_c else (lambda t: None))
        assert m.ran_compiled is compiled
    a, b = results[True], results[False]
    assert a.stop_reason == "interrupted" and "SIGINT" in a.error, a.error
    assert 0.29 <= a.time[-1] <= 0.31, a.time[-1]
    assert_same_result(a, b)
