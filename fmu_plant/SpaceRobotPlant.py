"""pythonfmu (FMI 2.0) slave class of the ``SpaceRobotPlant`` FMU: a thin adapter.

The physics lives in :mod:`fmu_plant.dynamics`, the variable table in
:mod:`fmu_plant.interface`, and everything between an FMI call and the physics
(validation, phases, held inputs, output cache, FMU state) in
:class:`fmu_plant.slave_core.PlantCore`, shared with the FMI 3.0 slave
``SpaceRobotPlant_fmi3.py`` (docs/design.md, section 11). This class only maps the
FMI 2.0 calls onto the core. Semantics (docs/design.md, section 5):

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
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from fmu_plant import interface as itf
from fmu_plant import slave_core as core
from fmu_runtime.pythonfmu_compat import (
    CoreSlave,
    VariablesAtBuild,
    drop_duplicate_paths,
    first_definition,
    missing_dependency,
    offer_direct_calls,
    refuse_type,
)

_WORDS = core.Words(real="Real", reset="fmi2Reset", set_state="setFMUstate",
                    other_types={f"{op}{t}": t for op in ("get", "set")
                                 for t in ("Integer", "Boolean", "String")})


@first_definition
class SpaceRobotPlant(VariablesAtBuild, CoreSlave, Fmi2Slave):
    author = "spacerobot"
    description = itf.MODEL_DESCRIPTION
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        drop_duplicate_paths()
        self.modelName = itf.MODEL_NAME
        self._core = None
        if core.IMPORT_ERROR is not None:
            self._error(missing_dependency(itf.MODEL_NAME, core.IMPORT_ERROR, self.resources))
            return
        self._core = c = core.PlantCore(self._error, _WORDS)
        # the value calls, mapped one to one onto the core (life cycle, step, FMU state:
        # CoreSlave); the variables are registered at the build only (VariablesAtBuild)
        self.set_real = c.set_reals
        self.get_real = c.get_reals
        offer_direct_calls(self)             # to the status shim (docs/design.md, section 9)

    def _register_variables(self):
        """The table's variables, for modelDescription.xml (VariablesAtBuild)."""
        c = self._core
        for i, v in enumerate(itf.VARIABLES):
            self.register_variable(Real(
                v["name"],
                causality=getattr(Fmi2Causality, v["causality"]),
                variability=getattr(Fmi2Variability, v["variability"]),
                description=v["description"],
                getter=(lambda i=i: c.get_reals([i])[0]),
                setter=(lambda x, i=i: c.set_reals([i], [x])),
            ))

    def _error(self, msg):
        self.log(msg, Fmi2Status.error)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._core.setup(start_time)

    get_integer = refuse_type("getInteger", 0)
    get_boolean = refuse_type("getBoolean", False)
    get_string = refuse_type("getString", "")
    set_integer = refuse_type("setInteger")
    set_boolean = refuse_type("setBoolean")
    set_string = refuse_type("setString")
    _fmu_state_to_bytes = staticmethod(core.state_to_bytes)
    _fmu_state_from_bytes = staticmethod(core.state_from_bytes)
