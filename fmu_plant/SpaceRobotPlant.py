"""pythonfmu (FMI 2.0) slave class of the ``SpaceRobotPlant`` FMU: a thin adapter.

The physics lives in :mod:`fmu_plant.dynamics`, the variable table in
:mod:`fmu_plant.interface`, the plant's hooks in :mod:`fmu_plant.slave_core`, and the FMI
2.0 adapter with the life cycle in the runtime (:class:`fmu_runtime.fmi2.Fmi2Model`,
:class:`fmu_runtime.core.ModelCore`; docs/design.md, section 11): this script only names
them. Semantics (docs/design.md, section 5):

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
from fmu_plant import interface, slave_core
from fmu_runtime.fmi2 import Fmi2Model
from fmu_runtime.pythonfmu_compat import first_definition


@first_definition
class SpaceRobotPlant(Fmi2Model):
    """The plant, FMI 2.0 Co-Simulation; see the module docstring."""

    interface, model = interface, slave_core

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
