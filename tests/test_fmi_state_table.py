"""The FMI state machine of the status shims, tested from its one table
(fmu_runtime/fmi_states.py; docs/design.md, section 15).

Generated from the table: every function x every state an instance can reach x both FMUs x
FMI 2.0 and 3.0 (and, for FMI 3.0, Co-Simulation and Model Exchange instances of the plant).
Each function is called through ctypes with valid dummy arguments (their types read from
fmpy's fmi2FunctionTypes.h / fmi3FunctionTypes.h) on an instance driven into the state:

* refused by the table: fmi2Error / fmi3Error with the message
  "<function> is not allowed in <state> (allowed in: <states>)", and the instance is still
  usable (a correct call succeeds) and still in that state (the next refusal names it);
* allowed: not refused by the state check, and never Fatal;
* allowed with a transition (enter/exit initialisation, terminate, reset, the Model
  Exchange modes): on a fresh instance, OK, and the instance is then in the target state.

One instance per (FMU, version, kind, state) for the calls that keep the state. Then the
holes of issue 23 one by one, and the output arguments preset to wrong values.
"""
from __future__ import annotations

import ctypes
import math
import re
import sys
from ctypes import POINTER, byref, c_bool, c_double, c_int, c_size_t, c_uint, c_void_p
from pathlib import Path

import pytest
from fmpy.fmi1 import FMICallException
from fmu_host import FmuHost

from fmu_runtime import fmi_states

pytestmark = pytest.mark.xdist_group("fmi_states")

HEADERS = Path(sys.modules["fmpy"].__file__).parent / "c-code"
_TYPEDEF = re.compile(r"typedef\s+(?:fmi[23]Status|void)\s+(fmi[23]\w+)TYPE\s*\((.*?)\)\s*;", re.S)

#: ctypes of the FMI scalar types (both versions).
CTYPES = {
    "fmi2Component": c_void_p, "fmi2Real": c_double, "fmi2Integer": c_int,
    "fmi2Boolean": c_int, "fmi2String": ctypes.c_char_p, "fmi2Byte": ctypes.c_char,
    "fmi2ValueReference": c_uint, "fmi2FMUstate": c_void_p, "fmi2StatusKind": c_int,
    "fmi2Status": c_int, "size_t": c_size_t,
    "fmi3Instance": c_void_p, "fmi3Float64": c_double, "fmi3Float32": ctypes.c_float,
    "fmi3Int8": ctypes.c_int8, "fmi3UInt8": ctypes.c_uint8, "fmi3Int16": ctypes.c_int16,
    "fmi3UInt16": ctypes.c_uint16, "fmi3Int32": ctypes.c_int32, "fmi3UInt32": ctypes.c_uint32,
    "fmi3Int64": ctypes.c_int64, "fmi3UInt64": ctypes.c_uint64, "fmi3Boolean": c_bool,
    "fmi3String": ctypes.c_char_p, "fmi3Byte": ctypes.c_uint8,
    "fmi3Binary": POINTER(ctypes.c_uint8), "fmi3Clock": c_bool,
    "fmi3ValueReference": ctypes.c_uint32, "fmi3FMUState": c_void_p,
    "fmi3IntervalQualifier": c_int, "fmi3DependencyKind": c_int, "fmi3Status": c_int,
}
#: A value an output argument is preset to before a call: never what the FMU answers.
WRONG = {c_bool: True, c_int: 0x5A5A, c_double: -12345.5, c_size_t: 0x5A5A,
         ctypes.c_char_p: b"wrong", c_void_p: None}


def _signatures(version: int) -> dict[str, list[tuple[str, str, bool]]]:
    """FMI function -> its parameters (C type, name, is an array) from fmpy's header."""
    text = (HEADERS / f"fmi{version}FunctionTypes.h").read_text()
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    out = {}
    for name, params in _TYPEDEF.findall(text):
        parsed = []
        for param in (" ".join(p.split()) for p in params.split(",")):
            ctype, arg, array = re.fullmatch(r"(?:const )?(.*?)\s*(\w+)\s*(\[\])?", param).groups()
            if not ctype:                       # "fmi2Byte[]" (a parameter without name)
                ctype, arg = arg, "serializedState"
            parsed.append((ctype.replace(" ", ""), arg, bool(array)))
        out[name] = parsed
    return out


SIGNATURES = {2: _signatures(2), 3: _signatures(3)}


