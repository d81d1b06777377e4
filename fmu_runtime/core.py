"""The model-independent core of every FMU slave: life cycle, step checks, FMU state.

docs/design.md, section 11 ("One runtime"). A model's core (``fmu_plant.slave_core.PlantCore``,
``fmu_controller.slave_core.ControllerCore``) subclasses :class:`ModelCore` and fills in small
hooks; the FMI 2.0 and 3.0 adapters (:mod:`fmu_runtime.fmi2`, :mod:`fmu_runtime.fmi3`) map the
FMI calls onto the methods below. What lives here, once:

* the life-cycle phases (``instantiated`` -> ``initialization`` -> ``step`` | ``failed``,
  ``terminated``) and what each call requires of them (the status shims check the FMI state
  table first, :mod:`fmu_runtime.fmi_states`; these guards are what a build without the shim
  still has);
* the checks of every doStep: the step size is finite and > 0, the communication point
  continues the previous one within ``time_rtol`` (docs/design.md, section 5);
* the FMU state: a dict ``{"format", "phase", "time", **model snapshot}``; restoring validates
  the common part and then the model's part, and rolls the instance back if anything fails
  (a refused state never changes the instance);
* the exact serialisation of such a dict (:func:`state_to_bytes`, :func:`state_from_bytes`):
  JSON with float repr (floats round-trip exactly) and numpy arrays as base64 little-endian
  IEEE-754 bytes with their shape. The status shims frame the bytes (magic, size, CRC).

Errors never raise: a method reports through the ``error`` callable given to the constructor
(the adapter logs it with status error; the shim answers fmi2Error / fmi3Error) and returns
normally. Every message starts with the model name.

Hooks of a model core (all optional but ``_initialise`` and ``_advance``):

``_initialise() -> bool``
    exitInitializationMode: validate the parameters and build the model; report and return
    False if they are invalid (the phase becomes ``failed``: only reset helps).
``_advance(t, h) -> bool``
    doStep over [t, t+h] once the common checks passed; report and return False to refuse
    the step (the state must then be unchanged).
``_on_time_set()``
    called after the start time changed (output caches depend on it).
``_snapshot() -> dict`` / ``_state_problem(state) -> str | None`` / ``_restore(state)``
    the model's part of an FMU state, why a state's model part is not valid, and restoring a
    validated one (may raise: the instance is rolled back and the call refused).
"""
from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass

from fmu_runtime import experiment

INSTANTIATED, INITIALIZATION, STEP, FAILED, TERMINATED = (
    "instantiated", "initialization", "step", "failed", "terminated")
PHASES = (INSTANTIATED, INITIALIZATION, STEP, FAILED, TERMINATED)


@dataclass(frozen=True)
class Words:
    """The FMI words of one version that the cores' messages use."""

    real: str              # "Real" | "Float64"
    integer: str           # "Integer" | "Int32"
    reset: str             # "fmi2Reset" | "fmi3Reset"
    set_state: str         # "setFMUstate" | "setFMUState"
    other_types: tuple     # the FMI types besides real, integer and Boolean (and String)


#: The default experiment of every model's FMU as pythonfmu's ``DefaultExperiment`` takes it
#: (the one definition is fmu_runtime/experiment.py: modelDescription.xml, the CLI's defaults).
DEFAULT_EXPERIMENT = {"start_time": experiment.START_TIME, "stop_time": experiment.STOP_TIME,
                      "step_size": experiment.STEP_SIZE}

FMI2_WORDS = Words(real="Real", integer="Integer", reset="fmi2Reset", set_state="setFMUstate",
                   other_types=())
FMI3_WORDS = Words(real="Float64", integer="Int32", reset="fmi3Reset", set_state="setFMUState",
                   other_types=("Int64", "UInt64"))


