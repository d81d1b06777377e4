"""FMI-version-free core of the ``SpaceRobotPlant`` slaves (docs/design.md, sections 5 and 11).

Everything the plant FMUs do between an FMI call and :mod:`fmu_plant.dynamics` lives
here once: the variable values and their validation, the life-cycle phases and their
guards, the held inputs, the output cache, the communication-point and bounded-work
checks, the FMU state (get/set/validate, serialisation) and the Model Exchange view
(continuous states and their derivatives). The pythonfmu (FMI 2.0, ``SpaceRobotPlant.py``)
and pythonfmu3 (FMI 3.0, ``SpaceRobotPlant_fmi3.py``) slave classes are thin adapters: they
register the variables of :mod:`fmu_plant.interface`, map each FMI call onto one method
below and the FMI words of the messages (:class:`Words`) onto their version's.

Conventions (docs/design.md, section 5):

* Value references: the variables of ``interface.VARIABLES`` are 0..n-1 in table order,
  in both FMI versions (an adapter's own variables come after them).
* Errors never raise: a method reports through the ``error`` callable given to the
  constructor (the adapter logs it with status error, which the build's status shim
  returns as fmi2Error / fmi3Error) and returns normally. A rejected call leaves the
  state unchanged: a NaN/Inf input keeps the previous input value; a step that would
  produce a non-finite state is not committed.
* Bounded work: ``max_substep`` must be at least ``interface.MIN_SUBSTEP`` and a step
  needing more than ``interface.MAX_SUBSTEPS`` sub-steps is refused.
* Communication points: a step from t is refused unless t continues the previous step
  (``interface.TIME_RTOL``); after terminate, steps and every setter are refused (only
  getters, the FMU-state functions, reset and free remain).
* The FMU state stores the integrator state, the held inputs, all variable values, the
  CoM and the time; restoring continues bit-identically. A state that is not one of this
  model's (corrupt, truncated, foreign) is refused with an error, the instance keeps its own.
"""
import json
import math
from dataclasses import dataclass
from operator import itemgetter

from fmu_plant import interface as itf
from fmu_runtime.pythonfmu_compat import PhaseGuards

try:
    from fmu_plant import dynamics as dyn
except ImportError as exc:  # numpy missing in the host's Python: reported by the adapter
    dyn, IMPORT_ERROR, _STATE_SIZES = None, exc, {}
else:
    IMPORT_ERROR = None
    _STATE_SIZES = {"vals": len(itf.VARIABLES), "y": len(dyn.STATE_NAMES), "rc": 2}
_PARAM_FIELDS = tuple(v["name"] for v in itf.PARAMETERS)
_STATE_FORMAT = f"{itf.MODEL_NAME}-state-2"
_INSTANTIATED, _INIT, _STEP, _FAILED = "instantiated", "initialization", "step", "failed"


@dataclass(frozen=True)
class Words:
    """The FMI words an adapter's messages use (its version's type and function names)."""

    real: str              # the FMI type of the plant's variables: "Real" | "Float64"
    reset: str             # the reset function: "fmi2Reset" | "fmi3Reset"
    set_state: str         # "setFMUstate" | "setFMUState"
    other_types: dict      # adapter's call name -> FMI type name, for the types the plant lacks


