"""The FMI state machine of both FMUs and both FMI versions, as one table (docs/design.md,
section 15).

For every function of the FMI 2.0 Co-Simulation API and of the FMI 3.0 Co-Simulation and
Model Exchange APIs that takes an instance: the states in which it may be called and the
state the instance is in after it succeeded. The build (build/shim.py,
``state_table_header``) turns this table into a C header (``fmi2_states.h`` /
``fmi3_states.h``, generated, never stored) that the status shims
(build/fmi2_status_shim.c, build/fmi3_status_shim.c) check at the entry of every FMI
function, before anything reaches pythonfmu / pythonfmu3 or model code. The tests
(tests/test_fmi_state_table.py) are generated from it too.

Conventions
-----------
* A state is a name (str) of :data:`FMI2_STATES` or :data:`FMI3_STATES`; a set of states
  is a ``frozenset`` of names. An FMI 3.0 rule is given per instance kind: ``"CS"``
  (fmi3InstantiateCoSimulation) or ``"ME"`` (fmi3InstantiateModelExchange).
* A call outside its states returns fmi2Error / fmi3Error with the message
  ``"<call> is not allowed in <state> (allowed in: <states>)"``, changes nothing and leaves
  the instance usable. A call that fails in an allowed state (``Error``, ``Discard``) also
  leaves the state unchanged: only a call that returns OK or Warning moves the instance to
  :attr:`Rule.to`. In particular a failed exit from initialisation (invalid parameters)
  stays in InitializationMode: the host may set other values and exit again, or Reset.
* :data:`RESTORE` as a target: the state recorded with the FMU state that was set
  (fmi2SetFMUstate / fmi3SetFMUState restore the state machine with the model state, as
  the Reference-FMUs' ``setFMUState`` does).
* After an inner fmi2Fatal / fmi3Fatal the instance is "dead" (outside this table): every
  later call but FreeInstance is refused with Fatal (docs/design.md, section 9).

The masks are those of the Modelica Reference-FMUs (``MASK_fmi2...`` in
``src/fmi2Functions.c`` and ``MASK_fmi3...`` in ``src/fmi3Functions.c``), restricted to the
states these FMUs have: no Configuration / Reconfiguration mode (refused in every state), no
Co-Simulation Event Mode (the modelDescription declares no ``hasEventMode``, so
fmi3EnterEventMode, fmi3EnterStepMode and fmi3UpdateDiscreteStates are refused on a
Co-Simulation instance), no asynchronous step (fmi2CancelStep is refused), no Scheduled
Execution, no StepFailed / StepDiscarded states (a failed step leaves the instance where it
was). Departures from the Reference-FMUs' masks, where the FMI specification is narrower:
FMI 3.0 setters are not allowed in Terminated, fmi3EnterEventMode only from
ContinuousTimeMode and fmi3UpdateDiscreteStates only in Event Mode.
"""
from __future__ import annotations

from dataclasses import dataclass

#: The FMI 2.0 Co-Simulation states (StepComplete: the standard's "slaveInitialized").
FMI2_STATES = ("Instantiated", "InitializationMode", "StepComplete", "Terminated")
#: The FMI 3.0 states of a Co-Simulation or Model Exchange instance.
FMI3_STATES = ("Instantiated", "InitializationMode", "EventMode", "ContinuousTimeMode",
               "StepMode", "Terminated")
#: The FMI 3.0 instance kinds: Co-Simulation, Model Exchange.
FMI3_KINDS = ("CS", "ME")
#: The states an instance of each kind can reach (the others are never entered).
REACHABLE = {2: {"CS": FMI2_STATES},
             3: {"CS": ("Instantiated", "InitializationMode", "StepMode", "Terminated"),
                 "ME": ("Instantiated", "InitializationMode", "EventMode",
                        "ContinuousTimeMode", "Terminated")}}
#: Target of fmi2SetFMUstate / fmi3SetFMUState: the state recorded with the FMU state.
RESTORE = "restore"
#: Functions without an instance argument (no state to check).
NO_INSTANCE = {2: ("fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2Instantiate"),
               3: ("fmi3GetVersion", "fmi3InstantiateModelExchange",
                   "fmi3InstantiateCoSimulation", "fmi3InstantiateScheduledExecution")}


@dataclass(frozen=True)
class Rule:
    """Where a call is allowed and where it leads.

    ``allowed``: the states in which it may be called; ``to``: the state after it returned
    OK or Warning (None: unchanged; :data:`RESTORE`: the restored FMU state's).
    """

    allowed: frozenset
    to: str | None = None


