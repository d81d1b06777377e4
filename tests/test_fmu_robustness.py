"""Bad input never crashes, hangs or lies (issue 10, the FMU half), through the built FMUs.

Each test meets the FMUs as a user does: fmpy's FMU2Slave (ctypes calls into the
binary), a logger that records the messages, and subprocesses where a failure
could take the host down (a crash there fails the test instead of pytest). The tests
that take ``project_fmus`` run for the FMI 2.0 and the FMI 3.0 build (FMU3Slave; ``fmi``:
what differs between the two, tests/fmi_versions.py).
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import fmi_versions
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmu_host import FmuHost

from fmu_controller import interface as ctrl_itf
from fmu_plant import interface as plant_itf

FMI2_OK, FMI2_ERROR = 0, 3
REPO = Path(__file__).resolve().parent.parent
H = 1e-3


@pytest.fixture(scope="module")
def dirs(built_fmus, tmp_path_factory):
    return {k: extract(str(p), str(tmp_path_factory.mktemp(f"unzip_{k}")))
            for k, p in built_fmus.items()}


@pytest.fixture
def make(built_fmus, dirs):
    made = []

    def _make(kind, name="x"):
        s = FmuHost(dirs[kind], name=name)
        made.append(s)
        return s
    yield _make
    for s in made:
        s.close(terminate=False)


PLANT_OUT = [v["name"] for v in plant_itf.OUTPUTS]
CTRL_IN = [v["name"] for v in ctrl_itf.INPUTS]
CTRL_OUT = [v["name"] for v in ctrl_itf.OUTPUTS]
SANE = dict(q1=0.2, q2=1.4, dq1=0.01, dq2=-0.02, dtheta1=0.03, dtheta2=0.0)


def ctrl_state(c):
    """The controller's FMU state, decoded (time, inputs, network arrays)."""
    from fmu_controller.FlexJointController import FlexJointController
    st = c.fmu.getFMUstate()
    data = bytes(c.fmu.serializeFMUstate(st))
    c.fmu.freeFMUstate(st)
    assert data[:8] == b"SRFMUST1"            # the status shim's frame, see below
    return FlexJointController._fmu_state_from_bytes(data[24:])


# ------------------------------------------------------------------ bounded work (plant)
@pytest.mark.parametrize("h", [1e-9, 0.5 * plant_itf.MIN_SUBSTEP, 0.0])
def test_plant_refuses_a_substep_below_the_minimum(make, h):
    p = make("plant")
    p.fmu.setupExperiment(startTime=0.0)
    p.fmu.enterInitializationMode()
    p.set(max_substep=h)
    msg = p.error(p.fmu.exitInitializationMode)
    assert "max_substep" in msg and f"{plant_itf.MIN_SUBSTEP:g}" in msg
    t0 = time.perf_counter()
    # a failed exit stays in InitializationMode (the status shim's state table)
    assert "fmi2DoStep is not allowed in InitializationMode" in p.error(p.fmu.doStep, 0.0, H)
    assert time.perf_counter() - t0 < 1.0


def test_plant_accepts_the_smallest_substep(make):
    p = make("plant").init(max_substep=plant_itf.MIN_SUBSTEP)
    p.fmu.doStep(0.0, 1e-4)                                  # 100 sub-steps
    assert all(math.isfinite(v) for v in p.get(*PLANT_OUT))


@pytest.mark.parametrize("h", [1e6, 1e300, (plant_itf.MAX_SUBSTEPS + 1) * 1e-3])
def test_plant_refuses_a_step_needing_too_many_substeps_at_once(make, h):
    p = make("plant").init()
    before = p.get(*PLANT_OUT)
    t0 = time.perf_counter()
    msg = p.error(p.fmu.doStep, 0.0, h)
    assert time.perf_counter() - t0 < 1.0                    # refused before any work
    assert "sub-steps" in msg and str(plant_itf.MAX_SUBSTEPS) in msg
    assert p.get(*PLANT_OUT) == before
    p.fmu.doStep(0.0, H)                                     # usable, same time point


def test_plant_takes_a_step_of_exactly_the_limit(make):
    p = make("plant").init(max_substep=1e-2)
    p.fmu.doStep(0.0, plant_itf.MAX_SUBSTEPS * 1e-2)         # 10 000 sub-steps: allowed
    assert all(math.isfinite(v) for v in p.get(*PLANT_OUT))


