"""The built SpaceRobotPlant.fmu, loaded with fmpy: interface, semantics, errors, FMU state.

The tests that take ``project_fmus`` run for the FMI 2.0 and the FMI 3.0 build (``fmi``:
what differs between the two, tests/fmi_versions.py); the others for FMI 2.0.
"""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmu_host import FmuHost

from fmu_plant import dynamics as dyn
from fmu_plant import interface as itf

FMI2_ERROR = 3


OUTPUTS = [v["name"] for v in itf.OUTPUTS]


def test_model_description_interface(plant_fmu):
    md = read_model_description(str(plant_fmu))
    assert md.coSimulation.needsExecutionTool is False
    assert md.defaultExperiment.stopTime == "20.0" or float(md.defaultExperiment.stopTime) == 20
    assert float(md.defaultExperiment.stepSize) == 1e-3
    by = {v.name: v for v in md.modelVariables}
    for v in itf.VARIABLES:
        mv = by[v["name"]]
        assert mv.causality == v["causality"]
        assert mv.unit == v["unit"] and mv.description
    assert {u.variable.name for u in md.outputs} == {v["name"] for v in itf.OUTPUTS}
    assert all(not u.dependencies for u in md.outputs)       # no direct feedthrough
    assert {u.variable.name for u in md.initialUnknowns} == {v["name"] for v in itf.OUTPUTS}
    with __import__("zipfile").ZipFile(plant_fmu) as z:
        names = z.namelist()
    assert not any("orchestrator" in n or "fmu_controller" in n or "__pycache__" in n
                   for n in names)


def test_fmu_matches_pure_functions_bitwise(plant_fmu):
    """Each communication step equals dynamics.advance with the same held inputs."""
    p = FmuHost(plant_fmu, name="plant").enter_init(**{"m_payload": 3.0, "B1": 0.5}).init()
    mdl = dyn.make_model(dyn.PlantParams(m_payload=3.0, B1=0.5))
    y = dyn.initial_state()
    rc = dyn.centre_of_mass(y, (0.0, 0.0), mdl)
    rng = np.random.default_rng(1)
    t = 0.0
    for k in range(200):
        u = rng.normal(0, 10, 4).tolist()
        h = 2.5e-3 if k % 3 else 1e-3                # includes steps that are not multiples
        p.set(tau1=u[0], tau2=u[1], d1=u[2], d2=u[3])
        p.fmu.doStep(t, h)
        t += h
        y = dyn.advance(y, h, 1e-3, *u, mdl)
    ref = dyn.outputs(y, rc, mdl)
    got = p.named(*OUTPUTS)
    for k, v in ref.items():
        assert got[k] == float(v), k
    p.close()


