"""Unknown value references, wrong types and calls in the wrong state (issue 9).

Both real FMUs, in both FMI versions (``project_fmus``: FMU2Slave and FMU3Slave; ``fmi``:
what differs between the two, tests/fmi_versions.py), must answer each with fmi2Error /
fmi3Error and a message, change nothing, and stay usable; every message they log carries
a category declared in modelDescription.xml. The last test (instances freed after
fmi2Fatal) drives pythonfmu's FMI 2.0 callbacks directly.
"""
from __future__ import annotations

import contextlib
import math
import subprocess
import sys
import textwrap

import pytest
from fmpy.fmi1 import FMICallException
from fmu_host import FMI_ERROR, FmuHost

UNKNOWN_VR = 10_000


@contextlib.contextmanager
def instance(fmu, tmp_path):
    """An instantiated FMU2Slave or FMU3Slave, its model description and the (status,
    category, message) it logs."""
    with FmuHost(fmu, tmp_path / "x", "inst", logging_on=True) as host:
        yield host.fmu, host.md, host.records


def fails(call, messages, *words):
    """``call()`` must return fmi2Error / fmi3Error (both 3) and log one error message
    containing ``words``."""
    del messages[:]
    with pytest.raises(FMICallException) as info:
        call()
    assert info.value.status == FMI_ERROR
    errors = [text for status, _, text in messages if status == FMI_ERROR]
    assert len(errors) == 1, messages
    for word in words:
        assert word in errors[0], (word, errors[0])
    return errors[0]


def initialize(slave, fmi):
    fmi.enter_initialization_mode(slave, 0.0)
    slave.exitInitializationMode()


def _vrs(md):
    return {v.name: v.valueReference for v in md.modelVariables}


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_unknown_value_references_give_error(project_fmus, fmi, key, tmp_path):
    with instance(project_fmus[key], tmp_path) as (slave, md, messages):
        initialize(slave, fmi)
        get_real, get_integer = fmi.getter(slave, "Real"), fmi.getter(slave, "Integer")
        set_real, set_boolean = fmi.setter(slave, "Real"), fmi.setter(slave, "Boolean")
        out = next(v for v in md.modelVariables if v.causality == "output")
        before = get_real([out.valueReference])
        fails(lambda: get_real([UNKNOWN_VR]), messages, str(UNKNOWN_VR))
        fails(lambda: set_real([UNKNOWN_VR], [1.0]), messages, str(UNKNOWN_VR))
        fails(lambda: get_integer([UNKNOWN_VR]), messages, str(UNKNOWN_VR))
        fails(lambda: set_boolean([UNKNOWN_VR], [True]), messages, str(UNKNOWN_VR))
        # still usable, nothing changed
        assert get_real([out.valueReference]) == before
        slave.doStep(0.0, 1e-3)


def test_plant_wrong_types_give_error(project_fmus, fmi, tmp_path):
    with instance(project_fmus["plant"], tmp_path) as (slave, md, messages):
        initialize(slave, fmi)
        q1 = _vrs(md)["q1"]
        for call in (lambda: fmi.getter(slave, "Integer")([q1]),
                     lambda: fmi.getter(slave, "Boolean")([q1]),
                     lambda: fmi.getter(slave, "String")([q1]),
                     lambda: fmi.setter(slave, "Integer")([q1], [1]),
                     lambda: fmi.setter(slave, "Boolean")([q1], [True]),
                     lambda: fmi.setter(slave, "String")([q1], ["x"])):
            fails(call, messages, "no", "variables", str(q1))
        slave.doStep(0.0, 1e-3)
        assert math.isfinite(fmi.getter(slave, "Real")([q1])[0])


