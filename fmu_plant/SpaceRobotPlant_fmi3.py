"""pythonfmu3 (FMI 3.0) slave class of the ``SpaceRobotPlant`` FMU: a thin adapter.

One FMU with both interfaces, Co-Simulation and Model Exchange (docs/design.md,
section 11). Everything between an FMI call and :mod:`fmu_plant.dynamics` is
:class:`fmu_plant.slave_core.PlantCore`, the same core as the FMI 2.0 slave
``SpaceRobotPlant.py``; this class maps the FMI 3.0 calls onto it:

* value references 0..n-1 are the variables of ``interface.VARIABLES`` (as in FMI 2.0),
  then ``time`` (the independent variable FMI 3.0 requires), then the continuous states
  that are not outputs (``interface.STATE_LOCALS``: p0) and the state derivatives
  ``der(<state>)``, one per ``dynamics.STATE_NAMES`` in that order (the order of the
  continuous-state vector);
* Co-Simulation: ``do_step`` is the core's step (RK4 with the inputs held); a failed step
  returns fmi3Error by itself (``Fmi3StepResult``), the status shim does the same for
  every other call that logged an error;
* Model Exchange: the states are the core's state tuple, their derivatives are
  ``dynamics.derivative`` (the function the RK4 integrates) of the state and the held inputs;
* the start time of fmi3EnterInitializationMode arrives through the status shim
  (``pythonfmu_compat.START_TIME_VR``).

Errors never raise (pythonfmu3 turns an exception into fmi3Fatal and leaves a dangling
instance): every refusal is logged with status error and the call returns normally.
"""
from pythonfmu3 import (
    CoSimulation,
    DefaultExperiment,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3SlaveBase,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3Variability,
    ModelExchange,
)

from fmu_plant import interface as itf
from fmu_plant import slave_core as core
from fmu_runtime.pythonfmu_compat import START_TIME_VR, CoreSlave, missing_dependency, refuse_type

_OTHER_TYPES = ("Int32", "Int64", "UInt64", "Boolean", "String")
_WORDS = core.Words(real="Float64", reset="fmi3Reset", set_state="setFMUState",
                    other_types={f"{op}{t}": t for op in ("get", "set") for t in _OTHER_TYPES})
_INITIAL = {"input": None, "output": Fmi3Initial.calculated, "parameter": Fmi3Initial.exact,
            "local": Fmi3Initial.calculated}


class SpaceRobotPlantFmi3(CoreSlave, Fmi3SlaveBase, ModelExchange, CoSimulation):
    """The plant, FMI 3.0 Model Exchange and Co-Simulation; see the module docstring."""

    _step_failed = Fmi3StepResult(status=Fmi3Status.error)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = itf.MODEL_NAME
        self.author = "spacerobot"
        self.description = itf.MODEL_DESCRIPTION
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)
        self._core = None
        if core.IMPORT_ERROR is not None:
            self._error(missing_dependency(itf.MODEL_NAME, core.IMPORT_ERROR, self.resources,
                                           "pythonfmu3"))
            return
        self._core = c = core.PlantCore(self._error, _WORDS)
        self._n = n = c.n_variables
        for vr, v in enumerate(itf.VARIABLES):
            self._register(v, lambda vr=vr: c.get_reals([vr])[0])
        self._register(dict(name="time", causality="independent", variability="continuous",
                            description="Simulation time"), lambda: c.time)
        # continuous states: table outputs or STATE_LOCALS; then their derivatives
        names = [v["name"] for v in itf.VARIABLES] + ["time"]
        for v in itf.STATE_LOCALS:
            k = core.dyn.STATE_NAMES.index(v["name"])
            self._register(v, lambda k=k: c.continuous_states()[k])
            names.append(v["name"])
        for i, state in enumerate(core.dyn.STATE_NAMES):
            self.register_variable(Float64(
                f"der({state})", causality=Fmi3Causality.local,
                variability=Fmi3Variability.continuous, initial=Fmi3Initial.calculated,
                description=f"Time derivative of {state}",
                derivative=names.index(state), getter=lambda i=i: c.state_derivatives()[i]))
        self._extra = {vr: var.getter for vr, var in self.vars.items() if vr >= n}
        self._n_states = len(core.dyn.STATE_NAMES)

    @property
    def time(self):
        """The independent variable (pythonfmu3's ModelExchange requires the attribute)."""
        return self._core.time if self._core is not None else 0.0

    def _register(self, v, getter):
        self.register_variable(Float64(
            v["name"], causality=getattr(Fmi3Causality, v["causality"]),
            variability=getattr(Fmi3Variability, v["variability"]),
            initial=_INITIAL.get(v["causality"]), description=v["description"], getter=getter))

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
            self._error(f"{itf.MODEL_NAME}: getFloat64: unknown value reference(s) {bad} (the "
                        f"Float64 variables are 0..{len(self.vars) - 1}); call ignored")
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
                self._error(f"{itf.MODEL_NAME}: {self.vars[vr].name} is "
                            f"{'the independent variable' if vr == n else 'a local variable'} "
                            f"and cannot be set (continuous states: fmi3SetContinuousStates)")
            else:
                self._error(f"{itf.MODEL_NAME}: setFloat64: unknown value reference {vr} (the "
                            f"Float64 variables are 0..{len(self.vars) - 1}); value ignored")

    get_int32 = refuse_type("getInt32", 0)
    get_int64 = refuse_type("getInt64", 0)
    get_uint64 = refuse_type("getUInt64", 0)
    get_boolean = refuse_type("getBoolean", False)
    get_string = refuse_type("getString", "")
    set_int32 = refuse_type("setInt32")
    set_int64 = refuse_type("setInt64")
    set_uint64 = refuse_type("setUInt64")
    set_boolean = refuse_type("setBoolean")
    set_string = refuse_type("setString")

    # --------------------------------------------------------------- Model Exchange
    def get_number_of_continuous_states(self):
        return self._n_states

    def get_continuous_states(self):
        return self._core.continuous_states()

    def set_continuous_states(self, values):
        self._core.set_continuous_states(values)

    def get_continuous_state_derivatives(self):
        return self._core.state_derivatives()

    def set_time(self, time):
        self._core.set_time(time)

    _fmu_state_to_bytes = staticmethod(core.state_to_bytes)
    _fmu_state_from_bytes = staticmethod(core.state_from_bytes)
