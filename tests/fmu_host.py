"""The tests' one FMU host: an fmpy FMU2Slave (FMI 2.0), FMU3Slave or FMU3Model (FMI 3.0
Co-Simulation / Model Exchange) with a recording logger.

``FmuHost(fmu)`` instantiates an FMU from a ``.fmu`` file (extracted into
``unzip_dir`` unless that already holds an extracted FMU, or into a temporary
folder removed by ``close``) or from an already extracted folder. Every message the FMU logs is kept twice: in
``messages`` as ``(status, message)`` and in ``records`` as
``(status, category, message)``. Values are set and read by variable name, with
the FMI type taken from the modelDescription.

The callbacks are fmpy's ``calloc``/``free`` and a logger of our own. There is no
``fmpy.logging.addLoggerProxy`` here: it keeps the logger in a C global that
would dangle after this instance and crash later users of fmpy's default
callbacks. So the logger sees the message as sent: a printf format.

Scripts that run in a child process (the tests that could take the host down)
use plain fmpy on purpose and do not import this module.
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Error,
)
from fmpy.fmi3 import FMU3Model, FMU3Slave

_SETTERS = {"Real": ("setReal", float), "Integer": ("setInteger", int),
            "Enumeration": ("setInteger", int), "Boolean": ("setBoolean", bool),
            "String": ("setString", str), "Float64": ("setFloat64", float),
            "Int32": ("setInt32", int)}
_GETTERS = {"Real": "getReal", "Integer": "getInteger", "Enumeration": "getInteger",
            "Boolean": "getBoolean", "String": "getString", "Float64": "getFloat64",
            "Int32": "getInt32"}
#: fmi2Error and fmi3Error are both 3.
FMI_ERROR = fmi2Error


class FmuHost:
    """One FMU instance, instantiated (unless ``instantiate=False``), logging to lists.

    FMI 2.0 FMUs run as FMU2Slave; FMI 3.0 FMUs as FMU3Slave, or as FMU3Model with
    ``model_exchange=True``.
    """

    def __init__(self, fmu, unzip_dir=None, name: str = "x", *, guid: str | None = None,
                 logging_on: bool = False, instantiate: bool = True, model_exchange: bool = False):
        fmu = Path(fmu)
        self._own_dir = None
        if fmu.is_dir():
            self.dir = str(fmu)
        elif unzip_dir is None:
            self._own_dir = tempfile.mkdtemp(prefix="fmu_host_")
            self.dir = extract(str(fmu), self._own_dir)
        else:
            if not (Path(unzip_dir) / "modelDescription.xml").exists():
                extract(str(fmu), str(unzip_dir))
            self.dir = str(unzip_dir)
        self.md = read_model_description(self.dir)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.type = {v.name: v.type for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        self.records: list[tuple[int, str, str]] = []
        self._logging_on = logging_on
        self._instantiated = False
        self.fmi_version = int(self.md.fmiVersion[0])
        if self.fmi_version == 3:
            kind = FMU3Model if model_exchange else FMU3Slave
            ident = (self.md.modelExchange if model_exchange else self.md.coSimulation).modelIdentifier
            self.fmu = kind(guid=guid or self.md.guid, unzipDirectory=self.dir, modelIdentifier=ident,
                            instanceName=name)
            if instantiate:
                self.instantiate()
            return
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(self._log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._cb = cb                      # keep the ctypes callbacks alive with the instance
        self.fmu = FMU2Slave(guid=guid or self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)
        if instantiate:
            self.instantiate()

    def _log(self, env, instance, status, category, message):
        text = message.decode("utf-8", "replace")
        self.messages.append((status, text))
        self.records.append((status, (category or b"").decode("utf-8", "replace"), text))

    def _log3(self, env, status, category, message):
        text = (message or b"").decode("utf-8", "replace")
        self.messages.append((status, text))
        self.records.append((status, (category or b"").decode("utf-8", "replace"), text))

    # ------------------------------------------------------------------ life cycle
    def instantiate(self) -> FmuHost:
        if self.fmi_version == 3:
            self.fmu.instantiate(loggingOn=self._logging_on, logMessage=self._log3)
        else:
            self.fmu.instantiate(callbacks=self._cb, loggingOn=self._logging_on)
        self._instantiated = True
        return self

    def enter_init(self, t0: float = 0.0, **params) -> FmuHost:
        """setupExperiment(t0), enterInitializationMode (FMI 3.0: with startTime t0), then one
        set call per parameter."""
        if self.fmi_version == 3:
            self.fmu.enterInitializationMode(startTime=t0)
        else:
            self.fmu.setupExperiment(startTime=t0)
            self.fmu.enterInitializationMode()
        self._in_init = True
        for name, value in params.items():
            self.set(**{name: value})
        return self

    def init(self, t0: float = 0.0, **params) -> FmuHost:
        """Initialise (entering initialisation mode first unless ``enter_init`` did) and exit it."""
        if not getattr(self, "_in_init", False):
            self.enter_init(t0, **params)
        else:
            for name, value in params.items():
                self.set(**{name: value})
        self.fmu.exitInitializationMode()
        self._in_init = False
        return self

    def step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self, terminate: bool = True) -> None:
        """terminate (unless ``terminate=False``) and freeInstance; idempotent."""
        if self._instantiated:
            self._instantiated = False
            try:
                if terminate:
                    self.fmu.terminate()
            finally:
                self.fmu.freeInstance()
        if self._own_dir is not None:
            shutil.rmtree(self._own_dir, ignore_errors=True)
            self._own_dir = None

    def __enter__(self) -> FmuHost:
        return self

    def __exit__(self, *exc) -> None:
        self.close(terminate=False)

    # ------------------------------------------------------------------ values by name
    def set_values(self, names, values) -> None:
        """Set ``names`` to ``values``: one fmi2Set<Type> call per FMI type, in order."""
        by_type: dict[str, tuple[list, list]] = {}
        for name, value in zip(names, values):
            setter, convert = _SETTERS[self.type[name]]
            vrs, vals = by_type.setdefault(setter, ([], []))
            vrs.append(self.vr[name])
            vals.append(convert(value))
        for setter, (vrs, vals) in by_type.items():
            getattr(self.fmu, setter)(vrs, vals)

    def set(self, **values) -> None:
        self.set_values(list(values), list(values.values()))

    def get(self, *names) -> list:
        """The values of ``names`` in that order (one fmi2Get<Type> call per FMI type)."""
        by_type: dict[str, list[str]] = {}
        for name in names:
            by_type.setdefault(_GETTERS[self.type[name]], []).append(name)
        got = {}
        for getter, group in by_type.items():
            got.update(zip(group, getattr(self.fmu, getter)([self.vr[n] for n in group])))
        return [got[n] for n in names]

    def value(self, name: str):
        return self.get(name)[0]

    def named(self, *names) -> dict:
        return dict(zip(names, self.get(*names)))

    # ------------------------------------------------------------------ errors
    def errors(self, since: int = 0) -> list[str]:
        """The fmi2Error / fmi3Error messages logged since message number ``since``."""
        return [m for s, m in self.messages[since:] if s == FMI_ERROR]

    def error(self, call, *args, **kwargs) -> str:
        """Call ``call(*args, **kwargs)``, expect fmi2Error / fmi3Error; return the error
        messages it logged."""
        n = len(self.messages)
        with pytest.raises(FMICallException) as info:
            call(*args, **kwargs)
        assert info.value.status == FMI_ERROR, info.value
        new = self.errors(n)
        assert new, "fmiError without a message"
        return " ".join(new)
