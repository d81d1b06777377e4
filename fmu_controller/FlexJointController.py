"""pythonfmu slave ``FlexJointController``: thin FMI 2.0 co-simulation wrapper of the laws.

Only maps FMI variables (table in :mod:`fmu_controller.interface`) to the pure
functions of :mod:`fmu_controller.laws`; no control equation is written here.

Semantics (docs/design.md, section 5, a sampled-data controller):

* Direct feedthrough without delay: the outputs read with fmi2GetReal are
  computed from the inputs most recently set, the current time and the current
  estimates W, c, sigma. They are computed lazily and cached: a set of an input
  (or parameter) or a doStep invalidates the cache, the next read of an output
  recomputes it.
* ``doStep(t, h)``: advances W, c, sigma over [t, t+h] by one explicit-Euler
  step of the adaptation laws (eqs 26-28) with the inputs held at their value
  at t (the same sample the outputs were computed from), then sets the time to
  t + h. t must continue the previous step within ``interface.TIME_RTOL`` (a
  jump is refused, below); inside that rounding tolerance the master's t is used.
* Errors never raise (pythonfmu would turn an exception into fmi2Fatal): the
  call logs a message with status error, which the build's status shim turns
  into fmi2Error. An input value that is not finite or outside its range (the
  table's ``min``/``max``) is ignored (the previous value is kept) and doStep
  refuses to advance W, c, sigma until the input is set within range again;
  invalid parameters are reported by exitInitializationMode, naming the
  parameter, and doStep then refuses to run.
* Outputs are never non-finite with fmi2OK: a read of outputs that came out
  non-finite fails (every time, until the inputs change); a network update that
  would not be finite (:func:`rbf.is_finite`) is not committed and fails doStep.
* doStep(t, h) is refused unless t continues the previous step (within
  ``interface.TIME_RTOL``); after terminate, doStep and every setter are refused.
* FMU state (get/set/serialize) holds the time, inputs, parameters, phase and
  copies of the numpy arrays W, c, sigma; serialisation is exact (JSON with
  float repr and base64 IEEE-754 array bytes). A state that is not a valid
  state of this model (corrupt, truncated, foreign) is refused with an error
  and the instance keeps its own state.
* setupExperiment, enter- and exitInitializationMode out of order are refused
  with an error (call ignored); so are unknown value references and types.
* Without numpy in the Python that runs the FMU, instantiation fails with an
  error message saying what to install (the shim returns NULL).
"""
import base64
import json
import math

from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from fmu_controller import interface
from fmu_controller.pythonfmu_compat import drop_duplicate_paths, first_definition, missing_dependency

try:
    import numpy as np

    from fmu_controller import laws, rbf
    from fmu_controller.rbf import Network
except ImportError as _exc:  # numpy missing in the host's Python: reported by __init__
    np = laws = rbf = Network = None
    _IMPORT_ERROR = _exc
else:
    _IMPORT_ERROR = None

_IN, _OUT, _PAR = 0, 1, 2
_INSTANTIATED, _INIT, _STEP, _FAILED, _TERMINATED = "instantiated", "initialization", "step", "failed", "terminated"
_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}
_CAUSALITY = {"input": Fmi2Causality.input, "output": Fmi2Causality.output,
              "parameter": Fmi2Causality.parameter}
_VARIABILITY = {"continuous": Fmi2Variability.continuous, "fixed": Fmi2Variability.fixed,
                "tunable": Fmi2Variability.tunable}
_INPUT_NAMES = tuple(v["name"] for v in interface.INPUTS)
_OUTPUT_NAMES = tuple(v["name"] for v in interface.OUTPUTS)
_PARAM_NAMES = tuple(v["name"] for v in interface.PARAMETERS)
_NET_KEYS = ("n_hidden", "seed", "width_min", "width_max")
_INPUT_RANGES = tuple((v["min"], v["max"]) for v in interface.INPUTS)
_INPUT_UNITS = tuple(v["unit"] for v in interface.INPUTS)
_PHASES = (_INSTANTIATED, _INIT, _STEP, _FAILED, _TERMINATED)


