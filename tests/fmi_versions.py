"""What differs between FMI 2.0 and FMI 3.0 for the FMU-level tests written once for both.

Those tests take ``project_fmus`` (conftest.py: the plant and controller FMUs, parametrised
over FMI 2.0 and 3.0) and ``fmi``, the :class:`FmiVersion` of those FMUs. The test body
uses the names and calls of ``fmi``, so the same lines run against fmpy's FMU2Slave and
FMU3Slave; what only one version has (FMI 3.0's ``time`` variable, Float32, Model
Exchange; FMI 2.0's fmi2SetupExperiment) is guarded by ``fmi.version``.

The FMU-state calls and the typed getters/setters are spelled as fmpy spells them:
``getFMUstate``/``deSerializeFMUstate``/``getReal`` (FMI 2.0) and
``getFMUState``/``deserializeFMUState``/``getFloat64`` (FMI 3.0).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fmpy import read_model_description


@dataclass(frozen=True)
class FmiVersion:
    version: int                #: 2 or 3
    fmi_version: str            #: modelDescription's fmiVersion
    prefix: str                 #: of the C functions, as the shims name them in messages
    real: str                   #: the FMI type of a double
    integer: str                #: the FMI type of an int
    step_mode: str              #: the state after exitInitializationMode (the shims' names)
    platform: str               #: the folder under binaries/ of Linux x86-64
    tool: str                   #: the Python package the FMU runs on
    slave_suffix: str           #: of the slave script <MODEL_NAME><suffix>_<tag>.py in resources/
    resource_argument: str      #: instantiate's argument naming the resources folder
    state_flags: tuple[str, str]  #: the canGetAndSet... / canSerialize... attributes
    state_magic: bytes          #: the first bytes of a serialized state (the shim's frame)

    def type_name(self, fmi2_type: str) -> str:
        """The name in this version of the FMI 2.0 type ``fmi2_type`` (Real, Integer, Boolean,
        String)."""
        return {"Real": self.real, "Integer": self.integer}.get(fmi2_type, fmi2_type)

    def getter(self, fmu, fmi2_type: str):
        """fmpy's get<Type> of this version for the FMI 2.0 type ``fmi2_type``."""
        return getattr(fmu, "get" + self.type_name(fmi2_type))

    def setter(self, fmu, fmi2_type: str):
        """fmpy's set<Type> of this version for the FMI 2.0 type ``fmi2_type``."""
        return getattr(fmu, "set" + self.type_name(fmi2_type))

    def enter_initialization_mode(self, fmu, start_time: float = 0.0) -> None:
        """FMI 2.0: fmi2SetupExperiment(start_time), fmi2EnterInitializationMode; FMI 3.0:
        fmi3EnterInitializationMode with startTime start_time."""
        if self.version == 2:
            fmu.setupExperiment(startTime=start_time)
            fmu.enterInitializationMode()
        else:
            fmu.enterInitializationMode(startTime=start_time)

    # ------------------------------------------------------------------ FMU state
    def _state_call(self, fmu, fmi2_name: str, fmi3_name: str):
        return getattr(fmu, fmi2_name if self.version == 2 else fmi3_name)

    def get_state(self, fmu):
        return self._state_call(fmu, "getFMUstate", "getFMUState")()

    def set_state(self, fmu, state) -> None:
        self._state_call(fmu, "setFMUstate", "setFMUState")(state)

    def free_state(self, fmu, state) -> None:
        self._state_call(fmu, "freeFMUstate", "freeFMUState")(state)

    def serialize_state(self, fmu, state) -> bytes:
        return self._state_call(fmu, "serializeFMUstate", "serializeFMUState")(state)

    def deserialize_state(self, fmu, blob: bytes):
        return self._state_call(fmu, "deSerializeFMUstate", "deserializeFMUState")(blob)


FMI2 = FmiVersion(version=2, fmi_version="2.0", prefix="fmi2", real="Real", integer="Integer",
                  step_mode="StepComplete", platform="linux64", tool="pythonfmu", slave_suffix="",
                  resource_argument="fmuResourceLocation",
                  state_flags=("canGetAndSetFMUstate", "canSerializeFMUstate"),
                  state_magic=b"SRFMUST1")
FMI3 = FmiVersion(version=3, fmi_version="3.0", prefix="fmi3", real="Float64", integer="Int32",
                  step_mode="StepMode", platform="x86_64-linux", tool="pythonfmu3", slave_suffix="_fmi3",
                  resource_argument="resourcePath",
                  state_flags=("canGetAndSetFMUState", "canSerializeFMUState"),
                  state_magic=b"SRFMUST3")
VERSIONS = {2: FMI2, 3: FMI3}


def of(fmu: str | Path) -> FmiVersion:
    """The :class:`FmiVersion` of an FMU (a ``.fmu`` file or an extracted folder)."""
    return VERSIONS[int(read_model_description(str(fmu)).fmiVersion[0])]
