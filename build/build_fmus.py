"""Build the ``SpaceRobotPlant`` and ``FlexJointController`` FMUs (docs/design.md, section 4).

Usage::

    python build/build_fmus.py [--out DIR] [--only plant|controller] [--no-shim] [--fmi 2|3|all]

or from Python ``from spacerobot_build.build_fmus import build_all, build_fmu``.
The FMUs land in ``build/`` unless another directory is given; the FMI 3.0 ones
(``--fmi 3``: pythonfmu3, slave scripts ``<MODEL_NAME>_fmi3.py``, the FMI 3.0 status shim
``build/fmi3_status_shim.c``) in its ``fmi3`` sub-folder. The steps below are those of
FMI 2.0; docs/design.md, section 11 says what differs for FMI 3.0.

Per FMU package ``<pkg>`` (``fmu_plant``, ``fmu_controller``, or any directory
laid out the same way) the build

1. checks the interface table ``<pkg>/interface.py`` (``MODEL_NAME``,
   ``MODEL_DESCRIPTION``, ``VARIABLES``): every variable needs a description,
   a legal causality/variability/type, a start value if it is an input or a
   parameter, a known unit if it is a Real (see :func:`parse_unit`), and every
   output needs ``depends_on`` naming inputs;
2. gives the build its own Python names, so that two builds (another
   release, another default) can run side by side in one process although
   pythonfmu shares ``sys.modules`` between all instances: a SHA-256 of the
   build inputs (every file of ``<pkg>``, this script, the shim source, the
   pythonfmu version and the build options; see :func:`content_digest`)
   names the package ``<pkg>_<tag>`` and the slave module
   ``<MODEL_NAME>_<tag>`` (``tag``: its first 12 hex digits), and gives the
   GUID (a UUID5 of the whole digest): same sources and options, same GUID.
   The sources are copied into a staging folder with every Python name token
   ``<pkg>`` rewritten to ``<pkg>_<tag>`` (imports, not strings or comments);
3. runs pythonfmu's ``FmuBuilder.build_FMU`` on the staged slave script
   in a child process (so the build never imports slave code into the
   caller), bundling only the staged package;
4. rewrites modelDescription.xml from the table, so that
   ``fmpy.validation.validate_fmu`` reports no problem: units and
   ``UnitDefinitions`` (SI base-unit exponents), descriptions, parameters
   ``fixed``/``tunable`` with ``initial="exact"``, outputs
   ``initial="calculated"``, ``DefaultExperiment`` (0 to 20 s, step 1e-3 s),
   ``ModelStructure/Outputs`` with the direct dependencies from ``depends_on``,
   and ``ModelStructure/InitialUnknowns`` listing every output (dependencies:
   its ``depends_on`` inputs and all parameters). The variable names, order,
   types, causalities and start values registered by the slave class must
   agree with the table, otherwise the build fails;
5. installs the FMI status shim (``build/fmi2_status_shim.c``, compiled with
   the C compiler ``$CC``, default ``cc``, with the GUID compiled in: it
   refuses another) as ``binaries/linux64/<MODEL_NAME>.so`` and ships
   pythonfmu's own library beside it as
   ``binaries/linux64/<MODEL_NAME>_pythonfmu.so``; drops ``__pycache__``,
   ``*.pyc`` and hidden files from the archive;
6. states what the FMU needs and what it is: ``resources/requirements.txt``
   (:data:`RUNTIME_REQUIREMENTS`, read by ``pythonfmu deploy``),
   ``documentation/externalDependencies.txt`` (Python, numpy, platform,
   the environment of a C host) and ``documentation/index.html`` generated
   from the interface table (``MODEL_DESCRIPTION``, every variable, the
   optional ``EQUATIONS`` of ``interface.py``: ``(number, formula)`` pairs of
   the paper's equations the descriptions cite, and an example);
7. writes every archive entry as a regular file with mode 0644 (0755 for
   shared libraries), so the FMU unzipped by one user runs for another.

Error convention for slave code (follow it in every Fmi2Slave of this project)
-------------------------------------------------------------------------------
pythonfmu 0.7.0 turns any Python exception into ``fmi2Fatal`` (after which FMI
allows no further use of the instance); ``do_step`` returning False gives
``fmi2Discard``. Python code cannot return ``fmi2Error`` by itself. With the shim:

* To fail an FMI call with ``fmi2Error``, call
  ``self.log(message, Fmi2Status.error)`` and return normally. The host gets
  ``fmi2Error`` from that call and the message, even when it instantiated
  the FMU with logging off, and the instance stays usable.
* In a setter (bad input or parameter value): log the error and ignore the
  value, so that the instance continues as if the call had not happened.
* In ``do_step``: log the error and return (True or False; either gives
  ``fmi2Error``). Leave the state as it was before the step.
* Parameters are checked in ``exit_initialization_mode`` (log an error there).
* Never raise from slave code: raising is fatal in pythonfmu.
* Import the status enum as ``from pythonfmu.enums import Fmi2Status``
  (pythonfmu 0.7.0 does not export it from the top-level package).
* ``Fmi2Status.warning`` messages always reach the host too; ``ok`` messages
  only when the host turned logging on.
* The FMUs declare ``canGetAndSetFMUstate``/``canSerializeFMUstate``. The
  default ``Fmi2Slave._get_fmu_state`` saves the registered variables only: a
  slave with more state must return it too (a JSON-serializable dict; keys
  that are not variable names are restored with ``setattr``).

An error logged while the slave is constructed (in ``__init__``, e.g. a missing
numpy) makes ``fmi2Instantiate`` return NULL; one logged while no other FMI call
is running is delivered with, and fails, the next call that reaches Python. Without the shim
(``--no-shim``) logged errors are only messages: the calls return ``fmi2OK``, and
``fmi2Instantiate`` checks nothing (any GUID is accepted; pythonfmu crashes the
host on most legal resource URIs, see ``build/fmi2_status_shim.c``).
The shim exists for linux64 only; pythonfmu's win64 library is shipped as it is.
"""
from __future__ import annotations

import argparse
import hashlib
import html
import importlib.metadata
import importlib.util
import io
import json
import math
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import tokenize
import uuid
import warnings
import zipfile
from pathlib import Path
from types import ModuleType
from xml.etree import ElementTree as ET

import fmpy

BUILD_DIR = Path(__file__).resolve().parent
REPO_ROOT = BUILD_DIR.parent
SHIM_SOURCE = BUILD_DIR / "fmi2_status_shim.c"
#: The FMI 3.0 status shim's hand-written C; its plain forwarders are generated at build
#: time from fmpy's fmi3FunctionTypes.h (:func:`fmi3_forwarders`), never stored.
SHIM3_SOURCE = BUILD_DIR / "fmi3_status_shim.c"
#: C that both shims include (the parts that do not depend on the FMI version).
SHIM_COMMON = BUILD_DIR / "shim_common.h"

#: FMU packages of the project, by the short names of the ``--only`` option.
PACKAGES = {"plant": "fmu_plant", "controller": "fmu_controller"}

#: The runtime package staged into every FMU beside its model package (docs/design.md,
#: section 9): the life cycle, the pythonfmu work-arounds, the kernels' loading.
RUNTIME_DIR = REPO_ROOT / "fmu_runtime"

#: Attributes of the ``DefaultExperiment`` element of every FMU.
DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 20.0, "stepSize": 1e-3}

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

#: FMI versions the build writes; the FMUs of version 3 go into ``<out>/fmi3/`` with the
#: same model identifiers and file names as the FMI 2.0 ones (docs/design.md, section 11).
FMI_VERSIONS = (2, 3)
_SUBDIR = {2: "", 3: "fmi3"}
#: Slave script of each version: ``<package>/<MODEL_NAME><suffix>.py``.
_SCRIPT_SUFFIX = {2: "", 3: "_fmi3"}
_TOOL = {2: "pythonfmu", 3: "pythonfmu3"}
_PLATFORM = {2: "binaries/linux64", 3: "binaries/x86_64-linux"}

#: Exponent attributes of the FMI 2.0 ``BaseUnit`` element, in schema order.
BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

#: Unit symbols known to :func:`parse_unit`, as exponents of ``BASE_UNITS``
#: (coherent SI units only: ``factor`` is always 1, no prefixes).
UNIT_SYMBOLS = {
    "kg": {"kg": 1},
    "m": {"m": 1},
    "s": {"s": 1},
    "A": {"A": 1},
    "K": {"K": 1},
    "mol": {"mol": 1},
    "cd": {"cd": 1},
    "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "Hz": {"s": -1},
}

_CAUSALITIES = ("input", "output", "parameter")
_TYPES = ("Real", "Integer", "Boolean")
_UNIT_FACTOR = re.compile(r"([A-Za-z]+)(-?[0-9]+)?")