# ------------------------------------------------------------------ communication points
@pytest.mark.parametrize("kind", ["plant", "controller"])
@pytest.mark.parametrize("t", [math.nan, math.inf, 1e300, 2 * H, 0.0, -H, 1.5 * H])
def test_communication_point_that_does_not_continue_is_refused(make, kind, t):
    s = make(kind).init()
    if kind == "controller":
        s.set(**SANE)
    s.fmu.doStep(0.0, H)
    probe = PLANT_OUT if kind == "plant" else CTRL_OUT
    before = s.get(*probe)
    msg = s.error(s.fmu.doStep, t, H)
    assert "communication point" in msg and "expected" in msg
    assert s.get(*probe) == before
    s.fmu.doStep(H, H)                                       # the right point still works
    if kind == "controller":
        assert ctrl_state(s)["time"] == 2 * H


@pytest.mark.parametrize("kind", ["plant", "controller"])
def test_first_step_starts_at_the_start_time(project_fmus, fmi, kind):
    """The start time (FMI 2.0: of fmi2SetupExperiment; FMI 3.0: of
    fmi3EnterInitializationMode, which pythonfmu3 drops and the shim hands to the slave)
    reaches the slave: a first step from 0 is refused naming the communication point
    expected, steps from the start time are accepted (FMI 3.0 also: the variable time is
    the start time, then advances)."""
    with FmuHost(project_fmus[kind]) as s:
        s.init(t0=5.0)
        if fmi.version == 3:                           # FMI 2.0 has no variable time
            assert s.value("time") == 5.0
        msg = s.error(s.fmu.doStep, 0.0, H)
        assert "communication point" in msg and "expected 5.0 s" in msg
        n = len(s.messages)
        s.fmu.doStep(5.0, H)                 # fmpy raises on a status other than fmi2OK/fmi3OK
        if fmi.version == 3:
            assert s.value("time") == 5.0 + H
        s.fmu.doStep(5.0 + H, H)
        assert not s.errors(n), s.errors(n)


@pytest.mark.parametrize("kind", ["plant", "controller"])
def test_a_master_computing_t_as_n_h_is_accepted(make, kind):
    """Rounding of t0 + n h against the FMU's own t + h is inside the tolerance."""
    s = make(kind).init(t0=0.1)
    if kind == "controller":
        s.set(**SANE)
    for n in range(300):
        s.fmu.doStep(0.1 + n * 3e-4, 3e-4)   # fmpy raises on a status other than fmi2OK
    assert not s.errors(), s.errors()


# ------------------------------------------------------------------ after terminate
@pytest.mark.parametrize("kind, inputs", [("plant", {"tau1": 1.0}), ("controller", SANE)])
def test_calls_after_terminate_are_refused(make, kind, inputs):
    s = make(kind).init()
    s.set(**inputs)
    s.fmu.doStep(0.0, H)
    s.fmu.terminate()
    probe = PLANT_OUT if kind == "plant" else CTRL_OUT
    before = s.get(*probe)                                    # getters are allowed
    assert "fmi2DoStep is not allowed in Terminated" in s.error(s.fmu.doStep, H, H)
    assert "fmi2SetReal is not allowed in Terminated" in s.error(s.set, **inputs)
    assert s.get(*probe) == before


# ------------------------------------------------------------------ controller input range
@pytest.mark.parametrize("value", [1e307, -1e307, 2 * ctrl_itf.ANGLE_RANGE])
def test_controller_refuses_a_huge_input_and_heals(make, value):
    c = make("controller").init()
    ref = make("controller", "ref").init()
    rows, ref_rows = [], []
    for k in range(10):
        for x in (c, ref):
            x.set(**SANE)
            (rows if x is c else ref_rows).append(x.get(*CTRL_OUT))
            x.fmu.doStep(k * H, H)
    msg = c.error(c.set, q1=value)
    assert "input q1" in msg and "range" in msg
    out = c.get(*CTRL_OUT)                                   # previous value kept
    assert all(math.isfinite(v) for v in out)
    assert "q1" in c.error(c.fmu.doStep, 10 * H, H)          # no adaptation with it
    for k in range(10, 20):                                  # sane inputs again: as if never seen
        for x in (c, ref):
            x.set(**SANE)
            (rows if x is c else ref_rows).append(x.get(*CTRL_OUT))
            x.fmu.doStep(k * H, H)
    assert rows == ref_rows
    net = ctrl_state(c)["net"]
    assert all(np.isfinite(a).all() for a in net)


