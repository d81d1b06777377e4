"""FMI-version-free core of the ``FlexJointController`` slaves (docs/design.md, sections 5 and 11).

Everything the controller FMUs do between an FMI call and :mod:`fmu_controller.laws`
lives here once: the held inputs and their range checks, the parameters, the life-cycle
phases and their guards, the lazily evaluated output cache, the adaptation step, and the
FMU state (get/set/validate, exact serialisation). The pythonfmu (FMI 2.0,
``FlexJointController.py``) and pythonfmu3 (FMI 3.0, ``FlexJointController_fmi3.py``)
slave classes are thin adapters: they register the variables of
:mod:`fmu_controller.interface` and map each FMI call onto one method below, and the FMI
words of the messages (:class:`Words`) onto their version's.

Value references are the positions in ``interface.VARIABLES`` (0..n-1) in both FMI
versions. Errors never raise: a method reports through the ``error`` callable given to
the constructor (the adapter logs it with status error; the build's status shim returns
fmi2Error / fmi3Error) and returns normally. Semantics: see ``FlexJointController.py``.
"""
import math

from fmu_controller import interface
from fmu_runtime.core import STEP, TERMINATED, ModelCore, is_number, state_from_bytes, state_to_bytes
from fmu_runtime.table import VariableTable

try:
    import numpy as np

    from fmu_controller import laws, rbf
    from fmu_controller.rbf import Network
except ImportError as _exc:  # numpy missing in the host's Python: reported by the adapter
    np = laws = rbf = Network = None
    IMPORT_ERROR = _exc
else:
    IMPORT_ERROR = None

_IN, _OUT, _PAR = 0, 1, 2
TABLE = VariableTable(interface.MODEL_NAME, interface.VARIABLES)
_INPUT_NAMES = tuple(v["name"] for v in interface.INPUTS)
_OUTPUT_NAMES = tuple(v["name"] for v in interface.OUTPUTS)
_PARAM_NAMES = tuple(v["name"] for v in interface.PARAMETERS)
_NET_KEYS = ("n_hidden", "seed", "width_min", "width_max")
_INPUT_RANGES = tuple((v["min"], v["max"]) for v in interface.INPUTS)
_INPUT_UNITS = tuple(v["unit"] for v in interface.INPUTS)


def _maps():
    """(rmap, imap, bmap) of the table: vr -> (kind, index or name) for Real variables,
    vr -> name for Integer and for Boolean parameters; see ControllerCore.__init__."""
    rmap, imap, bmap = {}, {}, {}
    for vr, name in enumerate(TABLE.names):
        causality, kind = TABLE.causality[vr], TABLE.type[vr]
        if causality == "input":
            rmap[vr] = (_IN, _INPUT_NAMES.index(name))
        elif causality == "output":
            rmap[vr] = (_OUT, _OUTPUT_NAMES.index(name))
        elif kind == "Real":
            rmap[vr] = (_PAR, name)
        elif kind == "Integer":
            imap[vr] = name
        else:
            bmap[vr] = name
    return rmap, imap, bmap


_MAPS = _maps()
# one output order: the laws' (laws.OUTPUT_NAMES, laws.flatten), checked against the table
_OUT_INDEX = TABLE.output_index(laws.OUTPUT_NAMES) if laws is not None else {}