@first_definition
class FlexJointController(Fmi2Slave):
    """Adaptive RBF-NN + robust + VDFC controller (Zhou); see the module docstring."""

    description = interface.MODEL_DESCRIPTION
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        drop_duplicate_paths()
        self.modelName = interface.MODEL_NAME
        if _IMPORT_ERROR is not None:
            self._phase = _FAILED
            self.log(missing_dependency(interface.MODEL_NAME, _IMPORT_ERROR, self.resources), Fmi2Status.error)
            return
        for v in interface.PARAMETERS:
            setattr(self, v["name"], v["start"])
        self._u = [float(v["start"]) for v in interface.INPUTS]
        self._bad = set()                     # indices of inputs whose last set value was not finite
        self._y = [0.0] * len(_OUTPUT_NAMES)
        self._sample = None
        self._dirty = True
        self._time = 0.0
        self._phase = _INSTANTIATED
        self._p = None
        self._net = None
        self._net_key = None
        self._rmap = {}                       # vr -> (kind, index or name) for Real variables
        self._imap = {}                       # vr -> name for Integer parameters
        self._bmap = {}                       # vr -> name for Boolean parameters
        self._fixed = set()                   # vrs of fixed parameters
        for var in interface.VARIABLES:
            self._register(var)
        self._all_inputs = [vr for vr, (kind, _) in self._rmap.items() if kind == _IN]

    # ------------------------------------------------------------------ registration
    def _register(self, var):
        name = var["name"]
        vr = len(self.vars)
        causality = var["causality"]
        kw = dict(causality=_CAUSALITY[causality], variability=_VARIABILITY[var["variability"]],
                  description=var["description"])
        if causality == "input":
            i = _INPUT_NAMES.index(name)
            kw.update(getter=lambda: self._u[i], setter=lambda v: self.set_real([vr], [v]))
            self._rmap[vr] = (_IN, i)
        elif causality == "output":
            i = _OUTPUT_NAMES.index(name)
            kw.update(getter=lambda: self.get_real([vr])[0])
            self._rmap[vr] = (_OUT, i)
        else:
            kind = var["type"]
            if kind == "Real":
                self._rmap[vr] = (_PAR, name)
            elif kind == "Integer":
                self._imap[vr] = name
            else:
                self._bmap[vr] = name
            if var["variability"] == "fixed":
                self._fixed.add(vr)
        self.register_variable(_TYPES[var["type"]](name, **kw))

    # ------------------------------------------------------------------ helpers
    def _error(self, msg):
        self.log(f"{self.instance_name}: {msg}", Fmi2Status.error)

    def _params_from_attributes(self):
        return laws.ControllerParams(**{n: getattr(self, n) for n in _PARAM_NAMES}).validate()

    def _evaluate(self):
        """Recompute the cached outputs from the current time, inputs and estimates."""
        self._dirty = False
        self._sample = None
        if self._phase == _STEP:
            p = self._p
        else:                                  # before/while initialising: current parameters
            try:
                p = self._params_from_attributes()
            except ValueError as exc:          # also reported by exitInitializationMode
                self._y = [math.nan] * len(_OUTPUT_NAMES)
                self._dirty = True             # every read fails until it is fixed
                self._error(f"outputs undefined: invalid parameter: {exc}")
                return
        try:
            if self._phase != _STEP:
                key = tuple(getattr(p, k) for k in _NET_KEYS)
                if self._net is None or key != self._net_key:
                    self._net, self._net_key = laws.initial_network(p), key
            out, self._sample = laws.evaluate(self._time, self._u, self._net, p)
            self._y = y = laws.flatten(out)
            # a finite sum means every output is finite (the cheap test of the normal case)
            if not math.isfinite(sum(y)) and not all(map(math.isfinite, y)):
                self._sample = None
                self._dirty = True             # every read fails until the inputs change
                names = ", ".join(n for n, v in zip(_OUTPUT_NAMES, y) if not math.isfinite(v))
                self._error(f"outputs {names} are not finite at t = {self._time!r} s for the "
                            f"inputs {dict(zip(_INPUT_NAMES, self._u))}")
        except Exception as exc:  # noqa: BLE001 - never raise out of the slave
            self._sample = None
            self._y = [math.nan] * len(_OUTPUT_NAMES)
            self._error(f"evaluating the control law failed: {exc!r}")

    def _set_parameter(self, vr, name, value):
        if self._refused_after_terminate(f"setting parameter {name}"):
            return
        if self._phase not in (_INSTANTIATED, _INIT) and vr in self._fixed:
            self._error(f"parameter {name} is fixed and cannot be set after initialization")
            return
        setattr(self, name, value)
        self._dirty = True

    def _refused_after_terminate(self, call):
        if self._phase == _TERMINATED:
            self._error(f"{call} refused: the instance is terminated (only reset or free it)")
            return True
        return False

    # ------------------------------------------------------------------ FMI: life cycle
    def _out_of_order(self, call, allowed):
        self._error(f"{call} is not allowed in the {self._phase} phase (only in the {allowed} "
                    f"phase; fmi2Reset starts again); call ignored")

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._refused_after_terminate("setupExperiment"):
            return
        if self._phase != _INSTANTIATED:
            self._out_of_order("setupExperiment", _INSTANTIATED)
            return
        try:
            if not math.isfinite(start_time):
                self._error(f"setupExperiment: start time must be finite, got {start_time!r}")
                return
            self._time = float(start_time)
            self._dirty = True
        except Exception as exc:  # noqa: BLE001
            self._error(f"setupExperiment failed: {exc!r}")

    def enter_initialization_mode(self):
        if self._refused_after_terminate("enterInitializationMode"):
            return
        if self._phase != _INSTANTIATED:
            self._out_of_order("enterInitializationMode", _INSTANTIATED)
            return
        self._phase = _INIT

    def exit_initialization_mode(self):
        if self._refused_after_terminate("exitInitializationMode"):
            return
        if self._phase != _INIT:
            self._out_of_order("exitInitializationMode", _INIT)
            return
        try:
            p = self._params_from_attributes()
        except ValueError as exc:
            self._phase = _FAILED
            self._error(f"invalid parameter: {exc}")
            return
        except Exception as exc:  # noqa: BLE001
            self._phase = _FAILED
            self._error(f"invalid parameters: {exc!r}")
            return
        self._p = p
        self._net = laws.initial_network(p)
        self._net_key = tuple(getattr(p, k) for k in _NET_KEYS)
        self._phase = _STEP
        self._dirty = True

    def terminate(self):
        self._phase = _TERMINATED

    def do_step(self, current_time, step_size):
        try:
            if self._phase != _STEP:
                self._error(f"doStep refused: the instance is not initialized (phase: {self._phase})")
                return True
            if not (step_size > 0.0 and math.isfinite(step_size)):
                self._error(f"doStep refused: communication step size must be > 0, got {step_size!r}")
                return True
            if not abs(current_time - self._time) <= interface.TIME_RTOL * max(abs(self._time), step_size):
                self._error(f"doStep refused: communication point {current_time!r} s does not "
                            f"continue the previous step (expected {self._time!r} s)")
                return True
            if self._bad:
                names = ", ".join(_INPUT_NAMES[i] for i in sorted(self._bad))
                self._error(f"doStep refused: input {names} is not finite or out of range; "
                            f"W, c, sigma unchanged")
                return True
            if abs(current_time - self._time) > 1e-9 * step_size:
                # a rounding difference (within TIME_RTOL, checked above): the master's t is
                # used; within 1e-9 h of our own time the cached sample (the one read) is kept
                self._time = current_time
                self._dirty = True
            if self._dirty:
                self._evaluate()
            if self._sample is None:
                self._error("doStep refused: the control law could not be evaluated")
                return True
            net = laws.adapt(self._net, self._sample, self._p, step_size)
            if net is not self._net and not rbf.is_finite(net):
                self._error(f"doStep refused: the adaptation over [{current_time!r}, "
                            f"{current_time + step_size!r}] s would make W, c or sigma "
                            f"non-finite; W, c, sigma unchanged")
                return True
            self._net = net
            self._time = current_time + step_size
            self._dirty = True
        except Exception as exc:  # noqa: BLE001
            self._error(f"doStep failed: {exc!r}")
        return True

    # ------------------------------------------------------------------ FMI: get/set
    def get_real(self, vrs):
        res = []
        try:
            rmap = self._rmap
            evaluated = False                  # at most once per call (it may keep _dirty)
            for vr in vrs:
                kind, i = rmap[vr]
                if kind == _OUT:
                    if self._dirty and not evaluated:
                        self._evaluate()
                        evaluated = True
                    res.append(self._y[i])
                elif kind == _IN:
                    res.append(self._u[i])
                else:
                    res.append(float(getattr(self, i)))
        except KeyError as exc:
            self._error(f"getReal: value reference {exc} is not a Real variable")
        except Exception as exc:  # noqa: BLE001
            self._error(f"getReal failed: {exc!r}")
        res.extend([math.nan] * (len(vrs) - len(res)))
        return res

    def set_real(self, vrs, values):
        if vrs == self._all_inputs and self._phase != _TERMINATED:   # fast path: all measurements
            for v, (lo, hi) in zip(values, _INPUT_RANGES):
                if not lo <= v <= hi:          # also NaN (else: per value below, with errors)
                    break
            else:
                self._u = [float(v) for v in values]
                self._bad.clear()
                self._dirty = True
                return
        try:
            rmap = self._rmap
            u = self._u
            for vr, v in zip(vrs, values):
                kind, i = rmap[vr]
                if kind == _IN:
                    lo, hi = _INPUT_RANGES[i]
                    if self._refused_after_terminate(f"setting input {_INPUT_NAMES[i]}"):
                        pass
                    elif lo <= v <= hi:        # in range, hence finite
                        u[i] = v
                        if self._bad:
                            self._bad.discard(i)
                        self._dirty = True
                    elif v - v == 0.0:         # finite (NaN and +-Inf give NaN)
                        self._bad.add(i)
                        self._error(f"input {_INPUT_NAMES[i]} = {v!r} {_INPUT_UNITS[i]} is outside "
                                    f"its physical range [{lo:g}, {hi:g}] {_INPUT_UNITS[i]}: value "
                                    f"ignored, doStep refused until it is set within the range")
                    else:
                        self._bad.add(i)
                        self._error(f"input {_INPUT_NAMES[i]} = {v!r} is not finite: value ignored, "
                                    f"doStep refused until it is set to a finite value")
                elif kind == _PAR:
                    self._set_parameter(vr, i, float(v))
                else:
                    self._error(f"setReal: output {_OUTPUT_NAMES[i]} cannot be set")
        except KeyError as exc:
            self._error(f"setReal: value reference {exc} is not a settable Real variable")
        except Exception as exc:  # noqa: BLE001
            self._error(f"setReal failed: {exc!r}")

    def get_integer(self, vrs):
        return self._get_other(vrs, self._imap, int, "Integer")

    def get_boolean(self, vrs):
        return self._get_other(vrs, self._bmap, bool, "Boolean")

    def get_string(self, vrs):
        if len(vrs):
            self._error("getString: the model has no String variables")
        return [""] * len(vrs)

    def set_integer(self, vrs, values):
        self._set_other(vrs, values, self._imap, int, "Integer")

    def set_boolean(self, vrs, values):
        self._set_other(vrs, values, self._bmap, bool, "Boolean")

    def set_string(self, vrs, values):
        if len(vrs):
            self._error("setString: the model has no String variables")

    def _get_other(self, vrs, table, conv, kind):
        res = []
        try:
            for vr in vrs:
                res.append(conv(getattr(self, table[vr])))
        except KeyError as exc:
            self._error(f"get{kind}: value reference {exc} is not an {kind} variable")
        except Exception as exc:  # noqa: BLE001
            self._error(f"get{kind} failed: {exc!r}")
        res.extend([conv(0)] * (len(vrs) - len(res)))
        return res

    def _set_other(self, vrs, values, table, conv, kind):
        try:
            for vr, v in zip(vrs, values):
                self._set_parameter(vr, table[vr], conv(v))
        except KeyError as exc:
            self._error(f"set{kind}: value reference {exc} is not a settable {kind} variable")
        except Exception as exc:  # noqa: BLE001
            self._error(f"set{kind} failed: {exc!r}")

    # ------------------------------------------------------------------ FMU state
    def _get_fmu_state(self):
        net = self._net
        return {
            "params": {n: getattr(self, n) for n in _PARAM_NAMES},
            "u": list(self._u),
            "bad": sorted(self._bad),
            "time": self._time,
            "phase": self._phase,
            "net": None if net is None else [a.copy() for a in net],
        }

    def _set_fmu_state(self, state):
        if not isinstance(state, dict) or "net" not in state:
            self._error(f"setFMUstate: not a FlexJointController state ({state.get('error', '')})"
                        if isinstance(state, dict) else "setFMUstate: not a FlexJointController state")
            return
        why = _state_problem(state)
        if why is not None:
            self._error(f"setFMUstate refused: {why}; state unchanged")
            return
        saved = dict(self.__dict__)
        try:
            for n in _PARAM_NAMES:
                setattr(self, n, state["params"][n])
            self._u = [float(v) for v in state["u"]]
            self._bad = set(int(i) for i in state["bad"])
            self._time = float(state["time"])
            self._phase = state["phase"]
            net = state["net"]
            if net is None:
                self._net = None
                self._net_key = None
            else:
                self._net = Network(*(np.array(a, dtype=float) for a in net))
                self._net_key = tuple(getattr(self, k) for k in _NET_KEYS)
            self._p = self._params_from_attributes() if self._phase == _STEP else None
            self._dirty = True
        except Exception as exc:  # noqa: BLE001
            self.__dict__.clear()
            self.__dict__.update(saved)
            self._error(f"setFMUstate refused: {exc}; state unchanged")

    @staticmethod
    def _fmu_state_to_bytes(state):
        doc = dict(state)
        if state.get("net") is not None:
            doc["net"] = [{"shape": list(a.shape),
                           "data": base64.b64encode(np.ascontiguousarray(a, dtype="<f8").tobytes()).decode("ascii")}
                          for a in state["net"]]
        doc["format"] = "FlexJointController-state-1"
        return json.dumps(doc).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data):
        try:
            doc = json.loads(bytes(data).decode("utf-8"))
            if doc.pop("format", None) != "FlexJointController-state-1":
                return {"error": "unknown serialized state format"}
            if doc.get("net") is not None:
                doc["net"] = [np.frombuffer(base64.b64decode(a["data"]), dtype="<f8").reshape(a["shape"]).copy()
                              for a in doc["net"]]
            return doc
        except Exception as exc:  # noqa: BLE001 - a bad byte string must not crash the host
            return {"error": f"cannot deserialize: {exc!r}"[:300]}