class ModelCore:
    """Life cycle, step checks and FMU state of one instance; ``error(msg)`` reports a failure.

    Class attributes a model core sets: ``model_name`` (str), ``state_format`` (str, the tag of
    its FMU states), ``time_rtol`` (float, the communication-point tolerance).
    """

    model_name = "model"
    state_format = "model-state-1"
    time_rtol = 1e-9

    def __init__(self, error, words):
        self._report = error
        self.words = words
        self._phase = INSTANTIATED
        self._time = 0.0

    # ------------------------------------------------------------------ basics
    def _error(self, msg):
        self._report(f"{self.model_name}: {msg}")

    @property
    def time(self) -> float:
        """The model's time: the next communication point (CS) or the last set time (ME) [s]."""
        return self._time

    @property
    def phase(self) -> str:
        return self._phase

    @property
    def initialized(self) -> bool:
        """True between a successful exitInitializationMode and terminate."""
        return self._phase == STEP

    @property
    def terminated(self) -> bool:
        return self._phase == TERMINATED

    def refused_after_terminate(self, call) -> bool:
        """True (and reported) if the instance is terminated: ``call`` is refused."""
        if self._phase == TERMINATED:
            self._error(f"{call} refused: the instance is terminated (only reset or free it)")
            return True
        return False

    def _allowed(self, call, phase) -> bool:
        """True if ``call`` may run now: not terminated and in ``phase``; else reported."""
        if self.refused_after_terminate(call):
            return False
        if self._phase != phase:
            self._error(f"{call} is not allowed in the {self._phase} phase (only in the {phase} "
                        f"phase; {self.words.reset} starts again); call ignored")
            return False
        return True

    def may_set_parameter(self, name, fixed) -> bool:
        """True if parameter ``name`` may be set now (else reported): not after terminate,
        and a ``fixed`` one only before exitInitializationMode succeeded."""
        if self.refused_after_terminate(f"setting parameter {name}"):
            return False
        if fixed and self._phase == STEP:
            self._error(f"parameter {name} is fixed; set it before exitInitializationMode")
            return False
        return True

    # ------------------------------------------------------------------ life cycle
    def setup(self, start_time, call="setupExperiment"):
        """The start time of the experiment (FMI 2.0 setupExperiment; FMI 3.0 through the shim)."""
        if not self._allowed(call, INSTANTIATED):
            return
        if not (isinstance(start_time, (int, float)) and math.isfinite(start_time)):
            self._error(f"{call}: start time must be finite, got {start_time!r}")
            return
        self._time = float(start_time)
        self._on_time_set()

    def enter_initialization_mode(self):
        if self._allowed("enterInitializationMode", INSTANTIATED):
            self._phase = INITIALIZATION

    def exit_initialization_mode(self):
        """Check the parameters and start stepping (phase STEP), or report why not (phase
        FAILED). After a failed exit the host may set parameters and exit again: the shims'
        state machine keeps a failed instance in InitializationMode (docs/design.md,
        section 15), and so does this core."""
        if self._phase != FAILED and not self._allowed("exitInitializationMode", INITIALIZATION):
            return
        try:
            ok = self._initialise()
        except Exception as exc:  # noqa: BLE001 - never raise out of the slave
            self._error(f"invalid parameters: {exc!r}")
            ok = False
        self._phase = STEP if ok else FAILED

    def terminate(self):
        self._phase = TERMINATED

    def do_step(self, current_time, step_size):
        """Advance over [t, t+h] (docs/design.md, section 5); refusals are reported."""
        if self._phase != STEP:
            if not self.refused_after_terminate(f"doStep at t={current_time}"):
                why = ("invalid parameters at exitInitializationMode" if self._phase == FAILED
                       else f"{self._phase} phase; call exitInitializationMode first")
                self._error(f"doStep refused at t = {current_time!r} s: the FMU is not "
                            f"initialised ({why})")
            return
        if not (math.isfinite(step_size) and step_size > 0.0):
            self._error(f"doStep refused: communication step size must be > 0, got {step_size!r}")
            return
        expected = self._time
        if not abs(current_time - expected) <= self.time_rtol * max(abs(expected), step_size):
            self._error(f"doStep refused: communication point {current_time!r} s does not "
                        f"continue the previous step (expected {expected!r} s)")
            return
        try:
            ok = self._advance(current_time, step_size)
        except Exception as exc:  # noqa: BLE001 - never raise out of the slave
            self._error(f"doStep failed: {exc!r}")
            return
        if ok:
            self._time = current_time + step_size

    # ------------------------------------------------------------------ hooks
    def _initialise(self) -> bool:
        raise NotImplementedError

    def _advance(self, t, h) -> bool:
        raise NotImplementedError

    def _on_time_set(self):
        pass

    def _snapshot(self) -> dict:
        return {}

    def _state_problem(self, state) -> str | None:
        return None

    def _restore(self, state):
        pass

    # ------------------------------------------------------------------ FMU state
    def get_state(self) -> dict:
        """The instance's state: restoring it with :meth:`set_state` continues bit-identically."""
        return {"format": self.state_format, "phase": self._phase, "time": self._time,
                **self._snapshot()}

    def state_problem(self, state) -> str | None:
        """Why ``state`` is not a state of this model (None if it is one)."""
        if not isinstance(state, dict):
            return f"not a {self.model_name} state"
        if "error" in state and "format" not in state:
            return str(state["error"])
        if state.get("format") != self.state_format:
            return (f"not a {self.model_name} state (format {state.get('format')!r}, "
                    f"expected {self.state_format!r})")
        if state.get("phase") not in PHASES:
            return f"unknown phase {state.get('phase')!r}"
        if not is_number(state.get("time")):
            return "'time' must be a finite number"
        return self._state_problem(state)

    def set_state(self, state):
        """Restore a state of :meth:`get_state`; a state that is not valid is refused (reported)
        and the instance keeps its own."""
        call = self.words.set_state
        why = self.state_problem(state)
        if why is not None:
            self._error(f"{call} refused: {why}; state unchanged")
            return
        saved = dict(self.__dict__)
        try:
            self._phase = state["phase"]
            self._time = float(state["time"])
            self._restore(state)
        except Exception as exc:  # noqa: BLE001 - never raise out of the slave
            self.__dict__.clear()
            self.__dict__.update(saved)
            self._error(f"{call} refused: {exc}; state unchanged")


