"""The ``SpaceRobotPlant`` model's core: the hooks of the FMU runtime (docs/design.md, section 11).

What only the plant does between an FMI call and :mod:`fmu_plant.dynamics`: its variable
values and their validation, the held inputs, the output cache, the bounded work of a step,
its part of the FMU state and the Model Exchange view (continuous states and their
derivatives). The life cycle, the communication-point checks and the FMU-state machinery
are :class:`fmu_runtime.core.ModelCore`'s; the FMI 2.0 and 3.0 adapters are
:mod:`fmu_runtime.fmi2` and :mod:`fmu_runtime.fmi3` (the slave scripts ``SpaceRobotPlant.py``
and ``SpaceRobotPlant_fmi3.py`` only name this module and the interface table).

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
import math
from operator import itemgetter

from fmu_plant import interface as itf
from fmu_runtime.core import FAILED, TERMINATED, ModelCore, finite_numbers, state_from_bytes, state_to_bytes
from fmu_runtime.table import VariableTable

try:
    from fmu_plant import dynamics as dyn
except ImportError as exc:  # numpy missing in the host's Python: reported by the adapter
    dyn, IMPORT_ERROR, _STATE_SIZES = None, exc, {}
else:
    IMPORT_ERROR = None
    _STATE_SIZES = {"vals": len(itf.VARIABLES), "y": len(dyn.STATE_NAMES), "rc": 2}
_PARAM_FIELDS = tuple(v["name"] for v in itf.PARAMETERS)
TABLE = VariableTable(itf.MODEL_NAME, itf.VARIABLES)
__all__ = ["PlantCore", "CORE", "STATE_NAMES", "TABLE", "IMPORT_ERROR", "state_to_bytes",
           "state_from_bytes"]


class PlantCore(ModelCore):
    """The plant's variables, state and steps on the runtime's life cycle (:class:`ModelCore`)."""

    model_name = itf.MODEL_NAME
    state_format = f"{itf.MODEL_NAME}-state-3"
    time_rtol = itf.TIME_RTOL

    def __init__(self, error, words):
        super().__init__(error, words)
        t = TABLE
        self._names = t.names
        self._vr = t.vr
        self._vals = [float(v.get("start", 0.0)) for v in itf.VARIABLES]
        self._causality = t.causality
        self._fixed = t.fixed
        self._held = itemgetter(*t.inputs)      # the held inputs from the values, in order
        self._input_vrs = frozenset(t.inputs)
        out_index = t.output_index(dyn.OUTPUT_NAMES)
        # outputs are contiguous in the table: one slice update
        out_vr = sorted(out_index)
        assert out_vr == list(range(out_vr[0], out_vr[0] + len(out_vr))), "output order"
        self._out = slice(out_vr[0], out_vr[0] + len(out_vr))
        # outputs that are state components: (vr, index in the state tuple)
        self._direct = [(t.vr[n], i) for i, n in enumerate(dyn.STATE_NAMES) if n in t.vr]
        self._direct_vrs = frozenset(vr for vr, _ in self._direct)
        self._state_index = dict(self._direct)      # vr -> index in the state tuple
        self._all_vrs = t.all
        self._stale = False
        self._model = None
        self._checked_step = None
        self._substeps = None                 # (n, h) of RK4 sub-steps for _checked_step
        self._y = None
        self._rc = (0.0, 0.0)
        self._reset_state()

    # ------------------------------------------------------------------ helpers
    @property
    def n_variables(self) -> int:
        """Number of table variables (value references 0..n-1)."""
        return len(self._names)

    def _unknown(self, call, vrs):
        self._error(TABLE.unknown(call, vrs, self.words.real))

    def no_such_type(self, call, vrs):
        """An access to a type the plant does not have (``call`` names it): refused."""
        if len(vrs):
            self._error(f"{call}: the plant has no {call[3:]} variables (value references "
                        f"{list(vrs)}; all its variables are {self.words.real})")

    def value(self, vr):
        """The value of the variable of value reference ``vr``."""
        return self.get_reals([vr])[0]

    def _param(self, name):
        return self._vals[self._vr[name]]

    def _reset_state(self):
        """(Re)build model, state and outputs from the parameter values; True if valid.

        Refused (reported, False) when a parameter is invalid (``PlantParams.validate``:
        finite, within its table bounds, ``max_substep >= interface.MIN_SUBSTEP``) or when
        the outputs at the initial state are not finite (parameters whose derived
        quantities overflow, e.g. a length of 1e308 m)."""
        try:
            p = dyn.PlantParams(**{n: self._param(n) for n in _PARAM_FIELDS})
            mdl = dyn.make_model(p)
        except ValueError as exc:
            self._error(str(exc))
            return False
        y = dyn.initial_state(q=(p.q1_0, p.q2_0), theta=(p.theta1_0, p.theta2_0), q0=p.q0_0)
        rc = dyn.centre_of_mass(y, (p.x0_0, p.y0_0), mdl)
        out = dyn.output_values(y, rc, mdl)
        if not math.isfinite(sum(out)):
            bad = [n for n, v in zip(dyn.OUTPUT_NAMES, out) if not math.isfinite(v)]
            self._error(f"the parameters give non-finite outputs {', '.join(bad)} at the initial "
                        f"state (a value too large for double precision?); parameters refused")
            return False
        self._model = mdl
        self._max_substep = p.max_substep
        self._checked_step = None            # the step size whose sub-step count is checked
        self._y = y
        self._rc = rc
        self._vals[self._out] = out
        self._stale = False
        return True

    def _publish(self):
        self._vals[self._out] = dyn.output_values(self._y, self._rc, self._model)
        self._stale = False

    def _set(self, i, x):
        name = self._names[i]
        kind = self._causality[i]
        if kind == "output":
            self._error(f"{name} is an output and cannot be set")
            return
        if self.refused_after_terminate(f"setting {kind} {name}"):
            return
        x = float(x)
        if not math.isfinite(x):
            self._error(f"{kind} {name} must be finite, got {x!r}; value ignored, state unchanged")
            return
        if kind == "parameter" and not self.may_set_parameter(name, i in self._fixed):
            return
        self._vals[i] = x

    # --------------------------------------------------------------- values
    def set_reals(self, vrs, values):
        """Set table variables ``vrs`` (the adapter's setReal / setFloat64)."""
        if self._input_vrs.issuperset(vrs) and self._phase != TERMINATED:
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

    # --------------------------------------------------------------- life cycle hooks
    def _initialise(self):
        return self._reset_state()

    def _advance(self, t, h):
        """Integrate over [t, t+h] with the inputs held (docs/design.md, section 5)."""
        if h != self._checked_step:          # bounded work, checked once per step size
            n, hs = dyn.substeps(h, self._max_substep)
            if n > itf.MAX_SUBSTEPS:
                self._error(f"doStep refused: a step of {h!r} s needs {n} RK4 sub-steps of at "
                            f"most max_substep = {self._max_substep!r} s, more than the limit of "
                            f"{itf.MAX_SUBSTEPS}; use shorter communication steps")
                return False
            self._checked_step = h
            self._substeps = n, hs
        n, hs = self._substeps
        tau1, tau2, d1, d2 = self._held(self._vals)
        # dyn.advance(y, step_size, max_substep, ...) with its sub-steps computed once above
        y = dyn.integrate(self._y, n, hs, tau1, tau2, d1, d2, self._model)
        if not math.isfinite(sum(y)):                  # NaN/Inf anywhere in the state
            self._error(f"state became non-finite in [{t}, {t + h}] s; step rejected, state "
                        f"unchanged")
            return False
        self._y = y
        self._stale = True
        return True

    # --------------------------------------------------------------- Model Exchange
    def set_time(self, t):
        """The independent variable (Model Exchange: the importer's integrator sets it)."""
        if not math.isfinite(t):
            self._error(f"setTime: time must be finite, got {t!r}; ignored")
            return
        self._time = float(t)

    def continuous_states(self):
        """The state y in the order of ``dynamics.STATE_NAMES``."""
        return list(self._y)

    def set_continuous_states(self, values):
        """Set y (Model Exchange); refused before initialisation, after terminate, if not finite."""
        if self.refused_after_terminate("setContinuousStates"):
            return
        if not self.initialized:
            self._error(f"setContinuousStates refused: the FMU is not initialised "
                        f"({self._phase} phase)")
            return
        if len(values) != len(self._y):
            self._error(f"setContinuousStates: {len(values)} values for "
                        f"{len(self._y)} states {list(dyn.STATE_NAMES)}; ignored")
            return
        y = tuple(float(v) for v in values)
        if not math.isfinite(sum(y)):
            bad = [n for n, v in zip(dyn.STATE_NAMES, y) if not math.isfinite(v)]
            self._error(f"setContinuousStates: state {', '.join(bad)} must "
                        f"be finite; states unchanged")
            return
        self._y = y
        self._stale = True

    def state_derivatives(self):
        """dy/dt of the current state and held inputs: ``dynamics.derivative`` (eqs 1-2)."""
        if self._phase == FAILED:
            self._error("the derivatives are undefined: the FMU is not initialised (invalid "
                        "parameters at exitInitializationMode)")
            return [math.nan] * len(self._y)
        tau1, tau2, d1, d2 = self._held(self._vals)
        dy = dyn.derivative(self._y, tau1, tau2, d1, d2, self._model)
        if not math.isfinite(sum(dy)):
            bad = [n for n, v in zip(dyn.STATE_NAMES, dy) if not math.isfinite(v)]
            self._error(f"the derivatives of {', '.join(bad)} are not finite "
                        f"at t = {self._time!r} s")
        return list(dy)

    # -------------------------------------------------------------- FMU state hooks
    def _snapshot(self):
        if self._stale:
            self._publish()
        return {"vals": list(self._vals), "y": list(self._y), "rc": list(self._rc)}

    def _state_problem(self, state):
        for key, size in _STATE_SIZES.items():
            if not finite_numbers(state.get(key), size):
                return f"{key!r} must be {size} finite numbers"
        return None

    def _restore(self, state):
        phase = self._phase
        self._vals = [float(v) for v in state["vals"]]
        if not self._reset_state():
            raise ValueError("its parameters are invalid")
        self._phase = phase
        self._y = tuple(float(v) for v in state["y"])
        self._rc = tuple(float(v) for v in state["rc"])
        self._publish()


CORE = PlantCore
STATE_NAMES = dyn.STATE_NAMES if dyn is not None else ()