def test_fmpy_simulate_with_input_file(plant_fmu, tmp_path):
    csv = tmp_path / "torques.csv"
    t = np.arange(0, 5.0001, 0.01)
    with open(csv, "w") as f:
        f.write('"time","tau1","tau2"\n')
        for ti in t:
            f.write(f"{ti},{5 * np.sin(ti)},{-3 * np.cos(2 * ti)}\n")
    out = tmp_path / "out.csv"
    fmpy_cli = str(Path(sys.executable).with_name("fmpy"))      # the fmpy console script
    cmd = [fmpy_cli, "simulate", str(plant_fmu),
           "--stop-time", "5", "--output-interval", "0.001", "--input-file", str(csv),
           "--output-file", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert data["time"][-1] == pytest.approx(5.0)
    assert np.ptp(data["q1"]) > 0.01                         # torques moved the arm
    assert np.abs(data["Lz"]).max() < 1e-9
    assert np.abs(data["px"]).max() < 1e-9


def test_simulate_fmu_api_runs_default_experiment(plant_fmu):
    """fmpy's simulate_fmu with held torques (the default experiment's 1 ms step): the arm
    moves as the pure functions say (a plant whose state stayed frozen fails: at rest
    without torque it would not move at all)."""
    tau1, tau2 = 2.0, -1.0
    signals = np.array([(0.0, tau1, tau2, 0.0, 0.0), (1.0, tau1, tau2, 0.0, 0.0)],
                       dtype=[(n, float) for n in ("time", "tau1", "tau2", "d1", "d2")])
    res = simulate_fmu(str(plant_fmu), stop_time=1.0, input=signals,
                       output=["q1", "q2", "energy"])
    assert res["time"][-1] == pytest.approx(1.0)
    assert res["q1"][0] == pytest.approx(0.2)
    mdl = dyn.make_model(dyn.PlantParams())
    y = dyn.initial_state()
    rc = dyn.centre_of_mass(y, (0.0, 0.0), mdl)
    for _ in range(1000):                          # 1 s of 1 ms steps, inputs held
        y = dyn.advance(y, 1e-3, 1e-3, tau1, tau2, 0.0, 0.0, mdl)
    ref = dyn.outputs(y, rc, mdl)
    assert abs(float(ref["q1"]) - 0.2) > 0.01      # the torques do move the arm
    for k in ("q1", "q2", "energy"):
        assert res[k][-1] == pytest.approx(float(ref[k]), rel=1e-9, abs=1e-12), k


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_torque_gives_error_and_keeps_state(project_fmus, bad):
    plant_fmu = project_fmus["plant"]
    p = FmuHost(plant_fmu, name="plant").enter_init().init()
    p.set(tau1=2.0, tau2=1.0)
    p.step(0.0, 1e-3)
    before = p.named(*OUTPUTS)
    with pytest.raises(FMICallException) as ei:
        p.set(tau1=bad)
    assert ei.value.status == FMI2_ERROR
    assert any("tau1" in m for s, m in p.messages if s == FMI2_ERROR)
    assert p.named(*OUTPUTS) == before
    # the previous input is held and the instance keeps working
    p.step(1e-3, 1e-3)
    q = FmuHost(plant_fmu, name="ref").enter_init().init()
    q.set(tau1=2.0, tau2=1.0)
    q.step(0.0, 1e-3)
    q.step(1e-3, 1e-3)
    assert p.named(*OUTPUTS) == q.named(*OUTPUTS)
    p.close()
    q.close()


@pytest.mark.parametrize("name,value", [("m0", 0.0), ("m1", -1.5), ("J2", 0.0), ("J0", -2.0),
                                        ("K1", 0.0), ("L2", -1.0), ("a1", 0.0), ("B2", -0.5),
                                        ("m_payload", -1.0), ("Jm1", 0.0),
                                        ("max_substep", 0.0), ("max_substep", -1e-3)])
def test_invalid_parameter_fails_initialisation_naming_it(project_fmus, name, value):
    p = FmuHost(project_fmus["plant"], name="plant").enter_init(**{name: value})
    with pytest.raises(FMICallException) as ei:
        p.init()
    assert ei.value.status == FMI2_ERROR
    assert any(name in m for s, m in p.messages if s == FMI2_ERROR), p.messages
    # refuses to step: the failed exit stays in InitializationMode (the status shim's state
    # table), where Terminate is not allowed either; the instance is freed as it is
    fmi = f"fmi{p.fmi_version}"
    assert f"{fmi}DoStep is not allowed in InitializationMode" in p.error(p.step, 0.0, 1e-3)
    assert f"{fmi}Terminate is not allowed in InitializationMode" in p.error(p.fmu.terminate)
    p.close(terminate=False)


@pytest.mark.parametrize("h", [0.0, -1e-3])
def test_non_positive_communication_step_gives_error(project_fmus, h):
    p = FmuHost(project_fmus["plant"], name="plant").enter_init().init()
    before = p.named(*OUTPUTS)
    with pytest.raises(FMICallException) as ei:
        p.step(0.0, h)
    assert ei.value.status == FMI2_ERROR
    assert p.named(*OUTPUTS) == before
    p.step(0.0, 1e-3)                                        # still usable
    p.close()


def test_fmu_state_restore_is_bit_identical(project_fmus, fmi):
    """A state got and set again, or serialised and restored into a fresh instance,
    continues bit for bit as the first continuation."""
    plant_fmu = project_fmus["plant"]
    p = FmuHost(plant_fmu, name="plant").enter_init(**{"m_payload": 2.0}).init()
    t = 0.0
    for k in range(50):
        p.set(tau1=np.sin(k), tau2=np.cos(k))
        p.fmu.doStep(t, 1e-3)
        t += 1e-3
    state = fmi.get_state(p.fmu)
    blob = fmi.serialize_state(p.fmu, state)

    def run(p, t):
        rows = []
        for k in range(50):
            p.set(tau1=0.3 * k, tau2=-0.1 * k, d1=0.2)
            p.fmu.doStep(t + k * 1e-3, 1e-3)
            rows.append(list(p.named(*OUTPUTS).values()))
        return rows

    first = run(p, t)
    fmi.set_state(p.fmu, state)
    second = run(p, t)
    assert first == second
    # serialised state into a fresh instance
    q = FmuHost(plant_fmu, name="other").enter_init().init()
    fmi.set_state(q.fmu, fmi.deserialize_state(q.fmu, blob))
    third = run(q, t)
    assert first == third
    fmi.free_state(p.fmu, state)
    p.close()
    q.close()


def test_plant_errors_name_the_variable_and_leave_the_instance_usable(project_fmus, fmi):
    """Each misuse gives fmi2Error / fmi3Error with a message naming the call, the state or
    the variable, keeps the previous value and leaves the instance usable: calls out of
    order, a bad parameter, non-finite inputs, bad steps, unknown value references, an
    output set, a wrong type, calls after terminate (FMI 3.0 also: the independent variable
    ``time`` cannot be set, Float32 is not supported, the time advances)."""
    plant = project_fmus["plant"]
    with FmuHost(plant) as p:
        assert f"{fmi.prefix}ExitInitializationMode is not allowed in Instantiated" in \
            p.error(p.fmu.exitInitializationMode)                                # out of order
        p.enter_init()
        p.set(m0=-1.0)
        assert "m0" in p.error(p.fmu.exitInitializationMode)
        with FmuHost(plant) as q:
            assert f"{fmi.prefix}DoStep is not allowed in Instantiated" in \
                q.error(q.step, 0.0, 1e-3)
            q.init()
            q.set(tau1=0.1)
            assert "tau1" in q.error(q.set, tau1=math.nan)
            assert q.value("tau1") == 0.1                  # the previous value is kept
            assert "tau2" in q.error(q.set, tau2=math.inf)
            assert "step size" in q.error(q.step, 0.0, 0.0)
            assert "communication point" in q.error(q.step, 0.5, 1e-3)
            assert "sub-steps" in q.error(q.step, 0.0, 100.0)
            assert "[999]" in q.error(fmi.getter(q.fmu, "Real"), [999])
            assert "999" in q.error(fmi.setter(q.fmu, "Real"), [999], [1.0])
            assert "q1 is an output" in q.error(q.set, q1=1.0)
            if fmi.version == 3:                           # FMI 2.0 has no variable time
                assert "independent variable" in q.error(q.fmu.setFloat64, [q.vr["time"]], [1.0])
            assert fmi.integer in q.error(fmi.getter(q.fmu, "Integer"), [0])
            if fmi.version == 3:                           # FMI 2.0 has no Float32
                assert "not supported" in q.error(q.fmu.getFloat32, [0])  # pythonfmu3 alone: abort
            n = len(q.messages)
            q.step(0.0, 1e-3)                              # still usable
            assert not q.errors(n)
            if fmi.version == 3:
                assert q.value("time") == 1e-3
            q.fmu.terminate()
            assert f"{fmi.prefix}DoStep is not allowed in Terminated" in \
                q.error(q.step, 1e-3, 1e-3)