def is_number(x) -> bool:
    """True for a finite int or float that is not a bool."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def finite_numbers(v, size) -> bool:
    """True if ``v`` is a list of ``size`` finite numbers."""
    return isinstance(v, list) and len(v) == size and all(map(is_number, v))


# ---------------------------------------------------------------------- state bytes
_ARRAY = "__ndarray__"


def _encode(obj):
    if type(obj).__name__ == "ndarray":
        import numpy as np
        return {_ARRAY: list(obj.shape), "data": base64.b64encode(
            np.ascontiguousarray(obj, dtype="<f8").tobytes()).decode("ascii")}
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def _decode(doc):
    if _ARRAY in doc:
        import numpy as np
        return np.frombuffer(base64.b64decode(doc["data"]), dtype="<f8").reshape(
            doc[_ARRAY]).copy()
    return doc


def state_to_bytes(state) -> bytes:
    """Serialise a state of :meth:`ModelCore.get_state` exactly (float repr, base64 arrays)."""
    return json.dumps(state, default=_encode).encode("utf-8")


def state_from_bytes(data):
    """Deserialise without raising: bytes that are not a state give ``{"error": why}``, which
    :meth:`ModelCore.set_state` refuses (raising here would be fmi2Fatal / fmi3Fatal)."""
    try:
        return json.loads(bytes(data).decode("utf-8"), object_hook=_decode)
    except Exception as exc:  # noqa: BLE001
        return {"error": f"the serialized state cannot be read ({exc})"[:300]}