def test_controller_wrong_types_give_error(project_fmus, fmi, tmp_path):
    with instance(project_fmus["controller"], tmp_path) as (slave, md, messages):
        initialize(slave, fmi)
        vrs = _vrs(md)
        fails(lambda: fmi.getter(slave, "Integer")([vrs["tau1"]]), messages,
              f"not an {fmi.integer}")
        fails(lambda: fmi.getter(slave, "Boolean")([vrs["n_hidden"]]), messages, "not an Boolean")
        fails(lambda: fmi.getter(slave, "Real")([vrs["enable_nn"]]), messages, f"not a {fmi.real}")
        fails(lambda: fmi.getter(slave, "String")([vrs["tau1"]]), messages, "no String")
        slave.doStep(0.0, 1e-3)


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_calls_in_the_wrong_state_give_error(project_fmus, fmi, key, tmp_path):
    prefix = fmi.prefix
    with instance(project_fmus[key], tmp_path) as (slave, md, messages):
        # the status shim's state table (fmu_runtime/fmi_states.py) refuses them, naming the
        # call and the state
        fails(lambda: slave.exitInitializationMode(), messages,
              f"{prefix}ExitInitializationMode is not allowed in Instantiated")
        fails(lambda: slave.doStep(0.0, 1e-3), messages,
              f"{prefix}DoStep is not allowed in Instantiated")
        fmi.enter_initialization_mode(slave, 0.0)
        fails(lambda: slave.enterInitializationMode(), messages,
              f"{prefix}EnterInitializationMode is not allowed in InitializationMode")
        if fmi.version == 2:                    # FMI 3.0 has no fmi3SetupExperiment
            fails(lambda: slave.setupExperiment(startTime=0.0), messages,
                  "fmi2SetupExperiment is not allowed in InitializationMode")
        slave.exitInitializationMode()
        fails(lambda: slave.exitInitializationMode(), messages,
              f"{prefix}ExitInitializationMode is not allowed in {fmi.step_mode}")
        fails(lambda: slave.enterInitializationMode(), messages,
              f"{prefix}EnterInitializationMode is not allowed in {fmi.step_mode}")
        # the instance still steps normally, and fmi2Reset / fmi3Reset starts the sequence again
        slave.doStep(0.0, 1e-3)                 # raises unless fmi2OK / fmi3OK
        slave.reset()
        fails(lambda: slave.doStep(0.0, 1e-3), messages,
              f"{prefix}DoStep is not allowed in Instantiated")
        initialize(slave, fmi)
        slave.doStep(0.0, 1e-3)


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_every_logged_category_is_declared(project_fmus, fmi, key, tmp_path):
    """Provoke every kind of message (ok, errors from the slave, pythonfmu's / pythonfmu3's
    own)."""
    with instance(project_fmus[key], tmp_path) as (slave, md, messages):
        log = messages
        initialize(slave, fmi)
        vrs = _vrs(md)
        first_input = next(v for v in md.modelVariables if v.causality == "input")
        for call in (lambda: fmi.setter(slave, "Real")([first_input.valueReference], [math.nan]),
                     lambda: fmi.getter(slave, "Real")([UNKNOWN_VR]),
                     lambda: slave.doStep(0.0, -1.0),
                     lambda: fmi.getter(slave, "Integer")([vrs[first_input.name]])):
            with contextlib.suppress(FMICallException):
                call()
        seen = {category for _, category, _ in log}
        with contextlib.suppress(FMICallException):
            fmi.set_state(slave, None)            # the status shim's refusal of a NULL state
        seen |= {category for _, category, _ in log}
    declared = {c.name for c in md.logCategories}
    assert "logStatusError" in seen
    assert seen <= declared, seen - declared


AFTER_FATAL = textwrap.dedent('''
    import gc, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE,
                           fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE, free)
    path = sys.argv[1]
    md = read_model_description(path)
    folder = extract(path)
    messages = []
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda e, n, s, c, m: messages.append(m.decode()))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    def make(name):
        s = FMU2Slave(guid=md.guid, unzipDirectory=folder, instanceName=name,
                      modelIdentifier=md.coSimulation.modelIdentifier)
        s.instantiate(callbacks=cb)
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        return s
    def fatal_terminate(self):             # not an Exception: the slave cores catch those
        raise KeyboardInterrupt("raised in terminate")
    for k in range(5):
        s = make(f"f{k}")
        classes = [o for o in gc.get_objects() if isinstance(o, type)
                   and o.__name__ == md.coSimulation.modelIdentifier]
        saved = [c.__dict__.get("terminate") for c in classes]
        for c in classes:                  # pythonfmu calls terminate by name: fmi2Fatal
            c.terminate = fatal_terminate
        for call in (s.terminate, lambda: s.doStep(0.0, 1e-3)):
            try:
                call()
            except FMICallException as exc:
                print("status", exc.status)
        for c, method in zip(classes, saved):
            if method is None:
                del c.terminate
            else:
                c.terminate = method
        s.freeInstance()
        gc.collect()
    print("refused" if any("fmi2DoStep refused" in m and "fatal" in m for m in messages) else "")
    s = make("ok")
    for i in range(3000):
        s.doStep(i * 1e-3, 1e-3)
        if i % 100 == 0:
            gc.collect()
    s.terminate()
    s.freeInstance()
    print("done")
''')


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_process_survives_instances_freed_after_fmi2fatal(built_fmus, key):
    """pythonfmu releases an instance's Python objects when it reports fmi2Fatal and again
    when the instance is freed; with the old shim this crashed the process later (exit
    -11 in the garbage collector). The shim never calls a fatal instance again."""
    proc = subprocess.run([sys.executable, "-c", AFTER_FATAL, str(built_fmus[key])],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-3000:])
    lines = proc.stdout.split()
    assert lines.count("4") == 10 and "refused" in lines and lines[-1] == "done", proc.stdout