class PlantCore(PhaseGuards):
    """The plant's variables, phases, state and steps; ``error(msg)`` reports a failed call."""

    def __init__(self, error, words: Words):
        self._report = error
        self.words = words
        self._phase = _INSTANTIATED
        self._names = [v["name"] for v in itf.VARIABLES]
        self._vr = {n: i for i, n in enumerate(self._names)}
        self._vals = [float(v.get("start", 0.0)) for v in itf.VARIABLES]
        self._causality = [v["causality"] for v in itf.VARIABLES]
        self._fixed = [v.get("variability") == "fixed" for v in itf.VARIABLES]
        self._in_vr = [self._vr[v["name"]] for v in itf.INPUTS]
        self._held = itemgetter(*self._in_vr)      # the held inputs from the values, in order
        self._input_vrs = frozenset(self._in_vr)
        out_vr = [self._vr[n] for n in dyn.OUTPUT_NAMES]
        # outputs are contiguous in the table and in dyn.OUTPUT_NAMES order: one slice update
        assert out_vr == list(range(out_vr[0], out_vr[0] + len(out_vr))), "output order"
        self._out = slice(out_vr[0], out_vr[0] + len(out_vr))
        # outputs that are state components: (vr, index in the state tuple)
        self._direct = [(self._vr[n], i) for i, n in enumerate(dyn.STATE_NAMES)
                        if n in self._vr]
        self._direct_vrs = frozenset(vr for vr, _ in self._direct)
        self._state_index = dict(self._direct)      # vr -> index in the state tuple
        self._all_vrs = frozenset(range(len(self._names)))
        self._stale = False
        self._initialized = False
        self._terminated = False
        self._time = 0.0                      # expected next communication point
        self._model = None
        self._checked_step = None
        self._substeps = None                 # (n, h) of RK4 sub-steps for _checked_step
        self._y = None
        self._rc = (0.0, 0.0)
        self._reset_state()

    # ------------------------------------------------------------------ helpers
    def _error(self, msg):
        self._report(msg)

    @property
    def n_variables(self) -> int:
        """Number of table variables (value references 0..n-1)."""
        return len(self._names)

    @property
    def time(self) -> float:
        """The model's time: the next communication point (CS) or the last set time (ME) [s]."""
        return self._time

    def _unknown(self, call, vrs):
        bad = [vr for vr in vrs if vr not in self._all_vrs]
        self._error(f"{itf.MODEL_NAME}: {call}: unknown value reference(s) {bad} (the "
                    f"{self.words.real} variables are 0..{len(self._names) - 1}); call ignored")

    def no_such_type(self, call, vrs):
        """An access to a type the plant does not have (``call`` names it): refused."""
        if len(vrs):
            self._error(f"{itf.MODEL_NAME}: {call}: the plant has no "
                        f"{self.words.other_types[call]} variables (value references "
                        f"{list(vrs)}; all its variables are {self.words.real})")

    def _out_of_order(self, call, allowed):
        self._error(f"{itf.MODEL_NAME}: {call} is not allowed in the {self._phase} phase "
                    f"(only in the {allowed} phase; {self.words.reset} starts again); call ignored")

    def _param(self, name):
        return self._vals[self._vr[name]]

    def _reset_state(self):
        """(Re)build model, state and outputs from the parameter values; True if valid."""
        try:
            p = dyn.PlantParams(**{n: self._param(n) for n in _PARAM_FIELDS})
            mdl = dyn.make_model(p)
        except ValueError as exc:
            self._error(f"{itf.MODEL_NAME}: {exc}")
            return False
        # every value is finite and within its table bounds (PlantParams.validate),
        # max_substep >= interface.MIN_SUBSTEP included
        y = dyn.initial_state(q=(p.q1_0, p.q2_0), theta=(p.theta1_0, p.theta2_0), q0=p.q0_0)
        self._model = mdl
        self._max_substep = p.max_substep
        self._checked_step = None            # the step size whose sub-step count is checked
        self._y = y
        self._rc = dyn.centre_of_mass(y, (p.x0_0, p.y0_0), mdl)
        self._publish()
        return True

    def _publish(self):
        self._vals[self._out] = dyn.output_values(self._y, self._rc, self._model)
        self._stale = False

    def _set(self, i, x):
        name = self._names[i]
        kind = self._causality[i]
        if kind == "output":
            self._error(f"{itf.MODEL_NAME}: {name} is an output and cannot be set")
            return
        if self._terminated:
            self._error(f"{itf.MODEL_NAME}: {kind} {name} cannot be set after terminate; "
                        f"value ignored")
            return
        x = float(x)
        if not math.isfinite(x):
            self._error(f"{itf.MODEL_NAME}: {kind} {name} must be finite, got {x!r}; "
                        f"value ignored, state unchanged")
            return
        if kind == "parameter" and self._initialized and self._fixed[i]:
            self._error(f"{itf.MODEL_NAME}: parameter {name} is fixed; set it before "
                        f"exitInitializationMode")
            return
        self._vals[i] = x

    def _refused_after_terminate(self, call):
        if self._terminated:
            self._error(f"{itf.MODEL_NAME}: {call} refused: the instance is terminated "
                        f"(only reset or free it)")
        return self._terminated

    # --------------------------------------------------------------- values
    def set_reals(self, vrs, values):
        """Set table variables ``vrs`` (the adapter's setReal / setFloat64)."""
        if not self._terminated and self._input_vrs.issuperset(vrs):
            # fast path (a master's every step): inputs only, all finite -- what _set
            # accepts without a message; otherwise _set below checks each and reports
            values = [float(x) for x in values]
            if math.isfinite(sum(values)):
                vals = self._vals
                for vr, x in zip(vrs, values):
                    vals[vr] = x
                return
        if not self._all_vrs.issuperset(vrs):
            self._unknown(f"set{self.words.real}", vrs)
            return
        for vr, x in zip(vrs, values):
            self._set(vr, x)

    def get_reals(self, vrs):
        """Values of table variables ``vrs``; NaN for all if one is unknown (with an error)."""
        # outputs are computed on demand after a step; reading only state components
        # (what a controller needs every step) skips the kinematics/momentum/energy outputs
        vals = self._vals
        if self._stale:
            if self._direct_vrs.issuperset(vrs):    # state components: read from the state
                y = self._y
                index = self._state_index
                return [y[index[vr]] for vr in vrs]
            self._publish()
        if not self._all_vrs.issuperset(vrs):
            self._unknown(f"get{self.words.real}", vrs)
            return [math.nan] * len(vrs)
        return [vals[vr] for vr in vrs]

    # --------------------------------------------------------------- life cycle
    def setup(self, start_time, call="setupExperiment"):
        """The start time of the experiment (FMI 2.0 setupExperiment; FMI 3.0 through the shim)."""
        if not self._allowed(call, _INSTANTIATED):
            return
        if not math.isfinite(start_time):
            self._error(f"{itf.MODEL_NAME}: {call}: start time must be finite, "
                        f"got {start_time!r}")
            return
        self._time = float(start_time)

    def enter_initialization_mode(self):
        if not self._allowed("enterInitializationMode", _INSTANTIATED):
            return
        self._phase = _INIT
        self._initialized = False

    def exit_initialization_mode(self):
        if not self._allowed("exitInitializationMode", _INIT):
            return
        self._initialized = self._reset_state()
        self._phase = _STEP if self._initialized else _FAILED

    def terminate(self):
        self._terminated = True

    def do_step(self, current_time, step_size):
        """Advance over [t, t+h] with the inputs held (docs/design.md, section 5)."""
        if self._terminated:                 # (the message is only formatted when needed)
            self._refused_after_terminate(f"doStep at t={current_time}")
            return
        if not self._initialized:
            why = ("invalid parameters at exitInitializationMode" if self._phase == _FAILED
                   else f"{self._phase} phase; call exitInitializationMode first")
            self._error(f"{itf.MODEL_NAME}: doStep at t={current_time} refused: the FMU is not "
                        f"initialised ({why})")
            return
        if not (math.isfinite(step_size) and step_size > 0.0):
            self._error(f"{itf.MODEL_NAME}: communication step size must be > 0, got {step_size!r}")
            return
        expected = self._time
        if not abs(current_time - expected) <= itf.TIME_RTOL * max(abs(expected), step_size):
            self._error(f"{itf.MODEL_NAME}: doStep refused: communication point {current_time!r} s "
                        f"does not continue the previous step (expected {expected!r} s)")
            return
        if step_size != self._checked_step:  # bounded work, checked once per step size
            n, h = dyn.substeps(step_size, self._max_substep)
            if n > itf.MAX_SUBSTEPS:
                self._error(f"{itf.MODEL_NAME}: doStep refused: a step of {step_size!r} s needs "
                            f"{n} RK4 sub-steps of at most max_substep = {self._max_substep!r} s, "
                            f"more than the limit of {itf.MAX_SUBSTEPS}; use shorter "
                            f"communication steps")
                return
            self._checked_step = step_size
            self._substeps = n, h
        n, h = self._substeps
        tau1, tau2, d1, d2 = self._held(self._vals)
        # dyn.advance(y, step_size, max_substep, ...) with its sub-steps computed once above
        y = dyn.integrate(self._y, n, h, tau1, tau2, d1, d2, self._model)
        if not math.isfinite(sum(y)):                  # NaN/Inf anywhere in the state
            self._error(f"{itf.MODEL_NAME}: state became non-finite in [{current_time}, "
                        f"{current_time + step_size}] s; step rejected, state unchanged")
            return
        self._y = y
        self._time = current_time + step_size
        self._stale = True

    # --------------------------------------------------------------- Model Exchange
    def set_time(self, t):
        """The independent variable (Model Exchange: the importer's integrator sets it)."""
        if not math.isfinite(t):
            self._error(f"{itf.MODEL_NAME}: setTime: time must be finite, got {t!r}; ignored")
            return
        self._time = float(t)

    def continuous_states(self):
        """The state y in the order of ``dynamics.STATE_NAMES``."""
        return list(self._y)

    def set_continuous_states(self, values):
        """Set y (Model Exchange); refused before initialisation, after terminate, if not finite."""
        if self._refused_after_terminate("setContinuousStates"):
            return
        if not self._initialized:
            self._error(f"{itf.MODEL_NAME}: setContinuousStates refused: the FMU is not "
                        f"initialised ({self._phase} phase)")
            return
        if len(values) != len(self._y):
            self._error(f"{itf.MODEL_NAME}: setContinuousStates: {len(values)} values for "
                        f"{len(self._y)} states {list(dyn.STATE_NAMES)}; ignored")
            return
        y = tuple(float(v) for v in values)
        if not math.isfinite(sum(y)):
            bad = [n for n, v in zip(dyn.STATE_NAMES, y) if not math.isfinite(v)]
            self._error(f"{itf.MODEL_NAME}: setContinuousStates: state {', '.join(bad)} must "
                        f"be finite; states unchanged")
            return
        self._y = y
        self._stale = True

    def state_derivatives(self):
        """dy/dt of the current state and held inputs: ``dynamics.derivative`` (eqs 1-2)."""
        tau1, tau2, d1, d2 = self._held(self._vals)
        dy = dyn.derivative(self._y, tau1, tau2, d1, d2, self._model)
        if not math.isfinite(sum(dy)):
            bad = [n for n, v in zip(dyn.STATE_NAMES, dy) if not math.isfinite(v)]
            self._error(f"{itf.MODEL_NAME}: the derivatives of {', '.join(bad)} are not finite "
                        f"at t = {self._time!r} s")
        return list(dy)

    # -------------------------------------------------------------- FMU state
    def get_state(self):
        if self._stale:
            self._publish()
        return {"format": _STATE_FORMAT, "vals": list(self._vals), "y": list(self._y),
                "rc": list(self._rc), "initialized": self._initialized,
                "terminated": self._terminated, "time": self._time}

    def set_state(self, state):
        call = self.words.set_state
        why = _state_problem(state)
        if why is not None:
            self._error(f"{itf.MODEL_NAME}: {call} refused: {why}; state unchanged")
            return
        saved = dict(self.__dict__)
        try:
            self._vals = [float(v) for v in state["vals"]]
            self._initialized = False
            if not self._reset_state():
                raise ValueError("its parameters are invalid")
            self._y = tuple(float(v) for v in state["y"])
            self._rc = tuple(float(v) for v in state["rc"])
            self._initialized = bool(state["initialized"])
            self._terminated = bool(state["terminated"])
            self._time = float(state["time"])
            self._publish()
        except Exception as exc:  # noqa: BLE001 - never raise out of the slave
            self.__dict__.clear()
            self.__dict__.update(saved)
            self._error(f"{itf.MODEL_NAME}: {call} refused: {exc}; state unchanged")


