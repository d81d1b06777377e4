"""pythonfmu slave ``FlexJointController``: thin FMI 2.0 co-simulation adapter of the laws.

Names the controller's core (:mod:`fmu_controller.slave_core`, shared with the FMI 3.0
slave ``FlexJointController_fmi3.py``), which holds the variables of
:mod:`fmu_controller.interface` and calls the pure functions of :mod:`fmu_controller.laws`,
and the runtime's FMI 2.0 adapter (:class:`fmu_runtime.fmi2.Fmi2Model`, docs/design.md,
section 11) that maps the FMI calls onto it; no control equation is written here.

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
from fmu_controller import interface, slave_core
from fmu_runtime.fmi2 import Fmi2Model
from fmu_runtime.pythonfmu_compat import first_definition


@first_definition
class FlexJointController(Fmi2Model):
    """Adaptive RBF-NN + robust + VDFC controller (Zhou); see the module docstring."""

    interface, model = interface, slave_core

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
