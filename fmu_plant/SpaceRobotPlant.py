"""pythonfmu slave class of the ``SpaceRobotPlant`` FMU (thin FMI mapping only).

The physics lives in :mod:`fmu_plant.dynamics`; the variable table in
:mod:`fmu_plant.interface`. Semantics (docs/design.md, section 5):

* ``do_step(t, h)`` holds the inputs constant over [t, t+h] and integrates
  with ``ceil(h / max_substep)`` equal RK4 sub-steps, so any communication
  step works, including one that is not a multiple of ``max_substep``.
* Errors never raise (pythonfmu turns an exception into fmi2Fatal and drops
  the instance): the call logs a message with status error, which the build's
  status shim returns as fmi2Error. A rejected call leaves the state unchanged:
  a NaN/Inf input keeps the previous input value; a step that would produce a
  non-finite state is not committed.
* Bounded work: ``max_substep`` must be at least ``interface.MIN_SUBSTEP`` and a
  doStep needing more than ``interface.MAX_SUBSTEPS`` sub-steps is refused.
* Communication points: doStep(t, h) is refused unless t continues the previous
  step (``interface.TIME_RTOL``); after terminate, doStep and every setter are
  refused (only getters, getFMUstate/setFMUstate, reset and free remain).
* FMU state get/set/serialize stores the integrator state, the held inputs,
  all variable values, the CoM and the time; restoring continues bit-identically.
  A state that is not one of this model's (corrupt, truncated, foreign) is
  refused with an error and the instance keeps its own state.
* An unknown value reference or a call for a type the plant does not have
  (it has Real variables only) is refused with an error, nothing changed;
  so are setupExperiment / enter- / exitInitializationMode out of order.
* Without numpy in the Python that runs the FMU, instantiation fails with an
  error message saying what to install (the shim returns NULL).
"""
import json
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from fmu_plant import interface as itf
from fmu_plant.pythonfmu_compat import drop_duplicate_paths, first_definition, missing_dependency

try:
    from fmu_plant import dynamics as dyn
except ImportError as exc:  # numpy missing in the host's Python: reported by __init__
    dyn, _IMPORT_ERROR, _STATE_SIZES = None, exc, {}
else:
    _IMPORT_ERROR = None
    _STATE_SIZES = {"vals": len(itf.VARIABLES), "y": len(dyn.STATE_NAMES), "rc": 2}
_PARAM_FIELDS = tuple(v["name"] for v in itf.PARAMETERS)
_STATE_FORMAT = f"{itf.MODEL_NAME}-state-2"
_INSTANTIATED, _INIT, _STEP, _FAILED = "instantiated", "initialization", "step", "failed"


