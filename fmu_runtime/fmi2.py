"""The FMI 2.0 (pythonfmu) adapter of every model core: a slave script is a few lines.

docs/design.md, section 11. A model's FMI 2.0 slave script only names its interface table and
its core module::

    @first_definition
    class SpaceRobotPlant(Fmi2Model):
        interface, model = interface, slave_core

        def __init__(self, **kwargs):
            super().__init__(**kwargs)

(pythonfmu's builder and its C++ look for a class of the model's name with an ``__init__`` in
the script). ``model`` is the module of the core: ``model.CORE`` its :class:`ModelCore`
subclass, ``model.IMPORT_ERROR`` the ImportError of its numerical code (None if it imported).
Everything else is here: the variables registered from the table when pythonfmu writes
modelDescription.xml (:class:`VariablesAtBuild`), every FMI call mapped onto the core
(:class:`CoreSlave`), the FMI types the model lacks refused, the FMU state serialised by
:func:`fmu_runtime.core.state_to_bytes`, and the hand-over to the status shim's direct calls.
"""
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from fmu_runtime.core import DEFAULT_EXPERIMENT, FMI2_WORDS, state_from_bytes, state_to_bytes
from fmu_runtime.pythonfmu_compat import (
    CoreSlave,
    VariablesAtBuild,
    bind_value_calls,
    drop_duplicate_paths,
    missing_dependency,
    offer_direct_calls,
)

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}
#: the FMI 2.0 value calls: (type word, the core's method suffix, a getter's value when refused)
VALUE_CALLS = (("Real", "reals", 0.0), ("Integer", "integers", 0), ("Boolean", "booleans", False),
               ("String", "strings", ""))


class Fmi2Model(VariablesAtBuild, CoreSlave, Fmi2Slave):
    """FMI 2.0 co-simulation slave of the core ``model.CORE`` and the table ``interface``."""

    interface = None       # the model's interface module (MODEL_NAME, VARIABLES, ...)
    model = None           # the module of the model's core (CORE, IMPORT_ERROR)
    default_experiment = DefaultExperiment(**DEFAULT_EXPERIMENT)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        drop_duplicate_paths()
        itf = self.interface
        self.modelName = itf.MODEL_NAME
        self.description = itf.MODEL_DESCRIPTION
        self.author = "spacerobot"
        self._core = None
        if self.model.IMPORT_ERROR is not None:
            self._error(missing_dependency(itf.MODEL_NAME, self.model.IMPORT_ERROR,
                                           self.resources))
            return
        self._core = self.model.CORE(self._error, FMI2_WORDS)
        bind_value_calls(self, self._core, VALUE_CALLS)
        offer_direct_calls(self)             # to the status shim (docs/design.md, section 9)

    def _register_variables(self):
        """The table's variables, for modelDescription.xml (VariablesAtBuild)."""
        c = self._core
        for vr, var in enumerate(self.interface.VARIABLES):
            self.register_variable(_TYPES[var.get("type", "Real")](
                var["name"], causality=getattr(Fmi2Causality, var["causality"]),
                variability=getattr(Fmi2Variability, var["variability"]),
                description=var["description"], getter=lambda vr=vr: c.value(vr)))

    def _error(self, msg):
        self.log(msg, Fmi2Status.error)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._core.setup(start_time)

    _fmu_state_to_bytes = staticmethod(state_to_bytes)
    _fmu_state_from_bytes = staticmethod(state_from_bytes)
