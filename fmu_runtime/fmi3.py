"""The FMI 3.0 (pythonfmu3) adapters of every model core: a slave script is a few lines.

docs/design.md, section 11. A model's FMI 3.0 slave script names its table and core module
and the interfaces it offers::

    class FlexJointControllerFmi3(Fmi3Model, Fmi3SlaveBase, CoSimulation):   # CS only
        interface, model = interface, slave_core

    class SpaceRobotPlantFmi3(Fmi3ModelExchange, Fmi3Model, Fmi3SlaveBase, ModelExchange,
                              CoSimulation):                                # also ME
        interface, model = interface, slave_core

(pythonfmu3's builder finds the slave class by ``Fmi3SlaveBase`` written among its bases.)

Value references 0..n-1 are the variables of ``interface.VARIABLES`` (as in FMI 2.0), then
``time`` (the independent variable FMI 3.0 requires); a Model Exchange model then has its
continuous states that are not table variables (``interface.STATE_LOCALS``) and one
``der(<state>)`` per ``model.STATE_NAMES`` (the order of the continuous-state vector). The FMI
2.0 types map to Float64 (Real), Int32 (Integer) and Boolean. A failed doStep returns fmi3Error
by itself (``Fmi3StepResult``); the status shim does the same for every other call that logged
an error and hands over the start time of fmi3EnterInitializationMode
(:data:`fmu_runtime.pythonfmu_compat.START_TIME_VR`). Errors never raise (pythonfmu3 turns an
exception into fmi3Fatal): every refusal is logged with status error and the call returns.
"""
from pythonfmu3 import (
    Boolean,
    DefaultExperiment,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3SlaveBase,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3Variability,
    Int32,
)

from fmu_runtime.core import DEFAULT_EXPERIMENT, FMI3_WORDS, state_from_bytes, state_to_bytes
from fmu_runtime.pythonfmu_compat import START_TIME_VR, CoreSlave, bind_value_calls, missing_dependency

_TYPES = {"Real": Float64, "Integer": Int32, "Boolean": Boolean}
_INITIAL = {"input": None, "output": Fmi3Initial.calculated, "parameter": Fmi3Initial.exact,
            "local": Fmi3Initial.calculated}
#: the FMI 3.0 value calls besides Float64: (type word, the core's method suffix, refused value)
VALUE_CALLS = (("Int32", "integers", 0), ("Int64", "int64s", 0), ("UInt64", "uint64s", 0),
               ("Boolean", "booleans", False), ("String", "strings", ""))


class Fmi3Model(CoreSlave, Fmi3SlaveBase):
    """FMI 3.0 slave of the core ``model.CORE`` and the table ``interface``; the script adds
    pythonfmu3's interface classes (``CoSimulation``, ``ModelExchange``)."""

    interface = None       # the model's interface module (MODEL_NAME, VARIABLES, ...)
    model = None           # the module of the model's core (CORE, IMPORT_ERROR, STATE_NAMES)
    _step_failed = Fmi3StepResult(status=Fmi3Status.error)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        itf = self.interface
        self.modelName = itf.MODEL_NAME
        self.author = "spacerobot"
        self.description = itf.MODEL_DESCRIPTION
        self.default_experiment = DefaultExperiment(**DEFAULT_EXPERIMENT)
        self._core = None
        if self.model.IMPORT_ERROR is not None:
            self._error(missing_dependency(itf.MODEL_NAME, self.model.IMPORT_ERROR,
                                           self.resources, "pythonfmu3"))
            return
        self._core = c = self.model.CORE(self._error, FMI3_WORDS)
        self._n = len(itf.VARIABLES)
        for vr, var in enumerate(itf.VARIABLES):
            self._register(var, lambda vr=vr: c.value(vr))
        self._register(dict(name="time", causality="independent", variability="continuous",
                            description="Simulation time"), lambda: c.time)
        self._register_more()
        # the getters of the adapter's own variables (vr >= n)
        self._extra = {vr: var.getter for vr, var in self.vars.items() if vr >= self._n}
        bind_value_calls(self, c, VALUE_CALLS)

    def _register(self, v, getter):
        self.register_variable(_TYPES[v.get("type", "Real")](
            v["name"], causality=getattr(Fmi3Causality, v["causality"]),
            variability=getattr(Fmi3Variability, v["variability"]),
            initial=_INITIAL.get(v["causality"]), description=v["description"], getter=getter))

    def _register_more(self):
        """The variables of an interface after ``time`` (Model Exchange: states, derivatives)."""

    def _error(self, msg):
        self._failed = True
        self.log(msg, Fmi3Status.error)

    # --------------------------------------------------------------- values
    def get_float64(self, vrs):
        n = self._n
        if all(vr < n for vr in vrs):
            return self._core.get_reals(vrs)
        extra = self._extra
        if not all(vr < n or vr in extra for vr in vrs):
            bad = [vr for vr in vrs if not (vr < n or vr in extra)]
            self._core._error(f"getFloat64: unknown value reference(s) {bad} (the Float64 "
                              f"variables are 0..{len(self.vars) - 1}); call ignored")
            return [float("nan")] * len(vrs)
        return [self._core.get_reals([vr])[0] if vr < n else extra[vr]() for vr in vrs]

    def set_float64(self, vrs, values):
        n = self._n
        if all(vr < n for vr in vrs):
            self._core.set_reals(vrs, values)
            return
        for vr, x in zip(vrs, values):
            if vr < n:
                self._core.set_reals([vr], [x])
            elif vr == START_TIME_VR:            # the status shim's start time (module docstring)
                self._core.setup(x, call="enterInitializationMode")
            elif vr in self._extra:
                self._core._error(
                    f"{self.vars[vr].name} is "
                    f"{'the independent variable' if vr == n else 'a local variable'} and "
                    f"cannot be set (continuous states: fmi3SetContinuousStates)")
            else:
                self._core._error(f"setFloat64: unknown value reference {vr} (the Float64 "
                                  f"variables are 0..{len(self.vars) - 1}); value ignored")

    _fmu_state_to_bytes = staticmethod(state_to_bytes)
    _fmu_state_from_bytes = staticmethod(state_from_bytes)


class Fmi3ModelExchange:
    """Mixin of an :class:`Fmi3Model` that also offers Model Exchange: the continuous states
    are the core's state tuple (``model.STATE_NAMES``), their derivatives the core's
    ``state_derivatives()`` (the function the Co-Simulation step integrates)."""

    @property
    def time(self):
        """The independent variable (pythonfmu3's ModelExchange requires the attribute)."""
        return self._core.time if self._core is not None else 0.0

    def _register_more(self):
        c, names = self._core, self.model.STATE_NAMES
        known = [v["name"] for v in self.interface.VARIABLES] + ["time"]
        for v in getattr(self.interface, "STATE_LOCALS", ()):
            k = names.index(v["name"])
            self._register(v, lambda k=k: c.continuous_states()[k])
            known.append(v["name"])
        for i, state in enumerate(names):
            self.register_variable(Float64(
                f"der({state})", causality=Fmi3Causality.local,
                variability=Fmi3Variability.continuous, initial=Fmi3Initial.calculated,
                description=f"Time derivative of {state}", derivative=known.index(state),
                getter=lambda i=i: c.state_derivatives()[i]))

    def get_number_of_continuous_states(self):
        return len(self.model.STATE_NAMES)

    def get_continuous_states(self):
        return self._core.continuous_states()

    def set_continuous_states(self, values):
        self._core.set_continuous_states(values)

    def get_continuous_state_derivatives(self):
        return self._core.state_derivatives()

    def set_time(self, time):
        self._core.set_time(time)