@first_definition
class SpaceRobotPlant(Fmi2Slave):
    author = "spacerobot"
    description = itf.MODEL_DESCRIPTION
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        drop_duplicate_paths()
        self.modelName = itf.MODEL_NAME
        self._phase = _INSTANTIATED
        if _IMPORT_ERROR is not None:
            self._error(missing_dependency(itf.MODEL_NAME, _IMPORT_ERROR, self.resources))
            return
        self._names = [v["name"] for v in itf.VARIABLES]
        self._vr = {n: i for i, n in enumerate(self._names)}
        self._vals = [float(v.get("start", 0.0)) for v in itf.VARIABLES]
        self._causality = [v["causality"] for v in itf.VARIABLES]
        self._fixed = [v.get("variability") == "fixed" for v in itf.VARIABLES]
        self._in_vr = [self._vr[v["name"]] for v in itf.INPUTS]
        out_vr = [self._vr[n] for n in dyn.OUTPUT_NAMES]
        # outputs are contiguous in the table and in dyn.OUTPUT_NAMES order: one slice update
        assert out_vr == list(range(out_vr[0], out_vr[0] + len(out_vr))), "output order"
        self._out = slice(out_vr[0], out_vr[0] + len(out_vr))
        # outputs that are state components: (vr, index in the state tuple)
        self._direct = [(self._vr[n], i) for i, n in enumerate(dyn.STATE_NAMES)
                        if n in self._vr]
        self._direct_vrs = frozenset(vr for vr, _ in self._direct)
        self._all_vrs = frozenset(range(len(self._names)))
        self._stale = False
        self._initialized = False
        self._terminated = False
        self._time = 0.0                      # expected next communication point
        self._model = None
        self._checked_step = None
        self._y = None
        self._rc = (0.0, 0.0)
        for i, v in enumerate(itf.VARIABLES):
            self.register_variable(Real(
                v["name"],
                causality=getattr(Fmi2Causality, v["causality"]),
                variability=getattr(Fmi2Variability, v["variability"]),
                description=v["description"],
                getter=(lambda i=i: self._vals[i]),
                setter=(lambda x, i=i: self._set(i, x)),
            ))
        self._reset_state()

    # ------------------------------------------------------------------ helpers
    def _error(self, msg):
        self.log(msg, Fmi2Status.error)

    def _unknown(self, call, vrs):
        bad = [vr for vr in vrs if vr not in self._all_vrs]
        self._error(f"{itf.MODEL_NAME}: {call}: unknown value reference(s) {bad} (the Real "
                    f"variables are 0..{len(self._names) - 1}); call ignored")

    def _no_such_type(self, call, kind, vrs):
        if len(vrs):
            self._error(f"{itf.MODEL_NAME}: {call}: the plant has no {kind} variables "
                        f"(value references {list(vrs)}; all its variables are Real)")

    def _out_of_order(self, call, allowed):
        self._error(f"{itf.MODEL_NAME}: {call} is not allowed in the {self._phase} phase "
                    f"(only in the {allowed} phase; fmi2Reset starts again); call ignored")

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

    # --------------------------------------------------------------- FMI calls
    def set_real(self, vrs, values):
        if not self._all_vrs.issuperset(vrs):
            self._unknown("setReal", vrs)
            return
        for vr, x in zip(vrs, values):
            self._set(vr, x)

    def get_real(self, vrs):
        # outputs are computed on demand after a step; reading only state components
        # (what a controller needs every step) skips the kinematics/momentum/energy outputs
        vals = self._vals
        if self._stale:
            if self._direct_vrs.issuperset(vrs):
                y = self._y
                for vr, i in self._direct:
                    vals[vr] = y[i]
            else:
                self._publish()
        if not self._all_vrs.issuperset(vrs):
            self._unknown("getReal", vrs)
            return [math.nan] * len(vrs)
        return [vals[vr] for vr in vrs]

    def _refused_after_terminate(self, call):
        if self._terminated:
            self._error(f"{itf.MODEL_NAME}: {call} refused: the instance is terminated "
                        f"(only reset or free it)")
        return self._terminated

    def get_integer(self, vrs):
        self._no_such_type("getInteger", "Integer", vrs)
        return [0] * len(vrs)

    def get_boolean(self, vrs):
        self._no_such_type("getBoolean", "Boolean", vrs)
        return [False] * len(vrs)

    def get_string(self, vrs):
        self._no_such_type("getString", "String", vrs)
        return [""] * len(vrs)

    def set_integer(self, vrs, values):
        self._no_such_type("setInteger", "Integer", vrs)

    def set_boolean(self, vrs, values):
        self._no_such_type("setBoolean", "Boolean", vrs)

    def set_string(self, vrs, values):
        self._no_such_type("setString", "String", vrs)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._refused_after_terminate("setupExperiment"):
            return
        if self._phase != _INSTANTIATED:
            self._out_of_order("setupExperiment", _INSTANTIATED)
            return
        if not math.isfinite(start_time):
            self._error(f"{itf.MODEL_NAME}: setupExperiment: start time must be finite, "
                        f"got {start_time!r}")
            return
        self._time = float(start_time)

    def enter_initialization_mode(self):
        if self._refused_after_terminate("enterInitializationMode"):
            return
        if self._phase != _INSTANTIATED:
            self._out_of_order("enterInitializationMode", _INSTANTIATED)
            return
        self._phase = _INIT
        self._initialized = False

    def exit_initialization_mode(self):
        if self._refused_after_terminate("exitInitializationMode"):
            return
        if self._phase != _INIT:
            self._out_of_order("exitInitializationMode", _INIT)
            return
        self._initialized = self._reset_state()
        self._phase = _STEP if self._initialized else _FAILED

    def terminate(self):
        self._terminated = True

    def do_step(self, current_time, step_size):
        if self._terminated:                 # (the message is only formatted when needed)
            self._refused_after_terminate(f"doStep at t={current_time}")
            return True
        if not self._initialized:
            why = ("invalid parameters at exitInitializationMode" if self._phase == _FAILED
                   else f"{self._phase} phase; call exitInitializationMode first")
            self._error(f"{itf.MODEL_NAME}: doStep at t={current_time} refused: the FMU is not "
                        f"initialised ({why})")
            return True
        if not (math.isfinite(step_size) and step_size > 0.0):
            self._error(f"{itf.MODEL_NAME}: communication step size must be > 0, got {step_size!r}")
            return True
        expected = self._time
        if not abs(current_time - expected) <= itf.TIME_RTOL * max(abs(expected), step_size):
            self._error(f"{itf.MODEL_NAME}: doStep refused: communication point {current_time!r} s "
                        f"does not continue the previous step (expected {expected!r} s)")
            return True
        if step_size != self._checked_step:  # bounded work, checked once per step size
            n = dyn.substeps(step_size, self._max_substep)[0]
            if n > itf.MAX_SUBSTEPS:
                self._error(f"{itf.MODEL_NAME}: doStep refused: a step of {step_size!r} s needs "
                            f"{n} RK4 sub-steps of at most max_substep = {self._max_substep!r} s, "
                            f"more than the limit of {itf.MAX_SUBSTEPS}; use shorter "
                            f"communication steps")
                return True
            self._checked_step = step_size
        vals = self._vals
        tau1, tau2, d1, d2 = (vals[vr] for vr in self._in_vr)
        y = dyn.advance(self._y, step_size, self._max_substep, tau1, tau2, d1, d2, self._model)
        if not math.isfinite(sum(y)):                  # NaN/Inf anywhere in the state
            self._error(f"{itf.MODEL_NAME}: state became non-finite in [{current_time}, "
                        f"{current_time + step_size}] s; step rejected, state unchanged")
            return True
        self._y = y
        self._time = current_time + step_size
        self._stale = True
        return True

    # -------------------------------------------------------------- FMU state
    def _get_fmu_state(self):
        if self._stale:
            self._publish()
        return {"format": _STATE_FORMAT, "vals": list(self._vals), "y": list(self._y),
                "rc": list(self._rc), "initialized": self._initialized,
                "terminated": self._terminated, "time": self._time}

    def _set_fmu_state(self, state):
        why = _state_problem(state)
        if why is not None:
            self._error(f"{itf.MODEL_NAME}: setFMUstate refused: {why}; state unchanged")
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
            self._error(f"{itf.MODEL_NAME}: setFMUstate refused: {exc}; state unchanged")

    @staticmethod
    def _fmu_state_to_bytes(state):
        return json.dumps(state).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data):
        # never raise (pythonfmu would answer fmi2Fatal and damage the instance): a byte
        # string that is not a state of this model deserializes into a marker that
        # setFMUstate refuses with the reason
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