def test_input_ranges_are_documented_in_the_table_and_the_model_description(built_fmus):
    md = read_model_description(str(built_fmus["controller"]))
    desc = {v.name: v.description for v in md.modelVariables}
    for v in ctrl_itf.INPUTS:
        assert v["min"] < 0 < v["max"] and v["min"] == -v["max"]
        assert f"{v['max']:g}" in desc[v["name"]]
    # the paper's diverging case (tau_f off) stays well inside (max |dtheta| ~ 1.2e4 rad/s)
    assert ctrl_itf.RATE_RANGE >= 5 * 1.25e4


def test_controller_output_that_overflows_is_an_error_not_ok(make):
    """Finite but absurd gains: outputs that overflow fail the read; the network stays finite."""
    c = make("controller")
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.set(Lambda1=1e300, Kv1=1e10)
    c.fmu.exitInitializationMode()
    c.set(**dict(SANE, q1=1e5))
    for _ in range(2):                                        # every read fails, not just the first
        msg = c.error(c.get, "tau1", "tau2")
        assert "not finite" in msg and "tau1" in msg
    c.error(c.fmu.doStep, 0.0, H)
    c.set(**dict(SANE, q1=0.0))                               # e = 0: finite outputs again
    tau = c.get("tau1", "tau2")
    assert all(math.isfinite(v) for v in tau)


def test_controller_does_not_commit_a_non_finite_adaptation(make):
    c = make("controller")
    c.fmu.setupExperiment(startTime=0.0)
    c.fmu.enterInitializationMode()
    c.set(K1=1e300)                                          # W would be ~1e297: ||W||^2 overflows
    c.fmu.exitInitializationMode()
    c.set(**SANE)
    assert all(math.isfinite(v) for v in c.get(*CTRL_OUT))
    before = ctrl_state(c)
    msg = c.error(c.fmu.doStep, 0.0, H)
    assert "non-finite" in msg
    after = ctrl_state(c)
    assert after["time"] == before["time"] == 0.0
    assert all(np.array_equal(a, b) for a, b in zip(before["net"], after["net"]))


# ------------------------------------------------------------------ serialized state
_STATE_SCRIPT = textwrap.dedent("""
    import json, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave
    own, other, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
    def slave(path, name):
        md = read_model_description(path)
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        s.instantiate(loggingOn=False)
        s.setupExperiment(startTime=0.0); s.enterInitializationMode(); s.exitInitializationMode()
        s.outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        return s
    a, b = slave(own, "a"), slave(other, "b")
    a.doStep(0.0, 1e-3)
    good = a.serializeFMUstate(a.getFMUstate())
    foreign = b.serializeFMUstate(b.getFMUstate())
    flipped = bytearray(good); flipped[len(good) // 2] ^= 0x55
    blobs = {"truncated": good[: len(good) // 2], "empty": b"", "garbage": bytes(range(256)) * 4,
             "foreign": foreign, "not-json": b"\\xff\\xfe" + good[2:], "json-list": b"[1, 2, 3]",
             "flipped": bytes(flipped)}
    outcome = {}
    before = a.getReal(a.outs)
    for r in range(rounds):
        for name, blob in blobs.items():
            statuses = []
            try:
                st = a.deSerializeFMUstate(blob)
                statuses.append(0)
                try:
                    a.setFMUstate(st)
                    statuses.append(0)
                except FMICallException as e:
                    statuses.append(e.status)
            except FMICallException as e:
                statuses.append(e.status)
            outcome[name] = statuses
            assert a.getReal(a.outs) == before, name
    a.doStep(1e-3, 1e-3)                  # still usable
    st = a.deSerializeFMUstate(good); a.setFMUstate(st)
    assert a.getReal(a.outs) == before
    a.doStep(1e-3, 1e-3)
    a.terminate(); a.freeInstance(); b.terminate(); b.freeInstance()
    print(json.dumps(outcome))
""")


