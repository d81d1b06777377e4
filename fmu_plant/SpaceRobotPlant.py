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
from fmu_plant.pythonfmu_compat import drop_duplicate_paths, first_definition, missing_dependency

_WORDS = core.Words(real="Real", reset="fmi2Reset", set_state="setFMUstate",
                    other_types={f"{op}{t}": t for op in ("get", "set")
                                 for t in ("Integer", "Boolean", "String")})


@first_definition
class SpaceRobotPlant(Fmi2Slave):
    author = "spacerobot"
    description = itf.MODEL_DESCRIPTION
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=20.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        drop_duplicate_paths()
        self.modelName = itf.MODEL_NAME
        if core.IMPORT_ERROR is not None:
            self._error(missing_dependency(itf.MODEL_NAME, core.IMPORT_ERROR, self.resources))
            return
        self._core = c = core.PlantCore(self._error, _WORDS)
        for i, v in enumerate(itf.VARIABLES):
            self.register_variable(Real(
                v["name"],
                causality=getattr(Fmi2Causality, v["causality"]),
                variability=getattr(Fmi2Variability, v["variability"]),
                description=v["description"],
                getter=(lambda i=i: c.get_reals([i])[0]),
                setter=(lambda x, i=i: c.set_reals([i], [x])),
            ))
        # the FMI calls, mapped one to one onto the core
        self.set_real = c.set_reals
        self.get_real = c.get_reals
        self.enter_initialization_mode = c.enter_initialization_mode
        self.exit_initialization_mode = c.exit_initialization_mode
        self.terminate = c.terminate

    def _error(self, msg):
        self.log(msg, Fmi2Status.error)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._core.setup(start_time)

    def do_step(self, current_time, step_size):
        self._core.do_step(current_time, step_size)
        return True                          # a failed step logged an error: fmi2Error

    def get_integer(self, vrs):
        self._core.no_such_type("getInteger", vrs)
        return [0] * len(vrs)

    def get_boolean(self, vrs):
        self._core.no_such_type("getBoolean", vrs)
        return [False] * len(vrs)

    def get_string(self, vrs):
        self._core.no_such_type("getString", vrs)
        return [""] * len(vrs)

    def set_integer(self, vrs, values):
        self._core.no_such_type("setInteger", vrs)

    def set_boolean(self, vrs, values):
        self._core.no_such_type("setBoolean", vrs)

    def set_string(self, vrs, values):
        self._core.no_such_type("setString", vrs)

    # -------------------------------------------------------------- FMU state
    def _get_fmu_state(self):
        return self._core.get_state()

    def _set_fmu_state(self, state):
        self._core.set_state(state)

    _fmu_state_to_bytes = staticmethod(core.state_to_bytes)
    _fmu_state_from_bytes = staticmethod(core.state_from_bytes)