#: What the FMUs' Python code imports beyond the standard library and the
#: pythonfmu package they bundle (pip requirement lines, the same as the
#: project's ``numpy`` dependency in pyproject.toml): ``resources/requirements.txt``.
RUNTIME_REQUIREMENTS = ("numpy>=1.24",)

#: Python versions the FMUs' code supports (pyproject.toml ``requires-python``).
PYTHON_REQUIREMENT = ">=3.10"

#: Newest symbol versions pythonfmu 0.7.0's own library (shipped as
#: ``<MODEL_NAME>_pythonfmu.so``) needs; tests/test_fmu_portability.py checks them.
PYTHONFMU_LIBRARY_NEEDS = {"GLIBC": "2.32", "GLIBCXX": "3.4.30"}

#: The same for pythonfmu3 0.3.4's library (``<MODEL_NAME>_pythonfmu3.so``, FMI 3.0).
PYTHONFMU3_LIBRARY_NEEDS = {"GLIBC": "2.14", "GLIBCXX": "3.4.22"}

#: Namespace of the UUID5 GUIDs (fixed: changing it changes every GUID).
GUID_NAMESPACE = uuid.UUID("6f1c2f0e-3a5b-5d7e-9c1a-2b4d6e8f0a1c")

_TAG_LENGTH = 12
_LIBRARY_SUFFIXES = (".so", ".dll", ".dylib")

# Run in a child process: pythonfmu imports the slave script (and with it the
# FMU package) into the interpreter that builds, and caches it there.
_PYTHONFMU_STEP = """\
import importlib, json, sys
tool, script, dest, projects, options = sys.argv[1:]
FmuBuilder = importlib.import_module(tool).FmuBuilder
FmuBuilder.build_FMU(script_file=script, dest=dest, project_files=json.loads(projects),
                     **json.loads(options))
"""


class BuildError(RuntimeError):
    """The FMU cannot be built; the message says why."""


def parse_unit(unit: str) -> dict[str, int]:
    """Return the SI base-unit exponents of a unit string (zero ones omitted).

    Grammar: ``"1"`` (dimensionless), or ``numerator[/denominator]`` where each
    side is ``"1"`` or factors joined by ``"."``, a factor being a symbol of
    :data:`UNIT_SYMBOLS` with an optional integer exponent: ``"N.m.s/rad"``,
    ``"kg.m2/s"``, ``"rad/s2"``, ``"1/s"``. Raises :class:`BuildError` naming
    the unit if it does not follow the grammar or uses an unknown symbol.
    """
    exponents = dict.fromkeys(BASE_UNITS, 0)
    parts = unit.split("/") if isinstance(unit, str) else []
    if not 1 <= len(parts) <= 2:
        raise BuildError(f"malformed unit {unit!r} (use e.g. 'N.m.s/rad', '1/s' or '1')")
    for sign, part in zip((1, -1), parts):
        if part == "1":
            continue
        for factor in part.split("."):
            match = _UNIT_FACTOR.fullmatch(factor)
            if match is None or match.group(1) not in UNIT_SYMBOLS:
                raise BuildError(
                    f"unknown unit {unit!r}: cannot read {factor!r}; known symbols: "
                    f"{', '.join(UNIT_SYMBOLS)} (with integer exponents, '.' and one '/')")
            power = int(match.group(2) or 1)
            for base, exponent in UNIT_SYMBOLS[match.group(1)].items():
                exponents[base] += sign * power * exponent
    return {base: e for base, e in exponents.items() if e != 0}


def package_dir(package: str | os.PathLike) -> Path:
    """Directory of an FMU package: a path, or a package name in the repository."""
    if isinstance(package, os.PathLike) or "/" in package or os.sep in package:
        return Path(package).resolve()
    return REPO_ROOT / package