@pytest.mark.parametrize("kind", ["plant", "controller"])
def test_bad_serialized_state_gives_error_and_leaves_the_instance_usable(built_fmus, kind):
    other = "controller" if kind == "plant" else "plant"
    proc = subprocess.run([sys.executable, "-c", _STATE_SCRIPT, str(built_fmus[kind]),
                           str(built_fmus[other]), "20"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    outcome = json.loads(proc.stdout.strip().splitlines()[-1])
    for name, statuses in outcome.items():
        # the status shim's frame (size, CRC-32, model) refuses it at deserialisation
        assert statuses == [FMI2_ERROR], (name, statuses)


@pytest.mark.parametrize("kind", ["plant", "controller"])
def test_a_state_that_passes_the_frame_but_is_not_valid_is_refused_by_the_slave(make, kind):
    """setFMUstate with a foreign state object (the other FMU's, same process) is an error."""
    s = make(kind).init()
    o = make("controller" if kind == "plant" else "plant").init()
    st = o.fmu.getFMUstate()
    before = s.get(*(PLANT_OUT if kind == "plant" else CTRL_OUT))
    assert "state" in s.error(s.fmu.setFMUstate, st)
    assert s.get(*(PLANT_OUT if kind == "plant" else CTRL_OUT)) == before
    s.fmu.doStep(0.0, H)
    o.fmu.freeFMUstate(st)


def _plant_inputs(k):
    return {"tau1": 0.5 * math.sin(0.01 * k), "tau2": -0.2, "d1": 0.01, "d2": 0.0}


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_fmu_state_replays_bit_identically_and_bad_bytes_are_refused(project_fmus, fmi,
                                                                     other_version_fmus, key):
    """A state set again, or serialised and deserialised, replays the next 20 steps bit for
    bit; corrupted and truncated bytes and a state of the other FMI version's build (another
    frame) are refused naming why, and the state still restores after the refusals."""
    outputs = PLANT_OUT if key == "plant" else CTRL_OUT
    with FmuHost(project_fmus[key]) as host:
        host.init()
        t, h = 0.0, 1e-3

        def run(t0, k):
            for i in range(k):
                if key == "plant":
                    host.set(**_plant_inputs(i))
                else:
                    host.set(q1=0.2 + 0.01 * i, dq1=0.05)
                host.step(t0 + i * h, h)
            return host.get(*outputs)

        run(t, 20)
        t = 20 * h
        state = fmi.get_state(host.fmu)
        blob = fmi.serialize_state(host.fmu, state)
        first = run(t, 20)
        fmi.set_state(host.fmu, state)
        assert run(t, 20) == first
        fmi.set_state(host.fmu, fmi.deserialize_state(host.fmu, blob))
        assert run(t, 20) == first
        fmi.get_state(host.fmu)                               # reuse/free the state handles
        corrupt = bytearray(blob)
        corrupt[len(blob) // 2] ^= 0x20
        assert "corrupted" in host.error(fmi.deserialize_state, host.fmu, bytes(corrupt))
        assert "truncated" in host.error(fmi.deserialize_state, host.fmu, blob[:-5])
        other_fmi = fmi_versions.of(other_version_fmus[key])
        with FmuHost(other_version_fmus[key]) as other:
            other.init()
            foreign = other_fmi.serialize_state(other.fmu, other_fmi.get_state(other.fmu))
        assert "state header" in host.error(fmi.deserialize_state, host.fmu, foreign)
        fmi.set_state(host.fmu, state)                        # still restores after refusals
        assert run(t, 20) == first
        fmi.free_state(host.fmu, state)


# ------------------------------------------------------------------ memory
_MEMORY_SCRIPT = textwrap.dedent("""
    import gc, json, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path, warm, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="m")
    def rss_kb():
        with open("/proc/self/status") as f:
            return next(int(l.split()[1]) for l in f if l.startswith("VmRSS"))
    def cycle():
        fmu.instantiate(loggingOn=False)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode(); fmu.exitInitializationMode()
        fmu.doStep(0.0, 1e-3)
        fmu.terminate(); fmu.freeInstance()
    for _ in range(warm):
        cycle()
    gc.collect(); r0 = rss_kb(); p0 = len(sys.path)
    for _ in range(n):
        cycle()
    gc.collect()
    print(json.dumps({"rss_growth_kb": rss_kb() - r0, "sys_path_growth": len(sys.path) - p0}))
""")


@pytest.mark.parametrize("kind", ["plant", "controller"])
def test_thousand_instantiate_free_cycles_grow_rss_by_less_than_5_mb(built_fmus, kind):
    proc = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(built_fmus[kind]),
                           "50", "1000"], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["rss_growth_kb"] < 5 * 1024, res               # was ~40-60 MB
    assert res["sys_path_growth"] == 0, res


def test_recycling_rule_for_long_lived_workers():
    from orchestrator.cosim import memory as fmu_memory
    assert fmu_memory.rss_bytes() > 0
    assert not fmu_memory.should_recycle(0)
    assert fmu_memory.should_recycle(fmu_memory.CASES_PER_PROCESS)
    assert fmu_memory.should_recycle(1, fmu_memory.rss_bytes() - fmu_memory.MAX_RSS_GROWTH - 1)
    assert not fmu_memory.should_recycle(1, fmu_memory.rss_bytes())
