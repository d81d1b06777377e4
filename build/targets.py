"""What differs between the FMI 2.0 and the FMI 3.0 builds: one record per FMI version
(:class:`FmiTarget`, :data:`TARGETS`), and where each version's slave script and FMUs are
(docs/design.md, section 11). Every other build module takes what depends on the version
from the record; none tests the version number itself."""
from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from . import description, shim
from .common import BUILD_DIR, BuildError, load_interface, package_dir

#: Options passed to pythonfmu's ``FmuBuilder.build_FMU``.
PYTHONFMU_OPTIONS = {
    "needsExecutionTool": False,
    "canHandleVariableCommunicationStepSize": True,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
}

#: The FMI 3.0 builds (docs/design.md, section 11): pythonfmu3 (pinned in pyproject.toml),
#: the options of its ``FmuBuilder.build_FMU`` (all given explicitly: pythonfmu3 0.3.4
#: writes ``canHandleVariableCommunicationStepSize`` and ``needsCompletedIntegratorStep``
#: with the value of another option unless they are passed; the XML is rewritten anyway),
#: the capability flags of the rewritten ``<ModelExchange>`` / ``<CoSimulation>``.
PYTHONFMU3_OPTIONS = {
    "needsExecutionTool": False,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "canGetAndSetFMUState": True,
    "canSerializeFMUState": True,
    "canHandleVariableCommunicationStepSize": True,
    "needsCompletedIntegratorStep": False,
}
_FMI3_COMMON_FLAGS = ("needsExecutionTool", "canBeInstantiatedOnlyOncePerProcess",
                      "canGetAndSetFMUState", "canSerializeFMUState")
_FMI3_INTERFACE_FLAGS = {"ModelExchange": _FMI3_COMMON_FLAGS + ("needsCompletedIntegratorStep",),
                         "CoSimulation": _FMI3_COMMON_FLAGS
                         + ("canHandleVariableCommunicationStepSize",)}

#: Newest symbol versions pythonfmu 0.7.0's own library (shipped as
#: ``<MODEL_NAME>_pythonfmu.so``) needs; tests/test_fmu_portability.py checks them.
PYTHONFMU_LIBRARY_NEEDS = {"GLIBC": "2.32", "GLIBCXX": "3.4.30"}

#: The same for pythonfmu3 0.3.4's library (``<MODEL_NAME>_pythonfmu3.so``, FMI 3.0).
PYTHONFMU3_LIBRARY_NEEDS = {"GLIBC": "2.14", "GLIBCXX": "3.4.22"}


@dataclass(frozen=True)
class FmiTarget:
    """Everything the build does differently for one FMI version."""

    #: The FMI major version (2 or 3).
    version: int
    #: The Python package whose ``FmuBuilder`` writes the raw FMU, and whose library the
    #: shim loads (shipped as ``<platform>/<MODEL_NAME>_<tool>.so``).
    tool: str
    #: The folder of the FMU's binaries for 64-bit Linux.
    platform: str
    #: The slave script of a package is ``<package>/<MODEL_NAME><script_suffix>.py``.
    script_suffix: str
    #: Sub-folder of the output folder the FMUs go into ("" for the output folder itself).
    subdir: str
    #: The status a failing call returns (what the shim gives for a logged error).
    error: str
    #: The instantiate call(s), as the documentation names them.
    instantiate: str
    #: Keyword options of the tool's ``FmuBuilder.build_FMU``.
    options: dict
    #: The installed distributions whose versions go into the content digest.
    distributions: tuple
    #: Symbol versions the tool's library needs (documentation/externalDependencies.txt).
    library_needs: dict
    #: The lines of externalDependencies.txt that say which systems provide them.
    library_systems: tuple
    #: Whether a model with continuous states (``interface.STATE_LOCALS``) also gets a Model
    #: Exchange interface (pythonfmu3 writes one; pythonfmu builds Co-Simulation only).
    model_exchange: bool
    #: Whether the tool's ``sources/`` folder goes into the FMU (FMI 3.0: pythonfmu3's C++
    #: without a buildDescription.xml, not the binary the host loads).
    ships_sources: bool
    #: ``compile_shim(library, guid, runtime_package) -> library``: compile the shim.
    compile_shim: Callable
    #: ``model_description(xml, interface, guid) -> bytes``: the tool's modelDescription.xml
    #: rewritten from the interface table.
    model_description: Callable