def load_interface(package: str | os.PathLike) -> ModuleType:
    """Load ``<package>/interface.py`` by path (it is pure data)."""
    path = package_dir(package) / "interface.py"
    if not path.is_file():
        raise BuildError(f"{path} does not exist")
    spec = importlib.util.spec_from_file_location(f"_interface_of_{path.parent.name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def slave_script(package: str | os.PathLike, fmi_version: int = 2) -> Path:
    """Path of the slave script ``<package>/<MODEL_NAME><suffix>.py`` (may not exist yet).

    The suffix is empty for FMI 2.0 (pythonfmu) and ``_fmi3`` for FMI 3.0 (pythonfmu3).
    """
    _check_version(fmi_version)
    name = load_interface(package).MODEL_NAME
    return package_dir(package) / f"{name}{_SCRIPT_SUFFIX[fmi_version]}.py"


def output_dir(out_dir: str | os.PathLike | None, fmi_version: int = 2) -> Path:
    """Where the FMUs of ``fmi_version`` go: ``out_dir`` (FMI 2.0) or ``out_dir/fmi3``.

    ``out_dir`` defaults to the ``build/`` directory.
    """
    _check_version(fmi_version)
    base = Path(out_dir) if out_dir is not None else BUILD_DIR
    return base / _SUBDIR[fmi_version] if _SUBDIR[fmi_version] else base


#: Values of the ``--fmi`` option (here and in ``spacerobot build``).
FMI_CHOICES = ("2", "3", "all")


def fmi_versions(choice: str | int) -> tuple[int, ...]:
    """The FMI versions of an ``--fmi`` value: "2" -> (2,), "3" -> (3,), "all" -> (2, 3)."""
    if str(choice) not in FMI_CHOICES:
        raise BuildError(f"--fmi {choice}: use one of {', '.join(FMI_CHOICES)}")
    return FMI_VERSIONS if str(choice) == "all" else (int(choice),)


def _check_version(fmi_version) -> None:
    if fmi_version not in FMI_VERSIONS:
        raise BuildError(f"FMI version {fmi_version!r} is not supported (use one of {FMI_VERSIONS})")


def build_fmu(package: str | os.PathLike, out_dir: str | os.PathLike | None = None,
              *, shim: bool = True, fmi_version: int = 2) -> Path:
    """Build the FMU of one package and return the path of ``<MODEL_NAME>.fmu``.

    ``package`` is a package name of this repository (``"fmu_plant"``) or the
    path of a package directory laid out the same way. The FMU goes into
    :func:`output_dir` of ``out_dir`` (default: the ``build/`` directory; FMI 3.0:
    its ``fmi3`` sub-folder). ``shim=False`` ships the tool's binary alone
    (logged errors then do not turn into ``fmi2Error`` / ``fmi3Error``) and warns about it.
    ``fmi_version`` 2 builds with pythonfmu from ``<MODEL_NAME>.py``, 3 with pythonfmu3
    from ``<MODEL_NAME>_fmi3.py`` (docs/design.md, section 11).
    """
    _check_version(fmi_version)
    pkg_dir = package_dir(package)
    interface = load_interface(pkg_dir)
    _check_table(interface, pkg_dir.name)
    model_name = interface.MODEL_NAME
    script = slave_script(pkg_dir, fmi_version)
    if not script.is_file():
        raise BuildError(f"slave script {script} does not exist")
    out_dir = output_dir(out_dir, fmi_version)
    out_dir.mkdir(parents=True, exist_ok=True)
    error = "fmi2Error" if fmi_version == 2 else "fmi3Error"
    if not shim:
        warnings.warn(f"{model_name}: built without the FMI status shim; errors logged by "
                      f"the slave will not make FMI calls return {error}", stacklevel=2)

    digest = content_digest(pkg_dir, shim=shim, fmi_version=fmi_version)
    tag, guid = digest[:_TAG_LENGTH], str(uuid.uuid5(GUID_NAMESPACE, digest))
    with tempfile.TemporaryDirectory(prefix=f"build_{model_name}_") as tmp:
        tmp = Path(tmp)
        shim_library = None
        if shim and fmi_version == 2:
            shim_library = _compile_shim(tmp / f"{model_name}.so", guid,
                                         _staged_name(RUNTIME_DIR, tag))
        staged_script, staged_pkg, staged_runtime = _stage(pkg_dir, script, tag, tmp / "stage")
        _build_kernel(pkg_dir, staged_pkg)
        raw_fmu = _run_pythonfmu(staged_script, [staged_pkg, staged_runtime], tmp, fmi_version)
        with zipfile.ZipFile(raw_fmu) as raw:
            rewrite = (_rewrite_model_description if fmi_version == 2
                       else _rewrite_model_description3)
            model_description = rewrite(raw.read("modelDescription.xml"), interface, guid)
        if shim and fmi_version != 2:     # Model Exchange as the modelDescription declares
            shim_library = _compile_shim3(tmp / f"{model_name}.so", guid,
                                          b"<ModelExchange" in model_description)
        extra = {
            "resources/requirements.txt": "".join(f"{r}\n" for r in RUNTIME_REQUIREMENTS),
            "documentation/externalDependencies.txt": external_dependencies(
                model_name, shim, fmi_version),
            "documentation/index.html": documentation_html(interface, guid, fmi_version),
        }
        target = out_dir / f"{model_name}.fmu"
        partial = out_dir / f".{model_name}.fmu.partial"
        try:
            _write_fmu(raw_fmu, partial, model_name, model_description, shim_library,
                       extra, fmi_version)
            os.replace(partial, target)
        finally:
            partial.unlink(missing_ok=True)
    return target


def build_all(out_dir: str | os.PathLike | None = None, *, shim: bool = True,
              fmi_version: int = 2) -> list[Path]:
    """Build the plant and controller FMUs of one FMI version; see :func:`build_fmu`."""
    return [build_fmu(package, out_dir, shim=shim, fmi_version=fmi_version)
            for package in PACKAGES.values()]


def _check_table(interface: ModuleType, pkg: str) -> None:
    """Fail with a message naming the culprit if the interface table is unusable."""
    for attr in ("MODEL_NAME", "MODEL_DESCRIPTION", "VARIABLES"):
        if not getattr(interface, attr, None):
            raise BuildError(f"{pkg}/interface.py: {attr} is missing or empty")
    names = [var.get("name") for var in interface.VARIABLES]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise BuildError(f"{pkg}/interface.py: duplicate variable names {duplicates}")
    inputs = {var["name"] for var in interface.VARIABLES if var.get("causality") == "input"}

    for var in interface.VARIABLES:
        where = f"{pkg}/interface.py: variable {var.get('name')!r}"
        causality, vtype = var.get("causality"), var.get("type")
        variability = var.get("variability")
        if causality not in _CAUSALITIES:
            raise BuildError(f"{where}: causality must be one of {_CAUSALITIES}")
        if vtype not in _TYPES:
            raise BuildError(f"{where}: type must be one of {_TYPES}")
        if not isinstance(var.get("description"), str) or not var["description"].strip():
            raise BuildError(f"{where} has no description")
        if causality == "parameter":
            allowed = ("fixed", "tunable")
        else:
            allowed = ("continuous", "discrete") if vtype == "Real" else ("discrete",)
        if variability not in allowed:
            raise BuildError(f"{where}: variability {variability!r} not allowed for a "
                             f"{vtype} {causality} (use one of {allowed})")
        if causality != "output":
            start = var.get("start")
            if start is None or (vtype == "Real" and not math.isfinite(start)):
                raise BuildError(f"{where}: an {causality} needs a finite start value")
        else:
            depends_on = var.get("depends_on")
            if not isinstance(depends_on, (tuple, list)) or not set(depends_on) <= inputs:
                raise BuildError(f"{where}: depends_on must be a tuple of input names, "
                                 f"not {depends_on!r}")
        if vtype == "Real":
            if "unit" not in var:
                raise BuildError(f"{where} has no unit")
            try:
                parse_unit(var["unit"])
            except BuildError as exc:
                raise BuildError(f"{where}: {exc}") from None


def _run_pythonfmu(script: Path, projects: list[Path], tmp: Path, fmi_version: int = 2) -> Path:
    """Run pythonfmu's (FMI 3.0: pythonfmu3's) builder on the slave script, bundling the
    staged packages ``projects`` (model and runtime, in one folder); return its FMU."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    # The slave imports its packages by name (e.g. ``from fmu_plant import ...``).
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(projects[0].parent),
                                                      env.get("PYTHONPATH")]))
    dest = tmp / "pythonfmu"
    options = PYTHONFMU_OPTIONS if fmi_version == 2 else PYTHONFMU3_OPTIONS
    proc = subprocess.run(
        [sys.executable, "-c", _PYTHONFMU_STEP, _TOOL[fmi_version], str(script), str(dest),
         json.dumps([str(p) for p in projects]), json.dumps(options)],
        cwd=tmp, env=env, capture_output=True, text=True)
    fmus = list(dest.glob("*.fmu"))
    if proc.returncode != 0 or len(fmus) != 1:
        raise BuildError(f"{_TOOL[fmi_version]} failed to build {script.name}:\n"
                         f"{proc.stderr.strip()}")
    return fmus[0]


#: Optimisation of the status shims: forwarding glue with a few checks per call, where
#: -O1 compiles in about half the time of -O2 and runs as fast (README, Performance).
SHIM_OPT = ("-O1",)


def shim_compile_command(library: Path, guid: str, package: str, extra_flags=(),
                         states_dir: Path | None = None) -> list[str]:
    """The command that compiles the FMI status shim for an FMU of GUID ``guid``.

    ``package`` is the FMU's (staged) Python package; the shim's direct calls take the
    slave from its ``pythonfmu_compat`` (docs/design.md, section 9). ``states_dir`` gets
    the generated ``fmi2_states.h`` (:func:`write_state_table_header`) and
    ``fmi2_forwarders.h`` (:func:`fmi2_forwarders`; default: beside ``library``).
    """
    compiler = shlex.split(os.environ.get("CC", "cc"))
    headers = Path(fmpy.__file__).parent / "c-code"  # the official FMI 2.0 headers
    states_dir = write_state_table_header(2, states_dir or Path(library).parent)
    (states_dir / "fmi2_forwarders.h").write_text(
        fmi2_forwarders((headers / "fmi2FunctionTypes.h").read_text(encoding="utf-8")),
        encoding="utf-8")
    return [*compiler, "-shared", "-fPIC", *SHIM_OPT, "-fvisibility=hidden", *extra_flags,
            f"-I{headers}", f"-I{states_dir}", f"-DSHIM_MODEL_GUID={json.dumps(guid)}",
            f"-DSHIM_PY_MODULE={json.dumps(package + '.pythonfmu_compat')}",
            "-o", str(library), str(SHIM_SOURCE), "-ldl", "-pthread"]


def _compile_shim(library: Path, guid: str, package: str) -> Path:
    """Compile the FMI status shim into ``library`` and return that path."""
    return _run_compiler(shim_compile_command(library, guid, package))


def _run_compiler(command: list[str]) -> Path:
    """Run a shim compile command (its ``-o`` target is returned); clear errors otherwise."""
    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")):
        raise BuildError(f"the FMI status shim is only built for linux64, not "
                         f"{sys.platform}/{platform.machine()}; use --no-shim")
    if not command[0] or shutil.which(command[0]) is None:
        raise BuildError(
            f"no C compiler found ({command[0] or 'CC is empty'}): the FMI status "
            "shim needs one (e.g. 'apt-get install gcc', or set CC); or build with "
            "--no-shim, at the price of fmi2OK/fmi3OK instead of fmi2Error/fmi3Error for bad inputs")
    proc = subprocess.run(command, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"compiling the FMI status shim failed ({shlex.join(command)}):\n"
                         f"{proc.stderr.strip()}")
    return Path(command[command.index("-o") + 1])


def _fmi_states() -> ModuleType:
    """fmu_runtime/fmi_states.py, the FMI state table (loaded from its file)."""
    name = "spacerobot_build._fmi_states"
    spec = importlib.util.spec_from_file_location(name, RUNTIME_DIR / "fmi_states.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module          # (dataclasses look their module up there)
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[name]
    return module


def state_table_header(fmi_version: int) -> str:
    """C of the FMI state table of ``fmi_version`` (fmu_runtime/fmi_states.py) for its shim.

    Per state a bit ``SHIM_STATE_<state>`` and the names ``shim_state_names``; per function
    and instance kind (FMI 2.0: ``CS``; FMI 3.0: ``CS`` and ``ME``) the mask of its allowed
    states ``SHIM_MASK_<function>_<kind>``, the state after success ``SHIM_TO_...`` (0:
    unchanged, -1: the restored FMU state's) and ``SHIM_ALLOWED_...``, the allowed states as
    the refusal message names them (docs/design.md, section 15).
    """
    fs = _fmi_states()
    states = fs.states(fmi_version)
    bit = {state: 1 << i for i, state in enumerate(states)}
    out = [f"/* Generated by build/build_fmus.py (state_table_header) from "
           f"fmu_runtime/fmi_states.py: FMI {fmi_version}.0. */",
           f"#define SHIM_N_MACHINE_STATES {len(states)}"]
    out += [f"#define SHIM_STATE_{state} {bit[state]}u" for state in states]
    out.append("static const char *const shim_state_names[] = {"
               + ", ".join(json.dumps(state) for state in states) + "};")
    for name, kinds in fs.table(fmi_version).items():
        for kind, rule in kinds.items():
            to = (0 if rule.to is None else -1 if rule.to == fs.RESTORE else bit[rule.to])
            out += [f"#define SHIM_MASK_{name}_{kind} {sum(bit[x] for x in rule.allowed)}u",
                    f"#define SHIM_TO_{name}_{kind} ({to})",
                    f"#define SHIM_ALLOWED_{name}_{kind} "
                    f"{json.dumps(fs.allowed_text(fmi_version, name, kind))}"]
    return "\n".join(out) + "\n"


def write_state_table_header(fmi_version: int, folder: Path) -> Path:
    """Write ``fmi<version>_states.h`` (:func:`state_table_header`) into a sub-folder of
    ``folder`` and return that sub-folder (the include path)."""
    target = Path(folder) / "fmi_states"
    target.mkdir(parents=True, exist_ok=True)
    (target / f"fmi{fmi_version}_states.h").write_text(state_table_header(fmi_version),
                                                      encoding="utf-8")
    return target


#: FMI 3.0 functions that pythonfmu3 0.3.4 exports but does not implement (they throw
#: outside any try: the process aborts) or that the shim answers itself; every other
#: function of fmi3FunctionTypes.h is forwarded by generated code (:func:`fmi3_forwarders`).
FMI3_UNSUPPORTED = tuple(
    [f"{op}{t}" for op in ("Get", "Set")
     for t in ("Float32", "Int8", "UInt8", "Int16", "UInt16", "UInt32", "Binary", "Clock")]
    + ["GetNumberOfVariableDependencies", "GetVariableDependencies", "GetAdjointDerivative",
       "GetIntervalDecimal", "GetIntervalFraction", "GetShiftDecimal", "GetShiftFraction",
       "SetIntervalDecimal", "SetIntervalFraction", "SetShiftDecimal", "SetShiftFraction",
       "EvaluateDiscreteStates", "ActivateModelPartition"])
#: Functions written by hand in build/fmi3_status_shim.c.
FMI3_HAND_WRITTEN = ("GetVersion", "SetDebugLogging", "InstantiateModelExchange",
                     "InstantiateCoSimulation", "InstantiateScheduledExecution", "FreeInstance",
                     "EnterInitializationMode", "DoStep", "GetFMUState", "SetFMUState",
                     "FreeFMUState", "SerializedFMUStateSize", "SerializeFMUState",
                     "DeserializeFMUState")


#: FMI 2.0 functions written by hand in build/fmi2_status_shim.c (the others of
#: fmi2FunctionTypes.h that return an fmi2Status are generated, :func:`fmi2_forwarders`).
FMI2_HAND_WRITTEN = ("SetDebugLogging", "Reset", "GetReal", "SetReal", "GetFMUstate",
                     "SetFMUstate", "FreeFMUstate", "SerializedFMUstateSize",
                     "SerializeFMUstate", "DeSerializeFMUstate", "DoStep", "GetStatus",
                     "GetRealStatus", "GetIntegerStatus", "GetBooleanStatus", "GetStringStatus")
#: The FMI 2.0 Model Exchange functions: not exported (the FMUs are Co-Simulation only).
FMI2_MODEL_EXCHANGE = ("EnterEventMode", "NewDiscreteStates", "EnterContinuousTimeMode",
                       "CompletedIntegratorStep", "SetTime", "SetContinuousStates",
                       "GetDerivatives", "GetEventIndicators", "GetContinuousStates",
                       "GetNominalsOfContinuousStates")
#: The count of an FMI 2.0 array argument that is neither followed nor preceded by it.
_FMI2_COUNTS = {"dvKnown": "nKnown", "dvUnknown": "nUnknown"}


def _function_types(header: str, fmi_version: int) -> list[tuple[str, list]]:
    """The functions of fmi<version>FunctionTypes.h that return a status and take an
    instance first: (name without prefix, [(declaration, C type, name, is an array)])."""
    prefix, instance = f"fmi{fmi_version}", ("fmi2Component" if fmi_version == 2
                                             else "fmi3Instance")
    typedef = re.compile(rf"typedef\s+{prefix}Status\s+{prefix}(\w+)TYPE\s*\((.*?)\)\s*;", re.S)
    source = re.sub(r"/\*.*?\*/", "", header, flags=re.S)
    functions = []
    for name, params in typedef.findall(source):
        parsed = []
        for param in (" ".join(p.split()) for p in params.split(",")):
            match = re.fullmatch(r"(.*?)\s*(\w+)\s*(\[\])?", param)
            if match is None:
                raise BuildError(f"{prefix}FunctionTypes.h: cannot read {param!r} of {prefix}{name}")
            ctype, arg, array = match.groups()
            if not ctype:                  # "fmi2Byte[]": a parameter without a name
                ctype, arg = arg, f"arg{len(parsed)}"
                param = f"{ctype} {arg}[]"
            parsed.append((param, ctype, arg, bool(array)))
        if not parsed[0][1].startswith(instance):
            raise BuildError(f"{prefix}FunctionTypes.h: {prefix}{name} does not take an "
                             f"instance first")
        functions.append((name, parsed))
    return functions


def fmi2_forwarders(header: str) -> str:
    """C of the plain FMI 2.0 functions of the shim, generated from fmi2FunctionTypes.h
    the same way as :func:`fmi3_forwarders`.

    Two parts, chosen by ``SHIM_FORWARDERS``: the list ``SHIM_INNER_FUNCTIONS`` of every
    function the shim resolves in pythonfmu's library, and per plain function (the
    Co-Simulation and common functions not in :data:`FMI2_HAND_WRITTEN`) its forwarder
    (``SHIM_FORWARD``: the state check of the FMI state table first, the transition after)
    with the check pythonfmu does not make: an array with a count must not be NULL when
    the count is not 0 (``SHIM_CHECK_ARRAY``).
    """
    functions = [(n, p) for n, p in _function_types(header, 2) if n not in FMI2_MODEL_EXCHANGE]
    names = {name for name, _ in functions}
    missing = set(FMI2_HAND_WRITTEN + ("SetupExperiment", "GetString", "Terminate")) - names
    if missing:
        raise BuildError(f"fmi2FunctionTypes.h: unexpected content (missing {sorted(missing)})")
    inner = [n for n, _ in functions if n != "SetDebugLogging"] + ["Instantiate", "FreeInstance"]
    out = ["/* Generated by build/build_fmus.py (fmi2_forwarders) from fmi2FunctionTypes.h. */",
           "#ifndef SHIM_FORWARDERS",
           "#define SHIM_INNER_FUNCTIONS(X) \\",
           " \\\n".join(f"    X({n})" for n in inner), "", "#else", ""]
    for name, parsed in functions:
        if name in FMI2_HAND_WRITTEN:
            continue
        args = [arg for _, _, arg, _ in parsed]
        counts = [k for k, (_, ctype, _, _) in enumerate(parsed) if ctype == "size_t"]
        checks = []
        for k, (_, _, arg, array) in enumerate(parsed):
            if not array:
                continue
            after = [i for i in counts if i > k]
            before = [i for i in counts if i < k]
            count = (_FMI2_COUNTS.get(arg) or (parsed[k + 1][2] if k + 1 in counts else None)
                     or (parsed[before[-1]][2] if before else None)
                     or (parsed[after[0]][2] if after else None))
            if count is not None:
                checks.append(f"SHIM_CHECK_ARRAY({arg}, {count})")
        body = "".join(f"        {c}\n" for c in checks)
        signature = f"FMI2_Export fmi2Status fmi2{name}({', '.join(p for p, _, _, _ in parsed)})"
        call = ", ".join(["s_->inner", *args[1:]])
        out.append(f"{signature}\n{{\n    SHIM_FORWARD({args[0]}, fmi2{name}, {{\n{body}"
                   f"    }}, inner_lib.{name}({call}));\n}}\n")
    out.append("#endif")
    return "\n".join(out) + "\n"


def fmi3_forwarders(header: str) -> str:
    """C of the plain FMI 3.0 functions of the shim, generated from fmi3FunctionTypes.h.

    Two parts, chosen by ``SHIM_FORWARDERS``: the list ``SHIM_INNER_FUNCTIONS`` of every
    function the shim resolves in the inner library, and per plain function its
    forwarder (``SHIM_FORWARD``: the state check of the FMI state table first, the state
    transition after) with the checks the inner does not make: an array with
    a count must not be NULL when the count is not 0, an output pointer must not be
    NULL, ``nValues`` must equal ``nValueReferences`` (the variables are scalars),
    ``nContinuousStates`` / ``nEventIndicators`` must be the model's; or, for
    :data:`FMI3_UNSUPPORTED`, an fmi3Error answer (``SHIM_UNSUPPORTED``). Scalar output
    arguments (``fmi3Boolean *``, ``size_t *``, ...) are set to 0 / fmi3False on entry, so
    every return path writes them (pythonfmu3 0.3.4 leaves some unwritten).
    """
    functions = _function_types(header, 3)
    names = {name for name, _ in functions}
    missing = set(FMI3_HAND_WRITTEN[6:] + ("GetString", "SetFloat64", "FreeFMUState",
                                           "GetNumberOfContinuousStates",
                                           "GetNumberOfEventIndicators")) - names
    if missing:
        raise BuildError(f"fmi3FunctionTypes.h: unexpected content (missing {sorted(missing)})")
    inner = [n for n, _ in functions if n not in FMI3_UNSUPPORTED and n != "SetDebugLogging"]
    inner += ["InstantiateModelExchange", "InstantiateCoSimulation", "FreeInstance"]
    out = ["/* Generated by build/build_fmus.py (fmi3_forwarders) from fmi3FunctionTypes.h. */",
           "#ifndef SHIM_FORWARDERS",
           "#define SHIM_INNER_FUNCTIONS(X) \\",
           " \\\n".join(f"    X({n})" for n in inner), "", "#else", ""]
    counts = {"nContinuousStates": "n_states", "nEventIndicators": "n_event_indicators"}
    for name, parsed in functions:
        if name in FMI3_HAND_WRITTEN:
            continue
        args = [arg for _, _, arg, _ in parsed]
        signature = f"FMI3_Export fmi3Status fmi3{name}({', '.join(p for p, _, _, _ in parsed)})"
        presets = "".join(f"    SHIM_PRESET({arg})\n" for _, ctype, arg, array in parsed[1:]
                          if not array and ctype.endswith("*") and not ctype.startswith("const")
                          and ctype != "fmi3FMUState*")
        if name in FMI3_UNSUPPORTED:
            unused = "".join(f"    (void){arg};\n" for arg in args[1:])
            out.append(f"{signature}\n{{\n{unused}{presets}"
                       f"    SHIM_UNSUPPORTED({args[0]}, fmi3{name});\n}}\n")
            continue
        checks = []
        for k, (_, ctype, arg, array) in enumerate(parsed[1:], start=1):
            following = parsed[k + 1] if k + 1 < len(parsed) else None
            if array and following is not None and following[1] == "size_t":
                checks.append(f"SHIM_CHECK_ARRAY({arg}, {following[2]})")
            elif ctype.endswith("*") and not ctype.startswith("const"):
                checks.append(f"SHIM_CHECK_POINTER({arg})")
            elif ctype == "size_t" and arg in counts:
                checks.append(f"SHIM_CHECK_COUNT({arg}, {counts[arg]})")
        if "nValueReferences" in args and "nValues" in args:
            checks.append("SHIM_CHECK_VALUES(nValueReferences, nValues)")
        body = "".join(f"        {c}\n" for c in checks)
        call = ", ".join(["s_->inner", *args[1:]])
        out.append(f"{signature}\n{{\n{presets}    SHIM_FORWARD({args[0]}, fmi3{name}, {{\n{body}"
                   f"    }}, inner_lib.{name}({call}));\n}}\n")
    out.append("#endif")
    return "\n".join(out) + "\n"


def _fmi3_headers() -> Path:
    return Path(fmpy.__file__).parent / "c-code"    # the official FMI 3.0 headers


def shim3_compile_command(library: Path, token: str, forwarders_dir: Path,
                          start_time_vr: int, extra_flags=(), *,
                          model_exchange: bool = True) -> list[str]:
    """The command that compiles the FMI 3.0 status shim for instantiationToken ``token``.

    ``forwarders_dir`` holds ``fmi3_forwarders.h`` (:func:`fmi3_forwarders`); the generated
    ``fmi3_states.h`` (:func:`write_state_table_header`) is written beside it.
    ``model_exchange``: the modelDescription declares Model Exchange (else
    fmi3InstantiateModelExchange returns NULL).
    """
    compiler = shlex.split(os.environ.get("CC", "cc"))
    states_dir = write_state_table_header(3, forwarders_dir)
    return [*compiler, "-shared", "-fPIC", *SHIM_OPT, "-fvisibility=hidden", *extra_flags,
            f"-I{_fmi3_headers()}", f"-I{forwarders_dir}", f"-I{states_dir}",
            f"-DSHIM_MODEL_TOKEN={json.dumps(token)}", f"-DSHIM_START_TIME_VR={start_time_vr}u",
            f"-DSHIM_MODEL_EXCHANGE={int(model_exchange)}",
            "-o", str(library), str(SHIM3_SOURCE), "-ldl", "-pthread"]


def _start_time_vr() -> int:
    """``START_TIME_VR`` of the runtime's pythonfmu_compat.py (the shim's start-time channel)."""
    path = RUNTIME_DIR / "pythonfmu_compat.py"
    match = re.search(r"^START_TIME_VR = (0x[0-9A-Fa-f]+|[0-9]+)$",
                      path.read_text(encoding="utf-8") if path.is_file() else "", re.M)
    if match is None:
        raise BuildError(f"{path} does not define START_TIME_VR (the FMI 3.0 shim needs it)")
    return int(match.group(1), 0)


def _compile_shim3(library: Path, token: str, model_exchange: bool) -> Path:
    """Generate the forwarders and compile the FMI 3.0 status shim into ``library``."""
    header = _fmi3_headers() / "fmi3FunctionTypes.h"
    if not header.is_file():
        raise BuildError(f"{header} is missing: the FMI 3.0 shim needs fmpy's FMI 3.0 headers")
    forwarders = library.parent / "fmi3_forwarders"
    forwarders.mkdir(exist_ok=True)
    (forwarders / "fmi3_forwarders.h").write_text(
        fmi3_forwarders(header.read_text(encoding="utf-8")), encoding="utf-8")
    command = shim3_compile_command(library, token, forwarders, _start_time_vr(),
                                    model_exchange=model_exchange)
    return _run_compiler(command)


# --------------------------------------------------------- build identity

def _package_files(pkg_dir: Path) -> list[Path]:
    """The files of a package that go into the FMU, sorted (no caches, no hidden files)."""
    return sorted(f for f in pkg_dir.rglob("*")
                  if f.is_file() and not _is_junk(f.relative_to(pkg_dir).as_posix()))


def content_digest(package: str | os.PathLike, *, shim: bool = True, fmi_version: int = 2) -> str:
    """SHA-256 (hex) of everything a build of ``package`` is made from.

    Covers each file of the package (relative path and bytes), this build
    script, the shim source, the pythonfmu version, :data:`PYTHONFMU_OPTIONS`
    and whether the shim is used; for FMI 3.0 also the FMI version, the FMI 3.0
    shim source, the pythonfmu3 and fmpy (its FMI 3.0 headers) versions and
    :data:`PYTHONFMU3_OPTIONS`, so the FMI 2.0 and 3.0 builds of a model never share
    a module name. Equal inputs give an equal digest, hence equal module names and
    GUID; any change (code, a default in the table) gives another.
    """
    pkg_dir = package_dir(package)
    h = hashlib.sha256()

    def feed(label: str, data: bytes) -> None:
        for part in (label.encode(), data):
            h.update(len(part).to_bytes(8, "little"))
            h.update(part)

    for f in _package_files(pkg_dir):
        feed(f"package/{f.relative_to(pkg_dir).as_posix()}", f.read_bytes())
    for f in _package_files(RUNTIME_DIR):
        feed(f"runtime/{f.relative_to(RUNTIME_DIR).as_posix()}", f.read_bytes())
    feed("build_fmus.py", Path(__file__).read_bytes())
    feed("shim", SHIM_SOURCE.read_bytes() + SHIM_COMMON.read_bytes() if shim else b"no shim")
    feed("pythonfmu", importlib.metadata.version("pythonfmu").encode())
    feed("options", json.dumps(PYTHONFMU_OPTIONS, sort_keys=True).encode())
    if fmi_version != 2:
        feed("fmi", str(fmi_version).encode())
        feed("shim3", SHIM3_SOURCE.read_bytes() if shim else b"no shim")
        for tool in ("pythonfmu3", "fmpy"):
            feed(tool, importlib.metadata.version(tool).encode())
        feed("options3", json.dumps(PYTHONFMU3_OPTIONS, sort_keys=True).encode())
    return h.hexdigest()


def _rename_package(source: str, old: str, new: str, where: str) -> str:
    """Rewrite every Python name token ``old`` in ``source`` to ``new``."""
    try:
        tokens = list(tokenize.generate_tokens(io.StringIO(source).readline))
    except (tokenize.TokenError, SyntaxError) as exc:
        raise BuildError(f"{where}: cannot tokenize: {exc}") from None
    lines = source.splitlines(keepends=True)
    for tok in reversed(tokens):
        if tok.type == tokenize.NAME and tok.string == old:
            row, col = tok.start
            line = lines[row - 1]
            lines[row - 1] = line[:col] + new + line[col + len(old):]
    return "".join(lines)


def _staged_name(pkg_dir: Path, tag: str) -> str:
    """The name of the package in the FMU (unique per build, section 9 of docs/design.md)."""
    return f"{pkg_dir.name}_{tag}"


def _stage(pkg_dir: Path, script: Path, tag: str, stage: Path) -> tuple[Path, Path, Path]:
    """Copy package, runtime and slave script under their build names into ``stage``;
    return the staged script, package and runtime. Every Python name token of either
    package's name is rewritten to its build name in every staged file."""
    renames = {pkg_dir.name: _staged_name(pkg_dir, tag),
               RUNTIME_DIR.name: _staged_name(RUNTIME_DIR, tag)}

    def rename(f: Path) -> str:
        source = f.read_text(encoding="utf-8")
        for old, new in renames.items():
            source = _rename_package(source, old, new, str(f))
        return source

    scripts = {script} | {slave_script(pkg_dir, v) for v in FMI_VERSIONS}
    staged = []
    for src in (pkg_dir, RUNTIME_DIR):
        staged_dir = stage / renames[src.name]
        for f in _package_files(src):
            if f in scripts or f.suffix == ".c":  # this build's script is staged below; the
                continue                         # other FMI version's is not shipped; C sources
                                                 # are compiled (_build_kernel), not shipped
            dest = staged_dir / f.relative_to(src)
            dest.parent.mkdir(parents=True, exist_ok=True)
            if f.suffix == ".py":
                dest.write_text(rename(f), encoding="utf-8")
            else:
                shutil.copy2(f, dest)
        staged_dir.mkdir(parents=True, exist_ok=True)
        staged.append(staged_dir)
    staged_script = stage / f"{script.stem}_{tag}.py"
    staged_script.write_text(rename(script), encoding="utf-8")
    return staged_script, staged[0], staged[1]


