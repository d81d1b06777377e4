"""pythonfmu3 (FMI 3.0) slave class of the ``SpaceRobotPlant`` FMU: a thin adapter.

One FMU with both interfaces, Co-Simulation and Model Exchange (docs/design.md,
section 11). Everything between an FMI call and :mod:`fmu_plant.dynamics` is the plant's
core (:mod:`fmu_plant.slave_core`, the same as the FMI 2.0 slave ``SpaceRobotPlant.py``)
on the runtime's FMI 3.0 adapter (:mod:`fmu_runtime.fmi3`), which maps the calls:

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
from pythonfmu3 import CoSimulation, Fmi3SlaveBase, ModelExchange

from fmu_plant import interface, slave_core
from fmu_runtime.fmi3 import Fmi3Model, Fmi3ModelExchange


# (pythonfmu3's builder finds the class by Fmi3SlaveBase among the bases written here)
class SpaceRobotPlantFmi3(Fmi3ModelExchange, Fmi3Model, Fmi3SlaveBase, ModelExchange, CoSimulation):
    """The plant, FMI 3.0 Model Exchange and Co-Simulation; see the module docstring."""

    interface, model = interface, slave_core

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
