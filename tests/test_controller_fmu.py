"""Tests of the built FlexJointController FMU through fmpy (FMU2Slave, simulate).

The tests that take ``project_fmus`` (or ``make_any``) run for the FMI 2.0 and the FMI 3.0
build (FMU3Slave; ``fmi``: what differs between the two, tests/fmi_versions.py); the others
for FMI 2.0.
"""
from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmi_versions import FMI2
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmu_host import FmuHost

from fmu_controller import interface, laws, trajectory
from fmu_plant import dynamics as dyn

INPUTS = [v["name"] for v in interface.INPUTS]
OUTPUTS = [v["name"] for v in interface.OUTPUTS]
P = laws.ControllerParams()


# ----------------------------------------------------------------------------- helpers
@pytest.fixture(scope="module")
def fmu_dir(controller_fmu, tmp_path_factory):
    return extract(str(controller_fmu), str(tmp_path_factory.mktemp("ctrl_unzip")))


@pytest.fixture(scope="module")
def md(controller_fmu):
    return read_model_description(str(controller_fmu))


def _hosts(fmu, unzip_dir=None):
    """Yield a maker of controller instances of ``fmu``; close them all afterwards."""
    made = []

    def _make(name="ctrl"):
        c = FmuHost(fmu, unzip_dir, name=name)
        made.append(c)
        return c

    yield _make
    for c in made:
        try:
            c.close()                # terminate, then freeInstance even if terminate fails
        except FMICallException:     # an instance in an error state may refuse terminate
            pass


@pytest.fixture
def make(fmu_dir):
    """Instances of the FMI 2.0 controller."""
    yield from _hosts(fmu_dir)


@pytest.fixture
def make_any(project_fmus, tmp_path):
    """Instances of the controller of ``project_fmus`` (FMI 2.0 or 3.0)."""
    yield from _hosts(project_fmus["controller"], tmp_path / "unzip")


def measurements(t):
    """Smooth synthetic measurements: the paper trajectory minus a decaying error."""
    qd, dqd, _ = trajectory.paper(t)
    a = math.exp(-t)
    e = (0.2 * a * math.cos(3 * t), -0.17 * a)
    de = (-0.2 * a * (math.cos(3 * t) + 3 * math.sin(3 * t)), 0.17 * a)
    q = (qd[0] - e[0], qd[1] - e[1])
    dq = (dqd[0] - de[0], dqd[1] - de[1])
    return (q[0], q[1], dq[0], dq[1], dq[0] + 0.01 * math.sin(20 * t), dq[1])


def flat(out):
    return [out.tau[0], out.tau[1], out.tau_s[0], out.tau_s[1], out.tau_f[0], out.tau_f[1],
            out.tau_nn[0], out.tau_nn[1], out.tau_r[0], out.tau_r[1], out.qd[0], out.qd[1],
            out.e[0], out.e[1], out.s[0], out.s[1], out.w_norm]


def run_fmu(c, n, h, t0=0.0, k0=0):
    """Gauss-Seidel-style steps: set inputs at t_k, read all outputs, doStep; returns outputs."""
    rows = []
    for k in range(k0, k0 + n):
        t = t0 + k * h
        c.set_values(INPUTS, measurements(t))
        rows.append(c.get(*OUTPUTS))
        c.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    return np.array(rows)


def decode_state(c, fmi=FMI2):
    """The controller's FMU state, decoded (time, inputs, network arrays)."""
    from fmu_controller.FlexJointController import FlexJointController
    st = fmi.get_state(c.fmu)
    data = bytes(fmi.serialize_state(c.fmu, st))
    fmi.free_state(c.fmu, st)
    assert data[:8] == fmi.state_magic        # the status shim's 24-byte frame (build/shim_state_frame.h)
    return FlexJointController._fmu_state_from_bytes(data[24:])


# ----------------------------------------------------------------------------- model description
def test_model_description_matches_interface(md):
    assert md.modelName == interface.MODEL_NAME
    assert md.coSimulation.needsExecutionTool is False
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    ex = md.defaultExperiment
    assert (float(ex.startTime), float(ex.stopTime), float(ex.stepSize)) == (0.0, 20.0, 1e-3)
    by_name = {v.name: v for v in md.modelVariables}
    assert [v.name for v in md.modelVariables] == [v["name"] for v in interface.VARIABLES]
    units = {u.name for u in md.unitDefinitions}
    for spec in interface.VARIABLES:
        v = by_name[spec["name"]]
        assert v.description and v.causality == spec["causality"] and v.type == spec["type"]
        if v.type == "Real":
            assert v.unit == spec["unit"] and v.unit in units
    deps = {u.variable.name: sorted(d.name for d in (u.dependencies or [])) for u in md.outputs}
    assert set(deps) == set(OUTPUTS)
    for spec in interface.OUTPUTS:
        assert deps[spec["name"]] == sorted(spec["depends_on"]), spec["name"]
    assert deps["qd1"] == deps["qd2"] == deps["w_norm"] == []
    assert set(deps["tau1"]) == {"q1", "q2", "dq1", "dq2", "dtheta1"}
    for name in ("n_hidden", "seed", "trajectory"):
        assert by_name[name].type == "Integer"
    for name in ("enable_fast", "enable_nn", "adapt_centres", "adapt_widths"):
        assert by_name[name].type == "Boolean"