def _build_kernel(pkg_dir: Path, staged_pkg: Path) -> Path | None:
    """Compile the package's optional kernel ``_kernel.c`` into the staged package.

    With the runtime's ``native`` module (the one compile command of the kernels),
    as ``_kernel<EXT_SUFFIX>`` of this Python, copied from the kernel cache (compiled
    there on first use; the same entry a source checkout uses), or compiled straight into
    the staged package when the cache cannot be written. A failure only warns: the FMU
    then runs its pure-Python code, with the same results. Returns the library, or None.
    """
    source = pkg_dir / "_kernel.c"
    if not source.is_file():
        return None
    spec = importlib.util.spec_from_file_location(f"_native_of_{pkg_dir.name}",
                                                  RUNTIME_DIR / "native.py")
    native = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(native)
    target = staged_pkg / f"{native.KERNEL}{native.EXT_SUFFIX}"
    try:
        cached, why = native.build_cached(source, pkg_dir.name)
    except OSError:                              # the cache folder cannot be written
        cached, why = None, native.build(source, target)
    if cached is not None:
        shutil.copyfile(cached, target)
    if why is not None:
        warnings.warn(f"{pkg_dir.name}: its compiled kernel was not built, the FMU will run "
                      f"the pure-Python code (same results, slower): {why}", stacklevel=3)
        return None
    return target


