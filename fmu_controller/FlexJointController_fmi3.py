"""pythonfmu3 (FMI 3.0) Co-Simulation slave ``FlexJointController``: a thin adapter.

Maps the FMI 3.0 calls onto :class:`fmu_controller.slave_core.ControllerCore`, the
same core as the FMI 2.0 slave ``FlexJointController.py`` (docs/design.md,
section 11), which holds the variables of :mod:`fmu_controller.interface` and calls
the pure functions of :mod:`fmu_controller.laws`; no control equation is written here.

Value references 0..n-1 are the variables of ``interface.VARIABLES`` (as in FMI 2.0);
then ``time``, the independent variable FMI 3.0 requires. The FMI 2.0 types map to
Float64 (Real), Int32 (Integer) and Boolean. A failed doStep returns fmi3Error by itself
(``Fmi3StepResult``); the status shim does the same for every other call that logged an
error, and hands over the start time of fmi3EnterInitializationMode
(``pythonfmu_compat.START_TIME_VR``). Errors never raise (pythonfmu3 turns an exception
into fmi3Fatal): every refusal is logged with status error and the call returns normally.
"""
from pythonfmu3 import (
    Boolean,
    DefaultExperiment,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3Slave,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3Variability,
    Int32,
)

from fmu_controller import interface
from fmu_controller import slave_core as core
from fmu_runtime.pythonfmu_compat import START_TIME_VR, CoreSlave, missing_dependency, refuse_type

_TYPES = {"Real": Float64, "Integer": Int32, "Boolean": Boolean}
_WORDS = core.Words(real="Float64", integer="Int32", reset="fmi3Reset", set_state="setFMUState")
_INITIAL = {"input": None, "output": Fmi3Initial.calculated, "parameter": Fmi3Initial.exact}


class FlexJointControllerFmi3(CoreSlave, Fmi3Slave):
    """Adaptive RBF-NN + robust + VDFC controller (Zhou), FMI 3.0; see the module docstring."""

    _step_failed = Fmi3StepResult(status=Fmi3Status.error)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = interface.MODEL_NAME
        self.description = interface.MODEL_DESCRIPTION
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)
        self._core = None
        if core.IMPORT_ERROR is not None:
            self._error(missing_dependency(interface.MODEL_NAME, core.IMPORT_ERROR, self.resources,
                                           "pythonfmu3"))
            return
        self._core = c = core.ControllerCore(self._error, _WORDS)
        for vr, var in enumerate(interface.VARIABLES):
            self.register_variable(_TYPES[var["type"]](
                var["name"], causality=getattr(Fmi3Causality, var["causality"]),
                variability=getattr(Fmi3Variability, var["variability"]),
                initial=_INITIAL[var["causality"]], description=var["description"],
                getter=lambda vr=vr: c.value(vr)))
        self._time_vr = len(self.vars)
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       description="Simulation time", getter=lambda: c.time))
        # the FMI calls that map one to one onto the core
        self.get_int32, self.set_int32 = c.get_integers, c.set_integers
        self.get_boolean, self.set_boolean = c.get_booleans, c.set_booleans
        self.get_string, self.set_string = c.get_strings, c.set_strings

    def _error(self, msg):
        self._failed = True
        self.log(f"{self.instance_name}: {msg}", Fmi3Status.error)

    # --------------------------------------------------------------- values
    def get_float64(self, vrs):
        t = self._time_vr
        if t not in vrs:
            return self._core.get_reals(vrs)
        return [self._core.time if vr == t else self._core.get_reals([vr])[0] for vr in vrs]

    def set_float64(self, vrs, values):
        t = self._time_vr
        if t not in vrs and START_TIME_VR not in vrs:
            self._core.set_reals(vrs, values)
            return
        for vr, x in zip(vrs, values):
            if vr == START_TIME_VR:              # the status shim's start time (module docstring)
                self._core.setup(x, call="enterInitializationMode")
            elif vr == t:
                self._error("time is the independent variable and cannot be set")
            else:
                self._core.set_reals([vr], [x])

    get_int64 = refuse_type("getInt64", 0)
    get_uint64 = refuse_type("getUInt64", 0)
    set_int64 = refuse_type("setInt64")
    set_uint64 = refuse_type("setUInt64")
    _fmu_state_to_bytes = staticmethod(core.state_to_bytes)
    _fmu_state_from_bytes = staticmethod(core.state_from_bytes)