def _is_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _state_problem(state):
    """Why ``state`` (a dict from _get_fmu_state or _fmu_state_from_bytes) cannot be restored."""
    params = state.get("params")
    if not isinstance(params, dict) or set(params) != set(_PARAM_NAMES):
        return "its parameters are not those of this model"
    u = state.get("u")
    if not (isinstance(u, list) and len(u) == len(_INPUT_NAMES) and all(map(_is_number, u))):
        return f"'u' must be {len(_INPUT_NAMES)} finite numbers"
    bad = state.get("bad")
    if not (isinstance(bad, list) and all(isinstance(i, int) and 0 <= i < len(_INPUT_NAMES) for i in bad)):
        return "'bad' must list input indices"
    if not _is_number(state.get("time")):
        return "'time' must be a finite number"
    if state.get("phase") not in _PHASES:
        return f"unknown phase {state.get('phase')!r}"
    net = state.get("net")
    if net is not None:
        n = params.get("n_hidden")
        shapes = [(n, rbf.N_OUTPUTS), (n, rbf.N_INPUTS), (n, rbf.N_INPUTS)]
        if not (isinstance(net, (list, tuple)) and len(net) == 3
                and all(isinstance(a, np.ndarray) and a.shape == shape for a, shape in zip(net, shapes))):
            return f"the network arrays must have the shapes {shapes}"
        if not rbf.is_finite(Network(*net)):
            return "the network arrays are not finite"
    return None