def test_the_table_covers_every_function_of_the_official_headers():
    """Every FMI 3.0 function with an instance, and every FMI 2.0 function the shim exports
    (the Co-Simulation API), has an entry for every kind; no entry names an unknown one."""
    fmi3 = set(SIGNATURES[3]) - set(fmi_states.NO_INSTANCE[3])
    assert set(fmi_states.FMI3) == fmi3
    assert all(set(kinds) == set(fmi_states.FMI3_KINDS) for kinds in fmi_states.FMI3.values())
    me_only2 = {"fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
                "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates",
                "fmi2GetDerivatives", "fmi2GetEventIndicators", "fmi2GetContinuousStates",
                "fmi2GetNominalsOfContinuousStates"}
    assert set(fmi_states.FMI2) == set(SIGNATURES[2]) - set(fmi_states.NO_INSTANCE[2]) - me_only2


# --------------------------------------------------------------------------- hosts
CASES = [(key, 2, "CS") for key in ("plant", "controller")] + \
        [(key, 3, "CS") for key in ("plant", "controller")] + [("plant", 3, "ME")]


def _case_id(case):
    key, version, kind = case
    return f"{key}-fmi{version}-{kind}"


@pytest.fixture(scope="module")
def fmus(built_fmus, fmi3_fmus, tmp_path_factory):
    """(key, version) -> the FMU extracted once (FmuHost reuses the folder)."""
    out = {}
    for version, paths in ((2, built_fmus), (3, fmi3_fmus)):
        for key, path in paths.items():
            folder = tmp_path_factory.mktemp(f"{key}{version}")
            FmuHost(path, folder, instantiate=False)      # extracts
            out[key, version] = folder
    return out


class Probe:
    """One instance driven into a state, with raw (ctypes) calls of any FMI function."""

    def __init__(self, fmus, key, version, kind, state, name="probe"):
        self.host = FmuHost(fmus[key, version], name=name, model_exchange=kind == "ME")
        self.key, self.version, self.kind = key, version, kind
        self.time = 0.0
        self.n_states = self.n_indicators = 0
        if kind == "ME":
            self.n_states = len(self.host.md.derivatives)
            self.n_indicators = self.host.md.numberOfEventIndicators or 0
        self.go(state)

    def go(self, state):
        """Drive the fresh instance into ``state`` with correct calls."""
        fmu = self.host.fmu
        order = fmi_states.REACHABLE[self.version][self.kind]
        path = {"Instantiated": 0, "InitializationMode": 1, "StepComplete": 2, "StepMode": 2,
                "EventMode": 2, "ContinuousTimeMode": 3, "Terminated": 9}[state]
        assert state in order
        if path >= 1:
            if self.version == 2:
                fmu.setupExperiment(startTime=0.0)
                fmu.enterInitializationMode()
            else:
                fmu.enterInitializationMode(startTime=0.0)
        if path >= 2:
            fmu.exitInitializationMode()
        if path == 3:
            fmu.enterContinuousTimeMode()
        if path == 9:
            fmu.terminate()
        self.state = state

    def raw(self, function, overrides=None):
        """Call ``function`` with dummy arguments: (status, new messages, output args).

        Through a ctypes handle of our own on the FMU's library (fmpy's function objects
        keep their argument types), with the argument types of the official header."""
        params = SIGNATURES[self.version][function]
        if not hasattr(self, "lib"):
            self.lib = ctypes.CDLL(self.host.fmu.dll._name)
        fn = getattr(self.lib, function)
        args, types, outputs = [], [], {}
        for ctype, name, array in params:
            base = CTYPES[ctype.rstrip("*")]
            pointer = array or ctype.endswith("*")
            types.append(POINTER(base) if pointer else base)
            if overrides and name in overrides:
                value = overrides[name]
            elif ctype in ("fmi2Component", "fmi3Instance"):
                value = self.host.fmu.component
            elif array:
                value = (base * 64)(*([b""] * 64)) if base is ctypes.c_char_p else (base * 64)()
            elif pointer:
                value = (base * 1)(WRONG.get(base, 0))
                outputs[name] = value
            elif ctype == "size_t":
                value = {"nContinuousStates": self.n_states, "nEventIndicators": self.n_indicators,
                         "nCategories": 0, "size": 64, "nDependencies": 0}.get(name, 1)
            elif name == "communicationStepSize":
                value = 1e-3
            elif name == "currentCommunicationPoint":
                value = self.time
            elif name == "s" and function == "fmi2GetRealStatus":
                value = 2                                   # fmi2LastSuccessfulTime
            elif name == "s" and function == "fmi2GetBooleanStatus":
                value = 3                                   # fmi2Terminated
            else:
                value = None if base in (c_void_p, ctypes.c_char_p) else base().value
            args.append(value)
        fn.argtypes, fn.restype = types, c_int
        n = len(self.host.messages)
        status = fn(*args)
        return status, [m for _, m in self.host.messages[n:]], outputs

    def probe_call(self):
        """A correct call allowed in every reachable state but fmi2's Instantiated: its status."""
        host = self.host
        first_output = next(v.valueReference for v in host.md.modelVariables
                            if v.causality == "output")
        first_input = next(v.valueReference for v in host.md.modelVariables
                           if v.causality == "input")
        try:
            if self.version == 2 and self.state == "Instantiated":
                host.fmu.setReal([first_input], [0.0])
            elif self.version == 2:
                host.fmu.getReal([first_output])
            else:
                host.fmu.getFloat64([first_output])
        except FMICallException as exc:
            return exc.status
        return 0

    def close(self):
        self.host.close(terminate=False)