# ----------------------------------------------------------------------------- semantics
def test_outputs_are_the_laws_of_the_latest_inputs_without_delay(make):
    """FMU outputs == the pure laws at (t_k, u_k) with W, c, sigma advanced by Euler, bit for bit."""
    c = make().init()
    h, n = 1e-3, 300
    rows = run_fmu(c, n, h)
    net = laws.initial_network(P)
    t_fmu = 0.0                     # between steps the FMU's time is the end t + h of the last step
    for k in range(n):
        out, sample = laws.evaluate(t_fmu, measurements(k * h), net, P)
        assert rows[k].tolist() == flat(out), k
        net = laws.adapt(net, sample, P, h)
        t_fmu = k * h + h
    # a new input is seen at once by the next read (same communication point, no delay)
    t = t_fmu
    u = list(measurements(t))
    c.set_values(INPUTS, u)
    first = c.get(*OUTPUTS)
    u[0] += 0.01
    c.set_values(INPUTS, u)
    second = c.get(*OUTPUTS)
    assert second == flat(laws.evaluate(t, u, net, P)[0]) and second[0] != first[0]
    assert second[OUTPUTS.index("e1")] == pytest.approx(first[OUTPUTS.index("e1")] - 0.01)
    # the exact arrays inside the FMU equal the in-process replica
    state = decode_state(c)
    for a, b in zip(state["net"], net):
        assert np.array_equal(a, b)


def test_halving_the_communication_step_converges(make):
    """Sampled-data controller: the adaptation (explicit Euler, inputs held) converges O(h)."""
    T = 2.0
    finals = []
    for h in (4e-3, 2e-3, 1e-3, 5e-4):
        c = make(f"h{h}").init()
        run_fmu(c, int(round(T / h)), h)
        c.set_values(INPUTS, measurements(T))
        finals.append(np.array([c.value("w_norm"), c.value("tau_nn1"), c.value("tau_nn2"), c.value("tau1")]))
    d = [np.abs(finals[i] - finals[i + 1]).max() for i in range(3)]
    ratios = [d[0] / d[1], d[1] / d[2]]
    assert all(1.6 < r < 2.5 for r in ratios), (d, ratios)
    assert d[2] < 1e-2 * np.abs(finals[-1]).max()


def test_state_get_set_and_serialize_give_identical_continuation(make_any, fmi):
    """A state set again, deserialised, or deserialised into a fresh instance with default
    parameters (the state carries the parameters) continues bit for bit."""
    h = 1e-3
    c = make_any().init(seed=7, n_hidden=20, K2=0.3)
    run_fmu(c, 150, h)
    st = fmi.get_state(c.fmu)
    ref = run_fmu(c, 100, h, k0=150)
    fmi.set_state(c.fmu, st)
    again = run_fmu(c, 100, h, k0=150)
    assert np.array_equal(ref, again)
    data = fmi.serialize_state(c.fmu, st)
    st2 = fmi.deserialize_state(c.fmu, data)
    fmi.set_state(c.fmu, st2)
    assert np.array_equal(ref, run_fmu(c, 100, h, k0=150))
    # into a fresh instance with default parameters: the state carries the parameters
    fresh = make_any("fresh").init()
    st3 = fmi.deserialize_state(fresh.fmu, data)
    fmi.set_state(fresh.fmu, st3)
    assert np.array_equal(ref, run_fmu(fresh, 100, h, k0=150))
    for s in (st, st2):
        fmi.free_state(c.fmu, s)
    fmi.free_state(fresh.fmu, st3)
    assert not [m for m in c.messages + fresh.messages if m[0] >= 3]


def test_serialized_arrays_round_trip_exactly(make):
    from fmu_controller.FlexJointController import FlexJointController
    c = make().init()
    run_fmu(c, 50, 1e-3)
    state = decode_state(c)
    again = FlexJointController._fmu_state_from_bytes(FlexJointController._fmu_state_to_bytes(state))
    for a, b in zip(state["net"], again["net"]):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert again["time"] == state["time"] and again["u"] == state["u"]
    assert np.linalg.norm(state["net"][0]) > 0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("name", INPUTS)