# --------------------------------------------------------- what the FMU needs

#: Shell lines that set up a C host for the FMUs (the values for the Python
#: that has numpy; ``spacerobot env`` prints the same for the project's Python).
C_HOST_ENVIRONMENT = (
    "export LD_PRELOAD=\"$(python3 -c 'import os, sysconfig; print(os.path.join("
    "sysconfig.get_config_var(\"LIBDIR\"), sysconfig.get_config_var(\"INSTSONAME\")))')\"",
    "export PYTHONHOME=\"$(python3 -c 'import sys; print(sys.base_prefix)')\"",
    "export PYTHONPATH=\"$(python3 -c 'import os, numpy; "
    "print(os.path.dirname(os.path.dirname(numpy.__file__)))')\"",
)


def external_dependencies(model_name: str, shim: bool = True, fmi_version: int = 2) -> str:
    """Text of ``documentation/externalDependencies.txt``."""
    needs = PYTHONFMU_LIBRARY_NEEDS if fmi_version == 2 else PYTHONFMU3_LIBRARY_NEEDS
    tool, where = _TOOL[fmi_version], _PLATFORM[fmi_version]
    requirements = "\n".join(f"    {r}" for r in RUNTIME_REQUIREMENTS)
    binary = (f"{where}/{model_name}.so is the project's FMI status shim (C, needs "
              f"glibc 2.17 or newer);\n  it loads {tool} {importlib.metadata.version(tool)}"
              f"'s library {where}/{model_name}_{tool}.so")
    if not shim:
        binary = f"{where}/{model_name}.so is {tool}'s library"
    lines = [
        f"External dependencies of {model_name}.fmu",
        "=" * (26 + len(model_name)),
        "",
        f"This FMI {fmi_version}.0 FMU runs Python code (built with {tool}). needsExecutionTool is",
        "false: no",
        "separate tool is started, but the process that loads the FMU must provide:",
        "",
        f"1. A CPython {PYTHON_REQUIREMENT} interpreter, 64-bit Linux (x86_64):",
        f"   - {binary}, which needs",
        f"     glibc {needs['GLIBC']} or newer and libstdc++ with GLIBCXX_{needs['GLIBCXX']}",
        *(("     (GCC 12 or newer; e.g. Debian 12, Ubuntu 22.04+, RHEL/Alma/Rocky 10; not",
           "     Ubuntu 20.04, Debian 11 or RHEL 8/9 unless a newer libstdc++ is provided).")
          if fmi_version == 2 else ("     (GCC 6.1 or newer: any current Linux distribution).",)),
        "   - Python hosts (fmpy, libcosimpy, ecospy, ...): the host's own interpreter",
        "     runs the FMU; nothing else to set up.",
        "   - C/C++ hosts (libcosim, ecos, OMSimulator, ...): the Python library must be",
        "     loaded into the host process and told where its standard library and",
        "     packages are. Run the host with these three variables (the commands print",
        "     the values for the python3 on your PATH, which must have numpy):",
        "",
        *(f"       {line}" for line in C_HOST_ENVIRONMENT),
        "",
        "2. These Python packages in that interpreter (resources/requirements.txt):",
        "",
        requirements,
        "",
        "   Install them with   python3 -m pip install -r resources/requirements.txt",
        f"   or                  {tool} deploy -f {model_name}.fmu",
        f"   The FMU bundles its own code and the {tool} package; nothing else is needed.",
        "",
        f"Without them fmi{fmi_version}Instantiate{'' if fmi_version == 2 else '<Interface>'} returns NULL "
        f"and logs (status fmi{fmi_version}Error) what to",
        "install. Several instances and several builds of this FMU can share one process.",
        "",
        "Optional: resources/<package>/_kernel.<ABI tag>.so (if present), the compiled hot",
        "path, is used when the interpreter has the ABI tag of the Python that built the FMU",
        "(its name says which); any other interpreter runs the FMU's Python code instead,",
        "with the same results.",
    ]
    return "\n".join(lines) + "\n"


