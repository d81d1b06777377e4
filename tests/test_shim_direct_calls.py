"""The FMI 2.0 status shim's direct calls (build/fmi2_shim_direct.h;
docs/design.md, section 9): fmi2SetReal, fmi2GetReal and fmi2DoStep call the slave's
Python methods from the shim, past pythonfmu's C++. Everything a host sees must be what it
sees through pythonfmu (``SPACEROBOT_DIRECT_CALLS=0``): statuses, values, messages with
their categories, the status inquiries, reset, fmi2Fatal after a Python exception; and a
co-simulation gives bit-identical results.

The transcripts run in child processes with plain fmpy (a Python exception inside an FMU
call makes pythonfmu release objects it later uses again: not in the test runner).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from spacerobot_build import build_fmus

REPO = Path(__file__).resolve().parents[1]

# One host script: a fixed sequence of FMI calls on one FMU; per call the status (an
# exception of fmpy gives its status), the values read and the messages logged.
TRANSCRIPT = textwrap.dedent(r'''
    import json, math, sys
    from ctypes import byref, c_double, c_int
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,
                           fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2LastSuccessfulTime, fmi2Terminated)
    from fmpy import calloc, free

    path, plan = sys.argv[1], json.loads(sys.argv[2])
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    log = []

    def logger(env, name, status, category, message):
        log.append([status, (category or b"").decode(), message.decode()])

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="probe")
    s.instantiate(callbacks=cb, loggingOn=True)
    rows = []

    def refs(names):
        return [vr[n] if isinstance(n, str) else n for n in names]

    def record(call, fn):
        n = len(log)
        try:
            value, status = fn(), 0
        except FMICallException as exc:
            value, status = None, exc.status
        rows.append([call, status, value, log[n:]])

    def init():
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()

    def real_status():
        x = c_double()
        s.fmi2GetRealStatus(s.component, fmi2LastSuccessfulTime, byref(x))
        return x.value

    def boolean_status():
        x = c_int()
        s.fmi2GetBooleanStatus(s.component, fmi2Terminated, byref(x))
        return x.value

    record("init", init)
    for op, *args in plan:
        if op == "set":
            names, values = args
            record(f"set {names}", lambda: s.setReal(refs(names), [float(v) for v in values]))
        elif op == "get":
            names = args[0]
            record(f"get {names}", lambda: [repr(v) for v in s.getReal(refs(names))])
        elif op == "outputs":
            record("outputs", lambda: [repr(v) for v in s.getReal(outputs)])
        elif op == "step":
            t, h = args
            record(f"step {t} {h}", lambda: s.doStep(t, h))
        elif op == "status":
            record("status", lambda: [repr(real_status()), boolean_status()])
        elif op == "reset":
            record("reset", lambda: (s.reset(), init()))
        elif op == "terminate":
            record("terminate", s.terminate)
    s.freeInstance()
    taken = [m.DIRECT_TAKEN for k, m in sys.modules.items() if k.endswith(".pythonfmu_compat")]
    print(json.dumps({"rows": rows, "taken": taken}))
''')

INPUTS = ["q1", "q2", "dq1", "dq2", "dtheta1", "dtheta2"]
GOOD = [0.1, 0.2, 0.01, -0.02, 0.03, 0.0]

CONTROLLER_PLAN = [
    ["get", ["tau1", "tau2"]],
    ["set", INPUTS, GOOD], ["outputs"], ["step", 0.0, 1e-3], ["status"],
    ["set", ["q1"], [float("nan")]], ["step", 1e-3, 1e-3],            # NaN input, refused
    ["set", ["q2"], [2e6]],                                            # out of range
    ["get", [9999]], ["get", [2**32 - 1]],                             # unknown references
    ["set", INPUTS, GOOD], ["step", 0.5, 1e-3],                        # a jump in time
    ["step", 1e-3, 1e-3], ["outputs"], ["status"],
    ["reset"], ["set", INPUTS, GOOD], ["step", 0.0, 1e-3], ["outputs"], ["status"],
    ["terminate"], ["set", INPUTS, GOOD], ["step", 1e-3, 1e-3],
]
PLANT_PLAN = [
    ["outputs"], ["set", ["tau1", "tau2"], [1.0, -0.5]], ["step", 0.0, 1e-3], ["outputs"],
    ["set", ["tau1"], [float("inf")]], ["set", ["q1"], [0.3]],        # not finite; an output
    ["step", 2e-3, 1e-3], ["step", 1e-3, -1.0],                        # jump; bad step size
    ["step", 1e-3, 100.0],                                              # too many sub-steps
    ["get", ["q1", "dq1", 9999]], ["step", 1e-3, 1e-3], ["status"],
    ["reset"], ["set", ["tau1", "tau2"], [0.5, 0.5]], ["step", 0.0, 1e-3], ["outputs"],
    ["status"], ["terminate"], ["step", 1e-3, 1e-3], ["set", ["tau1"], [0.0]],
]


def _transcript(fmu: Path, plan, direct: bool) -> dict:
    env = dict(os.environ, SPACEROBOT_DIRECT_CALLS="1" if direct else "0")
    proc = subprocess.run([sys.executable, "-c", TRANSCRIPT, str(fmu), json.dumps(plan)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


@pytest.mark.parametrize("key, plan, times", [
    ("controller", CONTROLLER_PLAN, [1e-3, 2e-3, 1e-3]), ("plant", PLANT_PLAN, [2e-3, 1e-3])])
def test_direct_calls_show_a_host_what_pythonfmu_shows(built_fmus, key, plan, times):
    direct = _transcript(built_fmus[key], plan, direct=True)
    bridged = _transcript(built_fmus[key], plan, direct=False)
    # the shim took the slave at fmi2Instantiate and again at fmi2Reset, only when asked
    assert direct["taken"] == [2] and bridged["taken"] == [0], (direct["taken"],
                                                                bridged["taken"])
    assert direct["rows"] == bridged["rows"]
    rows = direct["rows"]
    statuses = [status for _, status, _, _ in rows]
    assert statuses[0] == 0 and 3 in statuses, rows                   # errors were made
    errors = [m for *_, logged in rows for m in logged if m[0] == 3]
    assert errors and all(category == "logStatusError" for _, category, _ in errors), errors
    # fmi2LastSuccessfulTime: the end of the last doStep the slave returned from (as
    # pythonfmu keeps it: also of a step the shim made fmi2Error); never fmi2Terminated
    status = [value for call, _, value, _ in rows if call == "status"]
    assert status == [[repr(t), 0] for t in times], status


RAISING = '''
        import os as _os

        def _raising(name, call):
            def method(*args):
                if _os.environ.get("RAISE_IN") == name:
                    raise KeyboardInterrupt(f"raised in {name}")
                return call(*args)
            return method

        self.set_real = _raising("set_real", self.set_real)
        self.get_real = _raising("get_real", self.get_real)
        self.do_step = _raising("do_step", self.do_step)
        offer_direct_calls(self)'''


@pytest.fixture(scope="module")
def raising_plant(tmp_path_factory) -> Path:
    """The plant with set_real, get_real and do_step that raise KeyboardInterrupt (not an
    Exception: the slave cores catch those) when $RAISE_IN names them."""
    src = tmp_path_factory.mktemp("raising") / "fmu_plant"
    shutil.copytree(REPO / "fmu_plant", src, ignore=shutil.ignore_patterns("__pycache__"))
    script = src / "SpaceRobotPlant.py"
    text = script.read_text()
    # after the runtime's __init__ (which offered the slave): wrap the three calls, offer again
    line = "        super().__init__(**kwargs)"
    assert text.count(line) == 1, "SpaceRobotPlant.py changed: update RAISING"
    text = text.replace(line, line + textwrap.indent(textwrap.dedent(RAISING), " " * 8)
                        .replace(" " * 8 + "\n", "\n"))
    script.write_text("from fmu_runtime.pythonfmu_compat import offer_direct_calls\n" + text)
    return build_fmus.build_fmu(src, tmp_path_factory.mktemp("raising_fmu"))


@pytest.mark.parametrize("where, call", [("set_real", "set"), ("get_real", "get"),
                                         ("do_step", "step")])
def test_a_python_exception_in_a_direct_call_is_fatal_as_in_pythonfmu(raising_plant, where,
                                                                     call, monkeypatch):
    plan = [["set", ["tau1"], [1.0]], ["step", 0.0, 1e-3], ["get", ["q1"]],
            ["step", 1e-3, 1e-3], ["get", ["q1"]]]
    monkeypatch.setenv("RAISE_IN", where)
    direct = _transcript(raising_plant, plan, direct=True)
    bridged = _transcript(raising_plant, plan, direct=False)
    assert direct["taken"] == [1] and bridged["taken"] == [0]
    rows = direct["rows"]
    first = next(i for i, row in enumerate(rows) if row[0].startswith(call))
    assert rows[first][1] == 4, rows                                   # fmi2Fatal
    message = rows[first][3][-1]
    assert message[0] == 4 and message[2].startswith("Fatal py exception encountered: [")
    assert f"KeyboardInterrupt('raised in {where}')" in message[2], message
    # every later call is refused with fmi2Fatal; freeing the instance did not crash
    assert all(row[1] == 4 for row in rows[first + 1:]), rows
    # pythonfmu's own path gives the same statuses and the same fatal message
    assert [r[1] for r in rows] == [r[1] for r in bridged["rows"]]
    assert rows[first][3] == bridged["rows"][first][3]


def test_direct_calls_give_bit_identical_cosimulation(built_fmus, monkeypatch):
    """The paper scenario for 2 s through both FMUs, compiled and Python loops, with and
    without the direct calls: every recorded signal is equal bit for bit."""
    from orchestrator.cosim.system import Scenario, build_master

    sc = Scenario(stop_time=2.0)
    runs = {}
    for direct in (True, False):
        monkeypatch.setenv("SPACEROBOT_DIRECT_CALLS", "1" if direct else "0")
        for compiled in (True, False):
            m = build_master(sc, built_fmus["plant"].parent)
            m.compiled_loop = compiled
            r = m.run(sc.stop_time, output_interval=sc.output_interval, bounds=sc.bounds)
            assert r.complete, r.error
            runs[direct, compiled] = r
    reference = runs[False, False]
    assert len(reference.time) == 201
    for key, r in runs.items():
        assert set(r.data) == set(reference.data), key
        for name, values in reference.data.items():
            assert np.array_equal(r.data[name], values), (key, name)


def test_the_shim_takes_only_a_live_offer_of_its_own_instance():
    """pythonfmu_compat.direct_calls (what the shim calls after fmi2Instantiate and
    fmi2Reset): the slave this thread offered last, once; not an older instance's offer,
    not a slave that is gone."""
    import gc

    from fmu_runtime import pythonfmu_compat as compat

    class Slave:
        def __init__(self, name):
            self.instance_name = name
            self.log_queue = []

        def set_real(self, vrs, values):
            pass

        get_real = do_step = set_real

    taken = compat.DIRECT_TAKEN
    a = Slave("a")
    compat.offer_direct_calls(a)
    calls = compat.direct_calls("a")
    assert calls == (a.set_real, a.get_real, a.do_step, a.log_queue)
    assert calls[3] is a.log_queue and compat.DIRECT_TAKEN == taken + 1
    assert compat.direct_calls("a") is None                     # taken once only
    compat.offer_direct_calls(a)
    assert compat.direct_calls("b") is None                     # another instance's offer
    assert compat.direct_calls("a") is None                     # ... and it is gone
    compat.offer_direct_calls(Slave("c"))                       # nothing keeps it alive
    gc.collect()
    assert compat.direct_calls("c") is None
    assert compat.DIRECT_TAKEN == taken + 1