def test_non_finite_input_gives_error_naming_it_and_leaves_network_unchanged(make, name, bad):
    h = 1e-3
    c = make().init()
    run_fmu(c, 20, h)
    before = decode_state(c)
    with pytest.raises(FMICallException) as info:
        c.fmu.setReal([c.vr[name]], [bad])
    assert info.value.status == 3
    assert any(s == 3 and f"input {name} " in m for s, m in c.messages), c.messages
    with pytest.raises(FMICallException) as info:
        c.fmu.doStep(currentCommunicationPoint=20 * h, communicationStepSize=h)
    assert info.value.status == 3
    after = decode_state(c)
    for a, b in zip(before["net"], after["net"]):
        assert np.array_equal(a, b)
    assert after["time"] == before["time"] and after["u"] == before["u"]
    # a finite value heals it: the continuation equals that of a run that never saw the bad value
    rest = run_fmu(c, 10, h, k0=20)
    ref = make("ref").init()
    run_fmu(ref, 20, h)
    assert np.array_equal(rest, run_fmu(ref, 10, h, k0=20))


@pytest.mark.parametrize("name, value", [
    ("Kv1", -1.0), ("Lambda2", 0.0), ("lam", -0.3), ("gamma", -1.0), ("K1", -6.0), ("K3", -0.1),
    ("Kf2", -10.0), ("n_hidden", 0), ("delta", 0.0), ("delta", -1.0), ("width_min", 0.0),
    ("width_max", -1.0), ("sigma_min", 0.0), ("tau_max", -5.0), ("trajectory", 9), ("seed", -2),
    ("move_time", 0.0), ("Kv2", math.nan),
])
def test_invalid_parameter_gives_error_at_initialization_naming_it(make, name, value):
    c = make()
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.set(**{name: value})
    with pytest.raises(FMICallException) as info:
        c.fmu.exitInitializationMode()
    assert info.value.status == 3
    assert any(s == 3 and f"parameter {name} " in m for s, m in c.messages), c.messages
    with pytest.raises(FMICallException) as info:
        c.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
    assert info.value.status == 3


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan])
def test_non_positive_step_gives_error(make, h):
    c = make().init()
    run_fmu(c, 5, 1e-3)
    before = decode_state(c)
    with pytest.raises(FMICallException) as info:
        c.fmu.doStep(currentCommunicationPoint=5e-3, communicationStepSize=h)
    assert info.value.status == 3
    after = decode_state(c)
    assert after["time"] == before["time"]
    assert all(np.array_equal(a, b) for a, b in zip(before["net"], after["net"]))


def test_controller_errors_name_the_variable(project_fmus, fmi):
    """A bad parameter fails exitInitializationMode naming it; a non-finite or out-of-range
    input is refused naming it, and so is the next doStep, until finite values heal the
    instance, whose time then advances as usual; a getter of the wrong type names the type."""
    controller = project_fmus["controller"]
    with FmuHost(controller) as c:
        c.enter_init()
        c.set(n_hidden=0)
        assert "n_hidden" in c.error(c.fmu.exitInitializationMode)
    with FmuHost(controller) as c:
        c.init()
        assert "dq1" in c.error(c.set, dq1=math.nan)
        assert "q2" in c.error(c.set, q2=1e9)               # outside its physical range
        assert "doStep refused" in c.error(c.step, 0.0, 1e-3)
        c.set(dq1=0.0, q2=1.4)
        n = len(c.messages)
        c.step(0.0, 1e-3)
        assert not c.errors(n) and decode_state(c, fmi)["time"] == 1e-3
        if fmi.version == 3:                                # FMI 2.0 has no variable time
            assert c.value("time") == 1e-3
        assert fmi.real in c.error(fmi.getter(c.fmu, "Real"), [c.vr["enable_nn"]])
        assert fmi.integer in c.error(fmi.getter(c.fmu, "Integer"), [c.vr["q1"]])


def test_fixed_parameter_cannot_change_after_initialization(make):
    c = make().init()
    with pytest.raises(FMICallException) as info:
        c.set(Kv1=3.0)
    assert info.value.status == 3
    assert c.fmu.getReal([c.vr["Kv1"]]) == [25.0]
    with pytest.raises(FMICallException):
        c.set(n_hidden=3)
    with pytest.raises(FMICallException):
        c.set(enable_nn=False)