def refusal(function, state, version, kind):
    return (f"{function} is not allowed in {state} (allowed in: "
            f"{fmi_states.allowed_text(version, function, kind)})")


def _keeps_state(rule):
    return rule.to is None or rule.to == fmi_states.RESTORE


def _state_cases():
    for case in CASES:
        key, version, kind = case
        for state in fmi_states.REACHABLE[version][kind]:
            yield pytest.param(case, state, id=f"{_case_id(case)}-{state}")


@pytest.mark.parametrize("case, state", list(_state_cases()))
def test_every_function_in_every_state(fmus, case, state):
    """Refused where the table says so (Error, the message, the instance usable and still in
    the state); allowed elsewhere (no refusal, never Fatal). One instance for all calls that
    keep the state; the calls that move it are tested on fresh instances (below)."""
    key, version, kind = case
    probe = Probe(fmus, key, version, kind, state)
    problems = []
    try:
        for function, kinds in fmi_states.table(version).items():
            rule = kinds[kind]
            allowed = state in rule.allowed
            if function.endswith("FreeInstance") or (allowed and not _keeps_state(rule)):
                continue
            status, messages, _ = probe.raw(function)
            refused = [m for m in messages if " is not allowed in " in m]
            if allowed:
                if refused or status == 4:
                    problems.append((function, "allowed, but", status, messages))
                continue
            expected = refusal(function, state, version, kind)
            if status != 3 or messages != [expected]:
                problems.append((function, "refused, but", status, messages, expected))
            if probe.probe_call() != 0:
                problems.append((function, "the instance is not usable after the refusal"))
        # still in the state: a call refused here names it
        status, messages, _ = probe.raw(f"fmi{version}EnterInitializationMode"
                                        if state != "Instantiated" else
                                        f"fmi{version}Terminate")
        assert status == 3 and state in messages[0], messages
    finally:
        probe.close()
    assert not problems, "\n".join(map(str, problems))


def _transition_cases():
    for case in CASES:
        key, version, kind = case
        for function, kinds in fmi_states.table(version).items():
            rule = kinds[kind]
            if _keeps_state(rule):
                continue
            for state in fmi_states.REACHABLE[version][kind]:
                if state in rule.allowed:
                    yield pytest.param(case, function, state,
                                       id=f"{_case_id(case)}-{function}-{state}")


def _witness(version, kind, state):
    """A function refused in ``state`` that keeps the state (its refusal names the state)."""
    return next(f for f, kinds in fmi_states.table(version).items()
                if state not in kinds[kind].allowed and _keeps_state(kinds[kind])
                and not f.endswith("FreeInstance"))


