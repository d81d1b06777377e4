"""pythonfmu slave ``FlexJointController``: thin FMI 2.0 co-simulation adapter of the laws.

Only maps the FMI 2.0 calls onto :class:`fmu_controller.slave_core.ControllerCore`
(shared with the FMI 3.0 slave ``FlexJointController_fmi3.py``, docs/design.md,
section 11), which holds the variables of :mod:`fmu_controller.interface` and calls
the pure functions of :mod:`fmu_controller.laws`; no control equation is written here.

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
from pythonfmu import Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from fmu_controller import interface
from fmu_controller import slave_core as core
from fmu_runtime.pythonfmu_compat import (
    CoreSlave,
    VariablesAtBuild,
    drop_duplicate_paths,
    first_definition,
    missing_dependency,
    offer_direct_calls,
)

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}
_WORDS = core.Words(real="Real", integer="Integer", reset="fmi2Reset", set_state="setFMUstate")


@first_definition
class FlexJointController(VariablesAtBuild, CoreSlave, Fmi2Slave):
    """Adaptive RBF-NN + robust + VDFC controller (Zhou); see the module docstring."""

    description = interface.MODEL_DESCRIPTION
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        drop_duplicate_paths()
        self.modelName = interface.MODEL_NAME
        if core.IMPORT_ERROR is not None:
            self.log(missing_dependency(interface.MODEL_NAME, core.IMPORT_ERROR, self.resources),
                     Fmi2Status.error)
            return
        self._core = c = core.ControllerCore(self._error, _WORDS)
        # the FMI calls, mapped one to one onto the core; the variables are registered at
        # the build only (VariablesAtBuild)
        self.get_real, self.set_real = c.get_reals, c.set_reals
        self.get_integer, self.set_integer = c.get_integers, c.set_integers
        self.get_boolean, self.set_boolean = c.get_booleans, c.set_booleans
        self.get_string, self.set_string = c.get_strings, c.set_strings
        offer_direct_calls(self)             # to the status shim (docs/design.md, section 9)

    def _register_variables(self):
        """The table's variables, for modelDescription.xml (VariablesAtBuild)."""
        c = self._core
        for vr, var in enumerate(interface.VARIABLES):
            self.register_variable(_TYPES[var["type"]](
                var["name"], causality=getattr(Fmi2Causality, var["causality"]),
                variability=getattr(Fmi2Variability, var["variability"]),
                description=var["description"], getter=lambda vr=vr: c.value(vr)))

    def _error(self, msg):
        self.log(f"{self.instance_name}: {msg}", Fmi2Status.error)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._core.setup(start_time)

    _fmu_state_to_bytes = staticmethod(core.state_to_bytes)
    _fmu_state_from_bytes = staticmethod(core.state_from_bytes)