def _rule(allowed: str, to: str | None = None) -> Rule:
    return Rule(frozenset(allowed.split()), to)


# --------------------------------------------------------------------------- FMI 2.0
_ANY2 = " ".join(FMI2_STATES)
_SET2 = "Instantiated InitializationMode StepComplete"
_GET2 = "InitializationMode StepComplete Terminated"
_STATUS2 = "StepComplete Terminated"

#: FMI 2.0 Co-Simulation: function -> rule.
FMI2: dict[str, Rule] = {
    "fmi2SetDebugLogging": _rule(_ANY2),
    "fmi2FreeInstance": _rule(_ANY2),
    "fmi2SetupExperiment": _rule("Instantiated"),
    "fmi2EnterInitializationMode": _rule("Instantiated", "InitializationMode"),
    "fmi2ExitInitializationMode": _rule("InitializationMode", "StepComplete"),
    "fmi2Terminate": _rule("StepComplete", "Terminated"),
    "fmi2Reset": _rule(_ANY2, "Instantiated"),
    **{f"fmi2Get{t}": _rule(_GET2) for t in ("Real", "Integer", "Boolean", "String")},
    **{f"fmi2Set{t}": _rule(_SET2) for t in ("Real", "Integer", "Boolean", "String")},
    "fmi2GetFMUstate": _rule(_ANY2),
    "fmi2SetFMUstate": _rule(_ANY2, RESTORE),
    "fmi2FreeFMUstate": _rule(_ANY2),
    "fmi2SerializedFMUstateSize": _rule(_ANY2),
    "fmi2SerializeFMUstate": _rule(_ANY2),
    "fmi2DeSerializeFMUstate": _rule(_ANY2),
    "fmi2GetDirectionalDerivative": _rule(_GET2),
    "fmi2SetRealInputDerivatives": _rule(_SET2),
    "fmi2GetRealOutputDerivatives": _rule(_STATUS2),
    "fmi2DoStep": _rule("StepComplete"),
    "fmi2CancelStep": _rule(""),          # StepInProgress: never (no fmi2Pending)
    **{f"fmi2Get{t}Status": _rule(_STATUS2) for t in ("", "Real", "Integer", "Boolean",
                                                      "String")},
}

# --------------------------------------------------------------------------- FMI 3.0
_ANY3 = " ".join(FMI3_STATES)
_NONE = ""


def _kinds(cs: str, me: str, to_cs: str | None = None, to_me: str | None = None) -> dict:
    return {"CS": _rule(cs, to_cs), "ME": _rule(me, to_me)}


def _both(allowed: str, to: str | None = None) -> dict:
    return _kinds(allowed, allowed, to, to)


_GET3 = _kinds("Instantiated InitializationMode StepMode Terminated",
               "Instantiated InitializationMode EventMode ContinuousTimeMode Terminated")
_SET_FLOAT3 = _kinds("Instantiated InitializationMode StepMode",
                     "Instantiated InitializationMode EventMode ContinuousTimeMode")
_SET3 = _kinds("Instantiated InitializationMode StepMode",
               "Instantiated InitializationMode EventMode")
_ME_STATES = _kinds(_NONE, "InitializationMode EventMode ContinuousTimeMode Terminated")
_INTEGER_TYPES = ("Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")