@pytest.mark.parametrize("case, function, state", list(_transition_cases()))
def test_an_allowed_transition_moves_to_the_state_of_the_table(fmus, case, function, state):
    key, version, kind = case
    target = fmi_states.table(version)[function][kind].to
    probe = Probe(fmus, key, version, kind, state)
    try:
        status, messages, _ = probe.raw(function)
        assert status == 0, (status, messages)
        probe.state = target
        witness = _witness(version, kind, target)
        status, messages, _ = probe.raw(witness)
        assert status == 3 and messages == [refusal(witness, target, version, kind)], messages
        assert probe.probe_call() == 0
    finally:
        probe.close()


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_free_instance_in_every_state(fmus, case):
    key, version, kind = case
    for state in fmi_states.REACHABLE[version][kind]:
        probe = Probe(fmus, key, version, kind, state)
        probe.host.fmu.freeInstance()                   # no crash, no message
        probe.host._instantiated = False
        assert not probe.host.errors()


# --------------------------------------------------------------------------- the holes
def test_set_continuous_states_on_a_co_simulation_instance_is_refused(fmus):
    probe = Probe(fmus, "plant", 3, "CS", "StepMode")
    try:
        x = (c_double * 13)(*([5.0] * 13))
        status, messages, _ = probe.raw("fmi3SetContinuousStates",
                                        {"continuousStates": x, "nContinuousStates": 13})
        assert status == 3 and messages == [
            "fmi3SetContinuousStates is not allowed in StepMode (allowed in: "
            "ContinuousTimeMode, of a Model Exchange instance)"]
        assert probe.host.value("q1") == 0.2                     # the state is untouched
        probe.host.step(0.0, 1e-3)                               # and usable
    finally:
        probe.close()


def test_model_exchange_calls_outside_their_modes_are_refused(fmus):
    probe = Probe(fmus, "plant", 3, "ME", "Instantiated")
    try:
        for function in ("fmi3EnterContinuousTimeMode", "fmi3CompletedIntegratorStep",
                         "fmi3GetContinuousStateDerivatives"):
            status, messages, _ = probe.raw(function)
            assert status == 3 and messages == [refusal(function, "Instantiated", 3, "ME")]
        probe.host.fmu.enterInitializationMode(startTime=0.0)
        probe.host.fmu.exitInitializationMode()
        probe.state = "EventMode"
        for function, expected in (("fmi3DoStep", "StepMode, of a Co-Simulation instance"),
                                   ("fmi3EnterStepMode", "none")):
            status, messages, _ = probe.raw(function)
            assert status == 3 and messages == [
                f"{function} is not allowed in EventMode (allowed in: {expected})"]
        probe.host.fmu.enterContinuousTimeMode()
        status, messages, _ = probe.raw("fmi3DoStep")
        assert messages == ["fmi3DoStep is not allowed in ContinuousTimeMode (allowed in: "
                            "StepMode, of a Co-Simulation instance)"]
    finally:
        probe.close()


def test_the_co_simulation_only_controller_gives_no_model_exchange_instance(fmus):
    host = FmuHost(fmus["controller", 3], instantiate=False)
    fn = host.fmu.dll.fmi3InstantiateModelExchange
    fn.restype = c_void_p
    messages = []
    logger = ctypes.CFUNCTYPE(None, c_void_p, c_int, ctypes.c_char_p, ctypes.c_char_p)(
        lambda env, status, category, message: messages.append((status, message.decode())))
    resources = (Path(host.dir) / "resources").as_posix().encode() + b"/"
    instance = fn(b"me", host.md.guid.encode(), resources, False, False, None, logger)
    assert instance is None
    assert messages == [(3, "me: fmi3InstantiateModelExchange: this FMU supports "
                            "Co-Simulation only (its modelDescription.xml has no "
                            "<ModelExchange>)")]


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_null_freed_and_foreign_fmu_states_give_error_not_fatal(fmus, case):
    key, version, kind = case
    ready = "EventMode" if kind == "ME" else "StepComplete" if version == 2 else "StepMode"
    a = Probe(fmus, key, version, kind, ready, name="a")
    b = Probe(fmus, key, version, kind, ready, name="b")
    state = "FMUstate" if version == 2 else "FMUState"
    set_state, get_state = f"fmi{version}Set{state}", getattr(a.host.fmu, f"get{state}")
    try:
        theirs = getattr(b.host.fmu, f"get{state}")()
        mine = get_state()
        getattr(a.host.fmu, f"free{state}")(get_state())       # a freed one: its pointer...
        for pointer, why in ((None, "is NULL"), (theirs, "is not an FMU state of this instance")):
            status, messages, _ = a.raw(set_state, {state: pointer})
            assert status == 3 and len(messages) == 1 and why in messages[0], messages
            assert a.probe_call() == 0
        getattr(a.host.fmu, f"set{state}")(mine)               # still restores its own
        for name in (f"fmi{version}SerializedFMUstateSize" if version == 2 else
                     "fmi3SerializedFMUStateSize",):
            status, messages, _ = a.raw(name, {state: theirs})
            assert status == 3 and "not an FMU state of this instance" in messages[0]
        if kind != "ME":
            a.host.step(0.0, 1e-3)
    finally:
        a.close()
        b.close()