def test_switches_through_the_fmu(make):
    base = make("base").init(enable_nn=False, enable_fast=False)
    rows = run_fmu(base, 50, 1e-3)
    i = {n: OUTPUTS.index(n) for n in OUTPUTS}
    assert not rows[:, [i["tau_nn1"], i["tau_nn2"], i["tau_r1"], i["tau_r2"], i["w_norm"]]].any()
    assert not rows[:, [i["tau_f1"], i["tau_f2"]]].any()
    np.testing.assert_allclose(rows[:, i["tau1"]], 25.0 * rows[:, i["s1"]], rtol=1e-14)
    lim = make("lim").init(tau_max=3.0)
    rows = run_fmu(lim, 50, 1e-3)
    assert np.abs(rows[:, [i["tau1"], i["tau2"]]]).max() == pytest.approx(3.0)
    p2p = make("p2p").init(trajectory=2, q1_target=1.1, q2_target=0.3, move_time=2.0)
    p2p.set_values(INPUTS, measurements(0.0))
    assert (p2p.value("qd1"), p2p.value("qd2")) == pytest.approx((0.2, 1.4))


# ----------------------------------------------------------------------------- standalone use
def _write_input_csv(path, t_end=2.0, dt=0.01):
    with open(path, "w") as f:
        f.write("time," + ",".join(INPUTS) + "\n")
        for k in range(int(round(t_end / dt)) + 1):
            t = k * dt
            f.write(f"{t:.6g}," + ",".join(f"{v:.12g}" for v in measurements(t)) + "\n")


def test_fmpy_simulate_runs_alone_with_input_csv(controller_fmu, tmp_path):
    csv = tmp_path / "controller_input.csv"
    _write_input_csv(csv)
    out = tmp_path / "out.csv"
    fmpy_cli = shutil.which("fmpy", path=str(Path(sys.executable).parent)) or shutil.which("fmpy")
    cmd = ([fmpy_cli] if fmpy_cli else [sys.executable, "-m", "fmpy"]) + [
        "simulate", str(controller_fmu), "--input-file", str(csv), "--stop-time", "2",
        "--output-interval", "0.001", "--output-file", str(out),
        "--output-variables", "tau1", "tau2", "e1", "e2", "w_norm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert len(data) == 2001 and data["time"][-1] == pytest.approx(2.0)
    assert np.isfinite(data["tau1"]).all() and data["w_norm"][-1] > 0
    # the same through the Python API with a structured input array
    arr = np.genfromtxt(csv, delimiter=",", names=True)
    res = simulate_fmu(str(controller_fmu), input=arr, stop_time=2.0, output_interval=1e-3,
                       output=["tau1", "e1"])
    np.testing.assert_allclose(res["tau1"], data["tau1"], rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- with the plant FMU
def test_gauss_seidel_loop_with_the_plant_fmu_matches_the_in_process_loop(plant_fmu, make, tmp_path):
    """Plant outputs -> controller inputs -> controller tau -> plant inputs -> step both:
    no one-step delay, so the FMU loop reproduces the in-process sampled-data loop."""
    plant = FmuHost(plant_fmu, tmp_path / "p", "plant").init()
    pvr = plant.vr
    ctrl = make().init()
    meas_vrs = [pvr[n] for n in INPUTS]                  # controller inputs = plant outputs by name
    tau_vrs = [pvr["tau1"], pvr["tau2"]]
    h, n = 1e-3, 3000
    e_fmu = []
    for k in range(n):
        t = k * h
        ctrl.set_values(INPUTS, plant.fmu.getReal(meas_vrs))
        tau = ctrl.fmu.getReal([ctrl.vr["tau1"], ctrl.vr["tau2"]])
        e_fmu.append((ctrl.value("e1"), ctrl.value("e2")))
        plant.fmu.setReal(tau_vrs, tau)
        ctrl.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        plant.step(t, h)
    plant.close()
    # the same loop in-process (controller time as the FMU keeps it: t_k = t_{k-1} + h)
    mdl = dyn.make_model(dyn.PlantParams())
    y = dyn.initial_state()
    net = laws.initial_network(P)
    e_ref, t_ctrl = [], 0.0
    for k in range(n):
        out, sample = laws.evaluate(t_ctrl, (y[1], y[2], y[4], y[5], y[8], y[9]), net, P)
        e_ref.append(out.e)
        net = laws.adapt(net, sample, P, h)
        t_ctrl = k * h + h
        y = dyn.advance(y, h, 1e-3, out.tau[0], out.tau[1], 0.0, 0.0, mdl)
    e_fmu, e_ref = np.array(e_fmu), np.array(e_ref)
    np.testing.assert_allclose(e_fmu, e_ref, rtol=0, atol=1e-9)
    assert np.abs(e_fmu[2000:]).max() < 0.02