_EQUATION_CITE = re.compile(r"\beqs? (\d+(?:\s*[-,]\s*\d+)*)")


def _cited_equations(text: str) -> set[int]:
    numbers = set()
    for group in _EQUATION_CITE.findall(text):
        for part in re.split(r"\s*,\s*", group):
            a, _, b = part.partition("-")
            numbers.update(range(int(a), int(b or a) + 1))
    return numbers


def documentation_html(interface: ModuleType, guid: str, fmi_version: int = 2) -> str:
    """``documentation/index.html``: the model, its variables, equations and an example."""
    e = html.escape
    model = interface.MODEL_NAME
    table = interface.VARIABLES
    equations = dict(getattr(interface, "EQUATIONS", ()))
    cited = set().union(*(_cited_equations(v["description"]) for v in table))
    missing = sorted(cited - set(equations))
    if equations and missing:
        raise BuildError(f"{model}: interface.EQUATIONS lacks the equation(s) {missing} "
                         f"that variable descriptions cite")

    def start(var):
        return _format_start(var) if "start" in var else ""

    rows = "\n".join(
        f"<tr><td><code>{e(v['name'])}</code></td><td>{e(v['causality'])}</td>"
        f"<td>{e(v['variability'])}</td><td>{e(v['type'])}</td>"
        f"<td>{e(v.get('unit') or '')}</td><td>{e(start(v))}</td>"
        f"<td>{e(v['description'])}</td></tr>" for v in table)
    eq_rows = "\n".join(f"<tr><td>({n})</td><td><code>{e(equations[n])}</code></td></tr>"
                         for n in sorted(equations))
    outputs = [v["name"] for v in table if v["causality"] == "output"][:4]
    parameter = next((v for v in table if v["causality"] == "parameter"
                      and v["type"] == "Real"), None)
    start_values = (f"start_values={{{parameter['name']!r}: {_format_start(parameter)}}}, "
                    if parameter else "")
    example = (f"from fmpy import simulate_fmu\n\n"
               f"result = simulate_fmu({model + '.fmu'!r}, stop_time=1.0, output_interval=0.01,\n"
               f"                      {start_values}output={outputs!r})\n"
               f"print(result[-1])")
    experiment = ", ".join(f"{k} = {v!r}" for k, v in DEFAULT_EXPERIMENT.items())
    kinds = ("co-simulation" if fmi_version == 2 else
             "Co-Simulation" + (" and Model Exchange" if getattr(interface, "STATE_LOCALS", None)
                                else ""))
    return f"""<!DOCTYPE html>
<html lang="en">
<head><meta charset="utf-8"><title>{e(model)}</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:2px 6px;text-align:left}}</style>
</head>
<body>
<h1>{e(model)}</h1>
<p>{e(interface.MODEL_DESCRIPTION)}</p>
<p>FMI {fmi_version}.0 {kinds} FMU built with {_TOOL[fmi_version]} by the spacerobot project.
GUID <code>{e(guid)}</code>. Default experiment: {e(experiment)}.
Equation numbers refer to Zhou, "Vibration Suppression of Flexible Joints Space Robot
based on Neural Network". What the FMU needs to run (Python, numpy, platform, the
environment of a C host) is in <a href="externalDependencies.txt">externalDependencies.txt</a>.</p>
<h2>Variables</h2>
<table>
<tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th><th>start</th><th>description</th></tr>
{rows}
</table>
<h2>Equations cited</h2>
{f"<table>{chr(10)}{eq_rows}{chr(10)}</table>" if equations else "<p>(none listed)</p>"}
<h2>Example</h2>
<p>With fmpy and numpy installed (<code>python3 -m pip install fmpy numpy</code>):</p>
<pre>{e(example)}</pre>
<p>Errors (a NaN input, an invalid parameter, a call in the wrong state) make the call
return fmi{fmi_version}Error with a logged message naming the variable; the instance stays usable.</p>
</body>
</html>
"""