class ControllerCore(ModelCore):
    """The controller's variables, network and state on the runtime's life cycle (:class:`ModelCore`)."""

    model_name = interface.MODEL_NAME
    state_format = f"{interface.MODEL_NAME}-state-2"
    time_rtol = interface.TIME_RTOL

    def __init__(self, error, words):
        super().__init__(error, words)
        for v in interface.PARAMETERS:
            setattr(self, v["name"], v["start"])
        self._u = [float(v["start"]) for v in interface.INPUTS]
        self._bad = set()                     # indices of inputs whose last set value was not finite
        self._y = [0.0] * len(_OUTPUT_NAMES)
        self._sample = None
        self._dirty = True
        self._p = None
        self._net = None
        self._net_key = None
        # the value-reference maps of the variable table (read-only, shared by instances):
        # vr -> (kind, index or name) for Real variables, vr -> name for Integer and for
        # Boolean parameters, the vrs of fixed parameters, of all inputs, of the outputs
        self._rmap, self._imap, self._bmap = _MAPS
        self._fixed = TABLE.fixed
        self._all_inputs, self._out_index = TABLE.inputs, _OUT_INDEX

    # ------------------------------------------------------------------ helpers
    def _params_from_attributes(self):
        return laws.ControllerParams(**{n: getattr(self, n) for n in _PARAM_NAMES}).validate()

    def _evaluate(self):
        """Recompute the cached outputs from the current time, inputs and estimates."""
        self._dirty = False
        self._sample = None
        if self._phase == STEP:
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
            if self._phase != STEP:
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
        if self.may_set_parameter(name, vr in self._fixed):
            setattr(self, name, value)
            self._dirty = True

    # ------------------------------------------------------------------ life cycle hooks
    def _on_time_set(self):
        self._dirty = True

    def _initialise(self):
        try:
            p = self._params_from_attributes()
        except ValueError as exc:
            self._error(f"invalid parameter: {exc}")
            return False
        self._p = p
        self._net = laws.initial_network(p)
        self._net_key = tuple(getattr(p, k) for k in _NET_KEYS)
        self._dirty = True
        return True

    def _advance(self, t, h):
        """Adapt W, c, sigma over [t, t+h] (docs/design.md, section 5); errors are reported."""
        if self._bad:
            names = ", ".join(_INPUT_NAMES[i] for i in sorted(self._bad))
            self._error(f"doStep refused: input {names} is not finite or out of range; "
                        f"W, c, sigma unchanged")
            return False
        if abs(t - self._time) > 1e-9 * h:
            # a rounding difference (within TIME_RTOL, checked by the runtime): the master's t
            # is used; within 1e-9 h of our own time the cached sample (the one read) is kept
            self._time = t
            self._dirty = True
        if self._dirty:
            self._evaluate()
        if self._sample is None:
            self._error("doStep refused: the control law could not be evaluated")
            return False
        net = laws.adapt(self._net, self._sample, self._p, h)
        if net is not self._net and not rbf.is_finite(net):
            self._error(f"doStep refused: the adaptation over [{t!r}, {t + h!r}] s would make "
                        f"W, c or sigma non-finite; W, c, sigma unchanged")
            return False
        self._net = net
        self._dirty = True
        return True

    # ------------------------------------------------------------------ get/set
    def get_reals(self, vrs):
        """Values of the Real variables ``vrs`` (outputs evaluated lazily, at most once)."""
        out = self._out_index
        try:
            if out.keys() >= set(vrs):         # fast path (a master's every step): outputs only
                if self._dirty:
                    self._evaluate()
                y = self._y
                return [y[out[vr]] for vr in vrs]
        except Exception as exc:  # noqa: BLE001 - never raise out of the slave
            self._error(f"get{self.words.real} failed: {exc!r}")
            return [math.nan] * len(vrs)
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
            self._error(f"get{self.words.real}: value reference {exc} is not a "
                        f"{self.words.real} variable")
        except Exception as exc:  # noqa: BLE001
            self._error(f"get{self.words.real} failed: {exc!r}")
        res.extend([math.nan] * (len(vrs) - len(res)))
        return res

    def set_reals(self, vrs, values):
        """Set Real inputs/parameters; a bad input is ignored (kept) and blocks doStep."""
        if vrs == self._all_inputs and self._phase != TERMINATED:   # fast path: all measurements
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
                    if self.refused_after_terminate(f"setting input {_INPUT_NAMES[i]}"):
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
                    self._error(f"set{self.words.real}: output {_OUTPUT_NAMES[i]} cannot be set")
        except KeyError as exc:
            self._error(f"set{self.words.real}: value reference {exc} is not a settable "
                        f"{self.words.real} variable")
        except Exception as exc:  # noqa: BLE001
            self._error(f"set{self.words.real} failed: {exc!r}")

    def get_integers(self, vrs):
        return self._get_other(vrs, self._imap, int, self.words.integer)

    def get_booleans(self, vrs):
        return self._get_other(vrs, self._bmap, bool, "Boolean")

    def get_strings(self, vrs):
        if len(vrs):
            self._error("getString: the model has no String variables")
        return [""] * len(vrs)

    def set_integers(self, vrs, values):
        self._set_other(vrs, values, self._imap, int, self.words.integer)

    def set_booleans(self, vrs, values):
        self._set_other(vrs, values, self._bmap, bool, "Boolean")

    def set_strings(self, vrs, values):
        if len(vrs):
            self._error("setString: the model has no String variables")

    def no_such_type(self, call, vrs):
        """An access to a type the controller does not have (``call`` names it): refused."""
        if len(vrs):
            self._error(f"{call}: the model has no variables of that type (value references "
                        f"{list(vrs)})")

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
    def value(self, vr):
        """The value of the variable of value reference ``vr``, whatever its type."""
        if vr in self._rmap:
            return self.get_reals([vr])[0]
        return getattr(self, self._imap.get(vr) or self._bmap[vr])

    def _snapshot(self):
        net = self._net
        return {
            "params": {n: getattr(self, n) for n in _PARAM_NAMES},
            "u": list(self._u),
            "bad": sorted(self._bad),
            "net": None if net is None else [a.copy() for a in net],
        }

    def _state_problem(self, state):
        """Why the controller's part of ``state`` cannot be restored (None if it can)."""
        params = state.get("params")
        if not isinstance(params, dict) or set(params) != set(_PARAM_NAMES):
            return "its parameters are not those of this model"
        u = state.get("u")
        if not (isinstance(u, list) and len(u) == len(_INPUT_NAMES) and all(map(is_number, u))):
            return f"'u' must be {len(_INPUT_NAMES)} finite numbers"
        bad = state.get("bad")
        if not (isinstance(bad, list)
                and all(isinstance(i, int) and 0 <= i < len(_INPUT_NAMES) for i in bad)):
            return "'bad' must list input indices"
        if "net" not in state:
            return "no network"
        net = state["net"]
        if net is not None:
            n = params.get("n_hidden")
            shapes = [(n, rbf.N_OUTPUTS), (n, rbf.N_INPUTS), (n, rbf.N_INPUTS)]
            if not (isinstance(net, (list, tuple)) and len(net) == 3
                    and all(isinstance(a, np.ndarray) and a.shape == shape
                            for a, shape in zip(net, shapes))):
                return f"the network arrays must have the shapes {shapes}"
            if not rbf.is_finite(Network(*net)):
                return "the network arrays are not finite"
        return None

    def _restore(self, state):
        for n in _PARAM_NAMES:
            setattr(self, n, state["params"][n])
        self._u = [float(v) for v in state["u"]]
        self._bad = set(int(i) for i in state["bad"])
        net = state["net"]
        if net is None:
            self._net = None
            self._net_key = None
        else:
            self._net = Network(*(np.array(a, dtype=float) for a in net))
            self._net_key = tuple(getattr(self, k) for k in _NET_KEYS)
        self._p = self._params_from_attributes() if self.initialized else None
        self._dirty = True


CORE = ControllerCore
__all__ = ["ControllerCore", "CORE", "TABLE", "IMPORT_ERROR", "state_to_bytes", "state_from_bytes"]