#: FMI 3.0: function -> instance kind ("CS" | "ME") -> rule.
FMI3: dict[str, dict[str, Rule]] = {
    "fmi3SetDebugLogging": _both(_ANY3),
    "fmi3FreeInstance": _both(_ANY3),
    "fmi3EnterInitializationMode": _both("Instantiated", "InitializationMode"),
    "fmi3ExitInitializationMode": _kinds("InitializationMode", "InitializationMode",
                                         "StepMode", "EventMode"),
    "fmi3EnterEventMode": _kinds(_NONE, "ContinuousTimeMode", None, "EventMode"),
    "fmi3Terminate": _kinds("StepMode", "EventMode ContinuousTimeMode",
                            "Terminated", "Terminated"),
    "fmi3Reset": _both(_ANY3, "Instantiated"),
    **{f"fmi3Get{t}": _GET3 for t in ("Float32", "Float64", *_INTEGER_TYPES, "Boolean",
                                       "String", "Binary")},
    **{f"fmi3Set{t}": _SET_FLOAT3 for t in ("Float32", "Float64")},
    **{f"fmi3Set{t}": _SET3 for t in (*_INTEGER_TYPES, "Boolean", "String", "Binary")},
    # clocks and their intervals/shifts (pythonfmu3 does not implement them: fmi3Error)
    **{f"fmi3{f}": _both(_ANY3) for f in (
        "GetClock", "SetClock", "GetIntervalDecimal", "GetIntervalFraction",
        "GetShiftDecimal", "GetShiftFraction", "SetIntervalDecimal", "SetIntervalFraction",
        "SetShiftDecimal", "SetShiftFraction", "EvaluateDiscreteStates",
        "GetNumberOfVariableDependencies", "GetVariableDependencies")},
    "fmi3GetFMUState": _both(_ANY3),
    "fmi3SetFMUState": _both(_ANY3, RESTORE),
    "fmi3FreeFMUState": _both(_ANY3),
    "fmi3SerializedFMUStateSize": _both(_ANY3),
    "fmi3SerializeFMUState": _both(_ANY3),
    "fmi3DeserializeFMUState": _both(_ANY3),
    "fmi3GetDirectionalDerivative": _kinds(
        "InitializationMode StepMode Terminated",
        "InitializationMode EventMode ContinuousTimeMode Terminated"),
    "fmi3GetAdjointDerivative": _kinds(
        "InitializationMode StepMode Terminated",
        "InitializationMode EventMode ContinuousTimeMode Terminated"),
    "fmi3EnterConfigurationMode": _both(_NONE),    # not supported
    "fmi3ExitConfigurationMode": _both(_NONE),
    # Model Exchange
    "fmi3UpdateDiscreteStates": _kinds(_NONE, "EventMode"),
    "fmi3EnterContinuousTimeMode": _kinds(_NONE, "EventMode", None, "ContinuousTimeMode"),
    "fmi3CompletedIntegratorStep": _kinds(_NONE, "ContinuousTimeMode"),
    "fmi3SetTime": _kinds(_NONE, "EventMode ContinuousTimeMode"),
    "fmi3SetContinuousStates": _kinds(_NONE, "ContinuousTimeMode"),
    "fmi3GetContinuousStateDerivatives": _ME_STATES,
    "fmi3GetEventIndicators": _ME_STATES,
    "fmi3GetContinuousStates": _ME_STATES,
    "fmi3GetNominalsOfContinuousStates": _ME_STATES,
    "fmi3GetNumberOfContinuousStates": _both(_ANY3),
    "fmi3GetNumberOfEventIndicators": _both(_ANY3),
    # Co-Simulation
    "fmi3EnterStepMode": _both(_NONE),     # only after Event Mode, which CS does not have
    "fmi3GetOutputDerivatives": _kinds("StepMode Terminated", _NONE),
    "fmi3DoStep": _kinds("StepMode", _NONE),
    "fmi3ActivateModelPartition": _both(_NONE),   # Scheduled Execution
}


def table(version: int) -> dict[str, dict[str, Rule]]:
    """The table of FMI ``version`` (2 or 3) as function -> kind -> rule (FMI 2.0: "CS" only)."""
    if version == 2:
        return {name: {"CS": rule} for name, rule in FMI2.items()}
    if version == 3:
        return FMI3
    raise ValueError(f"FMI version must be 2 or 3, got {version!r}")


def states(version: int) -> tuple[str, ...]:
    """The states of FMI ``version`` (2 or 3), in the order of their bits in the C header."""
    return FMI2_STATES if version == 2 else FMI3_STATES


#: The instance kinds as messages name them.
KIND_NAMES = {"CS": "Co-Simulation", "ME": "Model Exchange"}


def allowed_text(version: int, function: str, kind: str) -> str:
    """Where ``function`` is allowed, as its refusal on an instance of ``kind`` names it:
    the states (``"StepMode"``); for a function of the other kind only, its states and that
    kind (``"StepMode, of a Co-Simulation instance"``); else ``"none"``."""
    kinds = table(version)[function]
    names = [s for s in states(version) if s in kinds[kind].allowed]
    if names:
        return ", ".join(names)
    for other, rule in kinds.items():
        names = [s for s in states(version) if s in rule.allowed]
        if other != kind and names:
            return f"{', '.join(names)}, of a {KIND_NAMES[other]} instance"
    return "none"


def _check() -> None:
    for version in (2, 3):
        known = set(states(version)) | {RESTORE, None}
        for name, kinds in table(version).items():
            for kind, rule in kinds.items():
                unknown = (rule.allowed | {rule.to}) - known
                assert not unknown, (name, kind, unknown)


_check()