def _format_start(var: dict) -> str:
    if var["type"] == "Real":
        return repr(float(var["start"]))
    if var["type"] == "Boolean":
        return "true" if var["start"] else "false"
    return str(int(var["start"]))


def _same_start(slave_value: str | None, var: dict) -> bool:
    if slave_value is None:
        return False
    if var["type"] == "Real":
        return math.isclose(float(slave_value), float(var["start"]), rel_tol=1e-12)
    if var["type"] == "Boolean":
        return slave_value == _format_start(var)
    return int(slave_value) == int(var["start"])


def _dependency_unknown(parent: ET.Element, index: int, dependencies: list[int]) -> None:
    attrib = {"index": str(index), "dependencies": " ".join(map(str, dependencies))}
    if dependencies:
        attrib["dependenciesKind"] = " ".join(["dependent"] * len(dependencies))
    ET.SubElement(parent, "Unknown", attrib)


def _variable_facts(var: dict, vr: str, slave_start: str | None, where: str) -> tuple[dict, dict]:
    """The attributes the build writes for a table variable (FMI 2.0 and 3.0): its own
    (name, value reference, description, causality, variability, initial) and its value's
    (start from the table, which must equal the slave's; unit). Parameters are
    ``initial="exact"``, outputs ``initial="calculated"``."""
    attrib = {"name": var["name"], "valueReference": vr, "description": var["description"],
              "causality": var["causality"], "variability": var["variability"]}
    value = {}
    if var["causality"] == "parameter":
        attrib["initial"] = "exact"
    elif var["causality"] == "output":
        attrib["initial"] = "calculated"
    if var["causality"] != "output":
        if not _same_start(slave_start, var):
            raise BuildError(f"{where}: the slave starts at {slave_start}, "
                             f"the table at {var['start']!r}")
        value["start"] = _format_start(var)
    if var["type"] == "Real":
        value["unit"] = var["unit"]
    return attrib, value


def _units_categories_experiment(root: ET.Element, source: ET.Element, units: list[str]) -> None:
    """Append UnitDefinitions (SI base-unit exponents of ``units``, each once; none if empty),
    the tool's LogCategories and DefaultExperiment: the elements between the interface
    elements and ModelVariables, in schema order (FMI 2.0 and 3.0 alike)."""
    definitions = ET.SubElement(root, "UnitDefinitions")
    for name in dict.fromkeys(units):
        unit = ET.SubElement(definitions, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {b: str(e) for b, e in parse_unit(name).items()})
    if not len(definitions):
        root.remove(definitions)
    if source.find("LogCategories") is not None:
        root.append(source.find("LogCategories"))
    ET.SubElement(root, "DefaultExperiment",
                  {key: repr(value) for key, value in DEFAULT_EXPERIMENT.items()})


def _slave_model_description(xml: bytes, interface: ModuleType, variables: str):
    """pythonfmu's (or pythonfmu3's) modelDescription and its registered variables (the
    elements at path ``variables``), after checking that the model is ``MODEL_NAME`` and
    that the table's variables come first, with the same names in the same order."""
    source = ET.fromstring(xml)
    model = interface.MODEL_NAME
    if source.get("modelName") != model:
        raise BuildError(f"the slave's modelName is {source.get('modelName')!r}, "
                         f"but MODEL_NAME is {model!r}")
    registered = source.findall(variables)
    names = [sv.get("name") for sv in registered]
    expected = [var["name"] for var in interface.VARIABLES]
    if names[:len(expected)] != expected:
        raise BuildError(f"{model}: the slave registers the variables {names}, but "
                         f"interface.VARIABLES lists {expected} first (same names, same order)")
    return source, registered


def _rewrite_model_description(xml: bytes, interface: ModuleType, guid: str) -> bytes:
    """Return modelDescription.xml regenerated from pythonfmu's and the table."""
    source, registered = _slave_model_description(xml, interface, "ModelVariables/ScalarVariable")
    table = interface.VARIABLES
    model = interface.MODEL_NAME
    if len(registered) != len(table):
        raise BuildError(f"{model}: the slave registers the variables "
                         f"{[sv.get('name') for sv in registered]}, but interface.VARIABLES "
                         f"lists {[var['name'] for var in table]} (same names, same order)")

    root = ET.Element("fmiModelDescription",
                      dict(source.attrib, description=interface.MODEL_DESCRIPTION, guid=guid))
    root.append(source.find("CoSimulation"))

    _units_categories_experiment(root, source, [var["unit"] for var in table
                                                if var["type"] == "Real"])

    variables = ET.SubElement(root, "ModelVariables")
    for sv, var in zip(registered, table):
        where = f"{model}: variable {var['name']!r}"
        slave_value = sv[0] if len(sv) else None
        if slave_value is None or slave_value.tag != var["type"]:
            raise BuildError(f"{where} is registered as "
                             f"{getattr(slave_value, 'tag', None)}, not {var['type']}")
        if sv.get("causality") != var["causality"]:
            raise BuildError(f"{where} is registered with causality "
                             f"{sv.get('causality')!r}, not {var['causality']!r}")
        attrib, value = _variable_facts(var, sv.get("valueReference"), slave_value.get("start"),
                                        where)
        ET.SubElement(ET.SubElement(variables, "ScalarVariable", attrib), var["type"], value)

    index = {var["name"]: i for i, var in enumerate(table, start=1)}
    parameters = [index[v["name"]] for v in table if v["causality"] == "parameter"]
    outputs = [var for var in table if var["causality"] == "output"]
    structure = ET.SubElement(root, "ModelStructure")
    if outputs:
        direct = {var["name"]: sorted(index[n] for n in var["depends_on"]) for var in outputs}
        outputs_element = ET.SubElement(structure, "Outputs")
        initial_element = ET.SubElement(structure, "InitialUnknowns")
        for var in outputs:
            name = var["name"]
            _dependency_unknown(outputs_element, index[name], direct[name])
            _dependency_unknown(initial_element, index[name],
                                sorted(set(direct[name]) | set(parameters)))

    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


_FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