TARGETS = {
    2: FmiTarget(
        version=2, tool="pythonfmu", platform="binaries/linux64", script_suffix="", subdir="",
        error="fmi2Error", instantiate="fmi2Instantiate", options=PYTHONFMU_OPTIONS,
        distributions=("pythonfmu",), library_needs=PYTHONFMU_LIBRARY_NEEDS,
        library_systems=(
            "     (GCC 12 or newer; e.g. Debian 12, Ubuntu 22.04+, RHEL/Alma/Rocky 10; not",
            "     Ubuntu 20.04, Debian 11 or RHEL 8/9 unless a newer libstdc++ is provided)."),
        model_exchange=False, ships_sources=True, compile_shim=shim.compile_shim,
        model_description=description.rewrite_model_description),
    3: FmiTarget(
        version=3, tool="pythonfmu3", platform="binaries/x86_64-linux", script_suffix="_fmi3",
        subdir="fmi3", error="fmi3Error", instantiate="fmi3Instantiate<Interface>",
        options=PYTHONFMU3_OPTIONS, distributions=("pythonfmu", "pythonfmu3", "fmpy"),
        library_needs=PYTHONFMU3_LIBRARY_NEEDS,
        library_systems=("     (GCC 6.1 or newer: any current Linux distribution).",),
        model_exchange=True, ships_sources=False, compile_shim=shim.compile_shim3,
        model_description=partial(description.rewrite_model_description3,
                                  capabilities={kind: {f: PYTHONFMU3_OPTIONS[f] for f in flags}
                                                for kind, flags in _FMI3_INTERFACE_FLAGS.items()})),
}

#: FMI versions the build writes; the FMUs of version 3 go into ``<out>/fmi3/`` with the
#: same model identifiers and file names as the FMI 2.0 ones (docs/design.md, section 11).
FMI_VERSIONS = tuple(TARGETS)

#: Values of the ``--fmi`` option (here and in ``spacerobot build``).
FMI_CHOICES = ("2", "3", "all")


def target(fmi_version) -> FmiTarget:
    """The record of ``fmi_version``; a :class:`BuildError` for a version not built."""
    if fmi_version not in FMI_VERSIONS:
        raise BuildError(f"FMI version {fmi_version!r} is not supported (use one of {FMI_VERSIONS})")
    return TARGETS[fmi_version]


def fmi_versions(choice: str | int) -> tuple[int, ...]:
    """The FMI versions of an ``--fmi`` value: "2" -> (2,), "3" -> (3,), "all" -> (2, 3)."""
    if str(choice) not in FMI_CHOICES:
        raise BuildError(f"--fmi {choice}: use one of {', '.join(FMI_CHOICES)}")
    return FMI_VERSIONS if str(choice) == "all" else (int(choice),)


def slave_script(package: str | os.PathLike, fmi_version: int = 2) -> Path:
    """Path of the slave script ``<package>/<MODEL_NAME><suffix>.py`` (may not exist yet).

    The suffix is empty for FMI 2.0 (pythonfmu) and ``_fmi3`` for FMI 3.0 (pythonfmu3).
    """
    suffix = target(fmi_version).script_suffix
    return package_dir(package) / f"{load_interface(package).MODEL_NAME}{suffix}.py"


def output_dir(out_dir: str | os.PathLike | None, fmi_version: int = 2) -> Path:
    """Where the FMUs of ``fmi_version`` go: ``out_dir`` (FMI 2.0) or ``out_dir/fmi3``.

    ``out_dir`` defaults to the ``build/`` directory.
    """
    subdir = target(fmi_version).subdir
    base = Path(out_dir) if out_dir is not None else BUILD_DIR
    return base / subdir if subdir else base