def state_to_bytes(state):
    """Serialise a state of :meth:`PlantCore.get_state` (JSON: floats round-trip exactly)."""
    return json.dumps(state).encode("utf-8")


def state_from_bytes(data):
    """Deserialise without raising: bytes that are not a state give a marker set_state refuses."""
    # never raise (pythonfmu would answer fmi2Fatal / fmi3Fatal and damage the instance)
    try:
        state = json.loads(bytes(data).decode("utf-8"))
    except Exception as exc:  # noqa: BLE001
        return {"error": f"the serialized state cannot be read ({exc})"[:300]}
    return state


def _state_problem(state):
    """Why ``state`` is not a state of this model (None if it is one)."""
    if not isinstance(state, dict):
        return f"not a {itf.MODEL_NAME} state"
    if "error" in state and "format" not in state:
        return str(state["error"])
    if state.get("format") != _STATE_FORMAT:
        return f"not a {itf.MODEL_NAME} state (format {state.get('format')!r}, expected {_STATE_FORMAT!r})"
    for key, size in _STATE_SIZES.items():
        v = state.get(key)
        if not (isinstance(v, list) and len(v) == size
                and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)):
            return f"{key!r} must be {size} finite numbers"
    for key in ("initialized", "terminated"):
        if not isinstance(state.get(key), bool):
            return f"{key!r} must be a Boolean"
    t = state.get("time")
    if not (isinstance(t, (int, float)) and math.isfinite(t)):
        return "'time' must be a finite number"
    return None