def time_derivative_unit(unit: str) -> str:
    """The unit of the time derivative of a quantity of ``unit``: "rad" -> "rad/s",
    "rad/s" -> "rad/s2", "kg.m2/s" -> "kg.m2/s2" (the grammar of :func:`parse_unit`)."""
    num, _, den = unit.partition("/")
    if not den or den == "1":
        return f"{num}/s"
    factors = den.split(".")
    for i, factor in enumerate(factors):
        match = _UNIT_FACTOR.fullmatch(factor)
        if match is not None and match.group(1) == "s":
            factors[i] = f"s{int(match.group(2) or 1) + 1}"
            return f"{num}/{'.'.join(factors)}"
    return f"{num}/{den}.s"


def _rewrite_model_description3(xml: bytes, interface: ModuleType, guid: str) -> bytes:
    """Return the FMI 3.0 modelDescription.xml regenerated from pythonfmu3's and the table.

    The table variables (value references 0..n-1) get their description, variability,
    ``initial``, unit and start written from the table (the start as ``repr``: the same
    double as the FMI 2.0 build, where pythonfmu3 writes ``%.16g``); after them come the
    slave's own variables: ``time`` (unit s), the local continuous states of
    ``interface.STATE_LOCALS`` and the derivatives (unit: :func:`time_derivative_unit` of
    their state's). ModelStructure as in FMI 2.0 (dependencies from ``depends_on``; with
    continuous states an output also depends on them), the capability flags from
    :data:`PYTHONFMU3_OPTIONS`, instantiationToken = ``guid``.
    """
    source, registered = _slave_model_description(xml, interface, "ModelVariables/*")
    table = interface.VARIABLES
    model = interface.MODEL_NAME
    locals_ = {v["name"]: v for v in getattr(interface, "STATE_LOCALS", ())}
    extra = registered[len(table):]
    if not extra or extra[0].get("name") != "time" or extra[0].get("causality") != "independent":
        raise BuildError(f"{model}: the FMI 3.0 slave must register 'time' (independent) "
                         f"right after the table variables")

    root = ET.Element("fmiModelDescription", dict(source.attrib, description=interface.MODEL_DESCRIPTION,
                                                  instantiationToken=guid))
    for kind, flags in _FMI3_INTERFACE_FLAGS.items():
        element = source.find(kind)
        if element is not None:
            ET.SubElement(root, kind, {"modelIdentifier": element.get("modelIdentifier"),
                                       **{f: str(PYTHONFMU3_OPTIONS[f]).lower() for f in flags}})

    unit_of = {var["name"]: var["unit"] for var in table if var["type"] == "Real"}
    unit_of["time"] = "s"
    unit_of.update({name: v["unit"] for name, v in locals_.items()})
    by_vr = {sv.get("valueReference"): sv.get("name") for sv in registered}
    derivative_of = {}
    for sv in extra[1:]:
        name = sv.get("name")
        if sv.get("derivative") is not None:
            state = by_vr.get(sv.get("derivative"))
            if state not in unit_of:
                raise BuildError(f"{model}: {name} is the derivative of an unknown state")
            derivative_of[name] = state
            unit_of[name] = time_derivative_unit(unit_of[state])
        elif name not in locals_:
            raise BuildError(f"{model}: the FMI 3.0 slave registers {name!r}, which is neither "
                             f"in the table nor in STATE_LOCALS nor a derivative")

    _units_categories_experiment(root, source, list(unit_of.values()))

    variables = ET.SubElement(root, "ModelVariables")
    for sv, var in zip(registered, table):
        where = f"{model}: variable {var['name']!r}"
        if sv.tag != _FMI3_TYPES[var["type"]]:
            raise BuildError(f"{where} is registered as {sv.tag}, not {_FMI3_TYPES[var['type']]}")
        if sv.get("causality") != var["causality"]:
            raise BuildError(f"{where} is registered with causality "
                             f"{sv.get('causality')!r}, not {var['causality']!r}")
        attrib, value = _variable_facts(var, sv.get("valueReference"), sv.get("start"), where)
        ET.SubElement(variables, sv.tag, {**attrib, **value})   # FMI 3.0: one element
    for sv in extra:
        attrib = dict(sv.attrib)
        name = attrib["name"]
        attrib["unit"] = unit_of[name]
        if name in locals_:
            attrib["description"] = locals_[name]["description"]
        ET.SubElement(variables, sv.tag, attrib)

    vr = {sv.get("name"): sv.get("valueReference") for sv in registered}
    states = [vr[s] for s in derivative_of.values()]
    parameters = [vr[v["name"]] for v in table if v["causality"] == "parameter"]
    structure = ET.SubElement(root, "ModelStructure")

    def unknown(tag, name, dependencies):
        attrib = {"valueReference": vr[name]}
        if dependencies is not None:
            attrib["dependencies"] = " ".join(dependencies)
            if dependencies:
                attrib["dependenciesKind"] = " ".join(["dependent"] * len(dependencies))
        ET.SubElement(structure, tag, attrib)

    outputs = [var for var in table if var["causality"] == "output"]
    direct = {var["name"]: sorted((vr[n] for n in var["depends_on"]), key=int) for var in outputs}
    for var in outputs:
        unknown("Output", var["name"],
                sorted(direct[var["name"]] + [s for s in states if s != vr[var["name"]]], key=int))
    for name in derivative_of:
        unknown("ContinuousStateDerivative", name, None)
    for var in outputs:
        unknown("InitialUnknown", var["name"], sorted(set(direct[var["name"]]) | set(parameters), key=int))
    for name in [*locals_, *derivative_of]:
        unknown("InitialUnknown", name, None)

    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _is_junk(member: str) -> bool:
    parts = member.split("/")
    return ("__pycache__" in parts or member.endswith((".pyc", ".pyo"))
            or any(part.startswith(".") for part in parts))


def _entry(name: str) -> zipfile.ZipInfo:
    """A zip entry for a regular file: mode 0755 for shared libraries, else 0644."""
    info = zipfile.ZipInfo(name, date_time=(2000, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    info.create_system = 3                                  # Unix: unzip honours the mode
    mode = 0o755 if name.endswith(_LIBRARY_SUFFIXES) else 0o644
    info.external_attr = (0o100000 | mode) << 16            # S_IFREG | mode
    return info


def _write_fmu(raw_fmu: Path, target: Path, model_name: str, model_description: bytes,
               shim_library: Path | None, extra: dict[str, str], fmi_version: int = 2) -> None:
    """Write the final FMU from pythonfmu's archive, the new XML, the shim and ``extra``."""
    platform_dir = _PLATFORM[fmi_version]
    inner_name = f"{platform_dir}/{model_name}.so"
    with zipfile.ZipFile(raw_fmu) as raw, \
            zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as fmu:
        members = raw.namelist()
        if shim_library is not None and inner_name not in members:
            raise BuildError(f"{_TOOL[fmi_version]} wrote no {inner_name} into the FMU")
        clash = sorted(set(members) & set(extra))
        if clash:
            raise BuildError(f"{model_name}: the package itself ships {clash}, which the "
                             f"build generates; remove them from the package")
        fmu.writestr(_entry("modelDescription.xml"), model_description)
        for member in members:
            if member == "modelDescription.xml" or _is_junk(member) or member.endswith("/"):
                continue
            if fmi_version != 2 and member.startswith("sources/"):
                continue                     # pythonfmu3's C++ without buildDescription.xml:
                #                              not the binary the host loads (the shim)
            arcname = member
            if shim_library is not None and member == inner_name:
                arcname = f"{platform_dir}/{model_name}_{_TOOL[fmi_version]}.so"
            fmu.writestr(_entry(arcname), raw.read(member))
        if shim_library is not None:
            fmu.writestr(_entry(inner_name), shim_library.read_bytes())
        for name, text in extra.items():
            fmu.writestr(_entry(name), text.encode("utf-8"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=BUILD_DIR,
                        help="directory for the .fmu files (default: %(default)s)")
    parser.add_argument("--only", choices=sorted(PACKAGES),
                        help="build only this FMU")
    parser.add_argument("--no-shim", action="store_true",
                        help="ship pythonfmu's binary without the FMI status shim "
                             "(logged errors then do not give fmi2Error / fmi3Error)")
    parser.add_argument("--fmi", choices=FMI_CHOICES, default="2",
                        help="FMI version: 2 (pythonfmu, into --out), 3 (pythonfmu3, into "
                             "--out/fmi3) or all (default: %(default)s)")
    args = parser.parse_args(argv)
    packages = [PACKAGES[args.only]] if args.only else list(PACKAGES.values())
    try:
        for version in fmi_versions(args.fmi):
            for package in packages:
                print(build_fmu(package, args.out, shim=not args.no_shim, fmi_version=version))
    except BuildError as exc:
        print(f"build_fmus: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
