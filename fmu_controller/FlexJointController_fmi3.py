"""pythonfmu3 (FMI 3.0) Co-Simulation slave ``FlexJointController``: a thin adapter.

Names the controller's core (:mod:`fmu_controller.slave_core`, the same as the FMI 2.0
slave ``FlexJointController.py``), which holds the variables of
:mod:`fmu_controller.interface` and calls the pure functions of :mod:`fmu_controller.laws`,
and the runtime's FMI 3.0 adapter (:mod:`fmu_runtime.fmi3`, docs/design.md, section 11);
no control equation is written here.

Value references 0..n-1 are the variables of ``interface.VARIABLES`` (as in FMI 2.0);
then ``time``, the independent variable FMI 3.0 requires. The FMI 2.0 types map to
Float64 (Real), Int32 (Integer) and Boolean. A failed doStep returns fmi3Error by itself
(``Fmi3StepResult``); the status shim does the same for every other call that logged an
error, and hands over the start time of fmi3EnterInitializationMode
(``pythonfmu_compat.START_TIME_VR``). Errors never raise (pythonfmu3 turns an exception
into fmi3Fatal): every refusal is logged with status error and the call returns normally.
"""
from pythonfmu3 import CoSimulation, Fmi3SlaveBase

from fmu_controller import interface, slave_core
from fmu_runtime.fmi3 import Fmi3Model


# (pythonfmu3's builder finds the class by Fmi3SlaveBase among the bases written here)
class FlexJointControllerFmi3(Fmi3Model, Fmi3SlaveBase, CoSimulation):
    """Adaptive RBF-NN + robust + VDFC controller (Zhou), FMI 3.0; see the module docstring."""

    interface, model = interface, slave_core

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