def test_a_serialized_state_restores_the_state_machine(fmus):
    """The frame records the state machine's state (byte 15): a state taken in StepMode and
    set into a fresh instance makes it steppable; one taken in Instantiated takes it back."""
    for version in (2, 3):
        state = "FMUstate" if version == 2 else "FMUState"
        ready = "StepComplete" if version == 2 else "StepMode"
        a = Probe(fmus, "plant", version, "CS", ready, name="a")
        b = Probe(fmus, "plant", version, "CS", "Instantiated", name="b")
        try:
            blob = getattr(a.host.fmu, f"serialize{state}")(getattr(a.host.fmu, f"get{state}")())
            early = getattr(b.host.fmu, f"serialize{state}")(getattr(b.host.fmu, f"get{state}")())
            deserialize = "deSerializeFMUstate" if version == 2 else "deserializeFMUState"
            set_state = getattr(b.host.fmu, f"set{state}")
            set_state(getattr(b.host.fmu, deserialize)(blob))
            b.host.step(0.0, 1e-3)                          # now in the stepping state
            set_state(getattr(b.host.fmu, deserialize)(early))
            assert refusal(f"fmi{version}DoStep", "Instantiated", version, "CS") in \
                b.host.error(b.host.step, 0.0, 1e-3)
        finally:
            a.close()
            b.close()


@pytest.mark.parametrize("version", [2, 3])
def test_a_failed_exit_from_initialisation_stays_in_initialization_mode(fmus, version):
    probe = Probe(fmus, "plant", version, "CS", "InitializationMode")
    try:
        probe.host.set(m0=-1.0)
        assert "m0" in probe.host.error(probe.host.fmu.exitInitializationMode)
        assert refusal(f"fmi{version}DoStep", "InitializationMode", version, "CS") in \
            probe.host.error(probe.host.step, 0.0, 1e-3)
        probe.host.fmu.reset()                               # Reset starts again
        probe.host.init()
        probe.host.step(0.0, 1e-3)
    finally:
        probe.close()


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("key, name, bad", [("plant", "m0", -1.0), ("controller", "K1", -1.0)])
def test_a_failed_exit_from_initialisation_may_be_exited_again_once_fixed(fmus, version, key,
                                                                        name, bad):
    """The shim keeps the failed instance in InitializationMode and so does the runtime
    core: the host sets the parameter right and exits again, without a Reset."""
    probe = Probe(fmus, key, version, "CS", "InitializationMode")
    try:
        start = {v.name: v.start for v in probe.host.md.modelVariables}[name]
        probe.host.set(**{name: bad})
        assert name in probe.host.error(probe.host.fmu.exitInitializationMode)
        assert name in probe.host.error(probe.host.fmu.exitInitializationMode)   # still bad
        probe.host.set(**{name: float(start)})
        probe.host.fmu.exitInitializationMode()               # raises on an Error
        probe.host.step(0.0, 1e-3)
        assert refusal(f"fmi{version}ExitInitializationMode",
                       "StepComplete" if version == 2 else "StepMode", version, "CS") in \
            probe.host.error(probe.host.fmu.exitInitializationMode)
    finally:
        probe.close()


# --------------------------------------------------------------------------- output arguments
def _outputs_written(outputs):
    return {name: value[0] for name, value in outputs.items()}


def test_update_discrete_states_writes_every_output(fmus):
    """Preset to true (what the Reference-FMUs' fmusim does), every flag comes back false:
    an importer's event iteration ends after one call."""
    probe = Probe(fmus, "plant", 3, "ME", "EventMode")
    try:
        status, messages, outputs = probe.raw("fmi3UpdateDiscreteStates")
        assert status == 0, messages
        assert _outputs_written(outputs) == {
            "discreteStatesNeedUpdate": False, "terminateSimulation": False,
            "nominalsOfContinuousStatesChanged": False, "valuesOfContinuousStatesChanged": False,
            "nextEventTimeDefined": False, "nextEventTime": 0.0}
        iterations, need = 0, c_bool(True)                   # fmusim's loop at initialisation
        flags = [c_bool(True) for _ in range(4)]
        while need.value and iterations < 5:
            iterations += 1
            probe.lib.fmi3UpdateDiscreteStates(
                probe.host.fmu.component, byref(need), *map(byref, flags[:3]),
                byref(flags[3]), byref(c_double(-1.0)))
        assert iterations == 1
        # refused (wrong mode): the outputs are written all the same
        probe.host.fmu.enterContinuousTimeMode()
        status, _, outputs = probe.raw("fmi3UpdateDiscreteStates")
        assert status == 3 and not any(_outputs_written(outputs).values())
    finally:
        probe.close()


def test_completed_integrator_step_and_do_step_write_every_output(fmus):
    probe = Probe(fmus, "plant", 3, "ME", "ContinuousTimeMode")
    try:
        status, messages, outputs = probe.raw("fmi3CompletedIntegratorStep")
        assert status == 0 and _outputs_written(outputs) == {
            "enterEventMode": False, "terminateSimulation": False}, messages
    finally:
        probe.close()
    for state, expected in (("StepMode", 0), ("Instantiated", 3)):
        probe = Probe(fmus, "plant", 3, "CS", state)
        try:
            status, _, outputs = probe.raw("fmi3DoStep", {"currentCommunicationPoint": 0.0})
            written = _outputs_written(outputs)
            assert status == expected
            assert written == {"eventHandlingNeeded": False, "terminateSimulation": False,
                               "earlyReturn": False,
                               "lastSuccessfulTime": 1e-3 if expected == 0 else 0.0}
        finally:
            probe.close()


def test_event_indicators_and_counts_are_written(fmus):
    probe = Probe(fmus, "plant", 3, "ME", "EventMode")
    try:
        for function, expected in (("fmi3GetNumberOfContinuousStates", probe.n_states),
                                   ("fmi3GetNumberOfEventIndicators", probe.n_indicators)):
            status, _, outputs = probe.raw(function)
            assert status == 0 and list(_outputs_written(outputs).values()) == [expected]
        indicators = (c_double * 1)(-1.0)
        status, messages, _ = probe.raw("fmi3GetEventIndicators",
                                        {"eventIndicators": indicators})
        assert status == 0, messages
    finally:
        probe.close()


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_fmi2_status_inquiries_write_their_value_on_every_path(fmus, key):
    probe = Probe(fmus, key, 2, "CS", "Instantiated")
    try:
        for function in ("fmi2GetRealStatus", "fmi2GetBooleanStatus", "fmi2GetStatus",
                         "fmi2GetIntegerStatus"):
            status, _, outputs = probe.raw(function)           # refused: Instantiated
            (value,) = _outputs_written(outputs).values()
            assert status == 3 and value in (0, 0.0, False), (function, value)
        probe.host.init()
        probe.state = "StepComplete"
        probe.host.step(0.0, 1e-3)
        status, _, outputs = probe.raw("fmi2GetRealStatus")    # fmi2LastSuccessfulTime
        assert status == 0 and _outputs_written(outputs) == {"value": 1e-3}
        status, _, outputs = probe.raw("fmi2GetBooleanStatus")  # fmi2Terminated
        assert status == 0 and _outputs_written(outputs) == {"value": 0}
        status, _, outputs = probe.raw("fmi2SerializedFMUstateSize")   # NULL state: refused
        assert status == 3 and _outputs_written(outputs) == {"size": 0}
        assert not math.isnan(probe.host.value(probe.host.md.modelVariables[0].name))
    finally:
        probe.close()


@pytest.mark.parametrize("function", ["fmi2GetInteger", "fmi2SetBoolean", "fmi2GetString"])
def test_generated_fmi2_forwarders_refuse_a_null_array(fmus, function):
    """The FMI 2.0 plain forwarders (generated from fmi2FunctionTypes.h like the FMI 3.0
    ones) check their arrays before pythonfmu reads through them."""
    probe = Probe(fmus, "controller", 2, "CS", "StepComplete")
    try:
        status, messages, _ = probe.raw(function, {"vr": None})
        assert status == 3 and messages == [
            f"fmi2_status_shim: {function} refused: vr is NULL (nvr = 1)"]
        assert probe.probe_call() == 0
    finally:
        probe.close()
