"""Build the ``SpaceRobotPlant`` and ``FlexJointController`` FMUs (docs/design.md, section 4).

Usage::

    python build/build_fmus.py [--out DIR] [--only plant|controller] [--no-shim]

or from Python ``from spacerobot_build.build_fmus import build_all, build_fmu``.
The FMUs land in ``build/`` unless another directory is given.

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

#: FMU packages of the project, by the short names of the ``--only`` option.
PACKAGES = {"plant": "fmu_plant", "controller": "fmu_controller"}

#: Attributes of the ``DefaultExperiment`` element of every FMU.
DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 20.0, "stepSize": 1e-3}

#: Options passed to pythonfmu's ``FmuBuilder.build_FMU``.
PYTHONFMU_OPTIONS = {
    "needsExecutionTool": False,
    "canHandleVariableCommunicationStepSize": True,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
}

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
_PLATFORM_DIR = "binaries/linux64"

#: What the FMUs' Python code imports beyond the standard library and the
#: pythonfmu package they bundle (pip requirement lines, the same as the
#: project's ``numpy`` dependency in pyproject.toml): ``resources/requirements.txt``.
RUNTIME_REQUIREMENTS = ("numpy>=1.24",)

#: Python versions the FMUs' code supports (pyproject.toml ``requires-python``).
PYTHON_REQUIREMENT = ">=3.10"

#: Newest symbol versions pythonfmu 0.7.0's own library (shipped as
#: ``<MODEL_NAME>_pythonfmu.so``) needs; tests/test_fmu_portability.py checks them.
PYTHONFMU_LIBRARY_NEEDS = {"GLIBC": "2.32", "GLIBCXX": "3.4.30"}

#: Namespace of the UUID5 GUIDs (fixed: changing it changes every GUID).
GUID_NAMESPACE = uuid.UUID("6f1c2f0e-3a5b-5d7e-9c1a-2b4d6e8f0a1c")

_TAG_LENGTH = 12
_LIBRARY_SUFFIXES = (".so", ".dll", ".dylib")

# Run in a child process: pythonfmu imports the slave script (and with it the
# FMU package) into the interpreter that builds, and caches it there.
_PYTHONFMU_STEP = """\
import json, sys
from pythonfmu import FmuBuilder
script, dest, project, options = sys.argv[1:]
FmuBuilder.build_FMU(script_file=script, dest=dest, project_files=[project],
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


def slave_script(package: str | os.PathLike) -> Path:
    """Path of the slave script ``<package>/<MODEL_NAME>.py`` (may not exist yet)."""
    return package_dir(package) / f"{load_interface(package).MODEL_NAME}.py"


def build_fmu(package: str | os.PathLike, out_dir: str | os.PathLike | None = None,
              *, shim: bool = True) -> Path:
    """Build the FMU of one package and return the path of ``<MODEL_NAME>.fmu``.

    ``package`` is a package name of this repository (``"fmu_plant"``) or the
    path of a package directory laid out the same way. ``out_dir`` defaults to
    the ``build/`` directory. ``shim=False`` ships pythonfmu's binary alone
    (logged errors then do not turn into ``fmi2Error``) and warns about it.
    """
    pkg_dir = package_dir(package)
    interface = load_interface(pkg_dir)
    _check_table(interface, pkg_dir.name)
    model_name = interface.MODEL_NAME
    script = pkg_dir / f"{model_name}.py"
    if not script.is_file():
        raise BuildError(f"slave script {script} does not exist")
    out_dir = Path(out_dir) if out_dir is not None else BUILD_DIR
    out_dir.mkdir(parents=True, exist_ok=True)
    if not shim:
        warnings.warn(f"{model_name}: built without the FMI status shim; errors logged by "
                      "the slave will not make FMI calls return fmi2Error", stacklevel=2)

    digest = content_digest(pkg_dir, shim=shim)
    tag, guid = digest[:_TAG_LENGTH], str(uuid.uuid5(GUID_NAMESPACE, digest))
    with tempfile.TemporaryDirectory(prefix=f"build_{model_name}_") as tmp:
        tmp = Path(tmp)
        shim_library = _compile_shim(tmp / f"{model_name}.so", guid) if shim else None
        staged_script, staged_pkg = _stage(pkg_dir, script, tag, tmp / "stage")
        _build_kernel(pkg_dir, staged_pkg)
        raw_fmu = _run_pythonfmu(staged_script, staged_pkg, tmp)
        with zipfile.ZipFile(raw_fmu) as raw:
            model_description = _rewrite_model_description(
                raw.read("modelDescription.xml"), interface, guid)
        extra = {
            "resources/requirements.txt": "".join(f"{r}\n" for r in RUNTIME_REQUIREMENTS),
            "documentation/externalDependencies.txt": external_dependencies(model_name,
                                                                            shim),
            "documentation/index.html": documentation_html(interface, guid),
        }
        target = out_dir / f"{model_name}.fmu"
        partial = out_dir / f".{model_name}.fmu.partial"
        try:
            _write_fmu(raw_fmu, partial, model_name, model_description, shim_library,
                       extra)
            os.replace(partial, target)
        finally:
            partial.unlink(missing_ok=True)
    return target


def build_all(out_dir: str | os.PathLike | None = None, *, shim: bool = True) -> list[Path]:
    """Build the plant and controller FMUs; see :func:`build_fmu`."""
    return [build_fmu(package, out_dir, shim=shim) for package in PACKAGES.values()]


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


def _run_pythonfmu(script: Path, pkg_dir: Path, tmp: Path) -> Path:
    """Run pythonfmu's builder on the slave script; return the FMU it wrote."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    # The slave imports its package by name (e.g. ``from fmu_plant import ...``).
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(pkg_dir.parent),
                                                      env.get("PYTHONPATH")]))
    dest = tmp / "pythonfmu"
    proc = subprocess.run(
        [sys.executable, "-c", _PYTHONFMU_STEP, str(script), str(dest), str(pkg_dir),
         json.dumps(PYTHONFMU_OPTIONS)],
        cwd=tmp, env=env, capture_output=True, text=True)
    fmus = list(dest.glob("*.fmu"))
    if proc.returncode != 0 or len(fmus) != 1:
        raise BuildError(f"pythonfmu failed to build {script.name}:\n{proc.stderr.strip()}")
    return fmus[0]


def shim_compile_command(library: Path, guid: str, extra_flags=()) -> list[str]:
    """The command that compiles the FMI status shim for an FMU of GUID ``guid``."""
    compiler = shlex.split(os.environ.get("CC", "cc"))
    headers = Path(fmpy.__file__).parent / "c-code"  # the official FMI 2.0 headers
    return [*compiler, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", *extra_flags,
            f"-I{headers}", f"-DSHIM_MODEL_GUID={json.dumps(guid)}",
            "-o", str(library), str(SHIM_SOURCE), "-ldl", "-pthread"]


def _compile_shim(library: Path, guid: str) -> Path:
    """Compile the FMI status shim into ``library`` and return that path."""
    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")):
        raise BuildError(f"the FMI status shim is only built for linux64, not "
                         f"{sys.platform}/{platform.machine()}; use --no-shim")
    command = shim_compile_command(library, guid)
    if not command[0] or shutil.which(command[0]) is None:
        raise BuildError(
            f"no C compiler found ({command[0] or 'CC is empty'}): the FMI status "
            "shim needs one (e.g. 'apt-get install gcc', or set CC); or build with "
            "--no-shim, at the price of fmi2OK instead of fmi2Error for bad inputs")
    proc = subprocess.run(command, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"compiling the FMI status shim failed ({shlex.join(command)}):\n"
                         f"{proc.stderr.strip()}")
    return library


# --------------------------------------------------------- build identity

def _package_files(pkg_dir: Path) -> list[Path]:
    """The files of a package that go into the FMU, sorted (no caches, no hidden files)."""
    return sorted(f for f in pkg_dir.rglob("*")
                  if f.is_file() and not _is_junk(f.relative_to(pkg_dir).as_posix()))


def content_digest(package: str | os.PathLike, *, shim: bool = True) -> str:
    """SHA-256 (hex) of everything a build of ``package`` is made from.

    Covers each file of the package (relative path and bytes), this build
    script, the shim source, the pythonfmu version, :data:`PYTHONFMU_OPTIONS`
    and whether the shim is used. Equal inputs give an equal digest, hence
    equal module names and GUID; any change (code, a default in the table)
    gives another.
    """
    pkg_dir = package_dir(package)
    h = hashlib.sha256()

    def feed(label: str, data: bytes) -> None:
        for part in (label.encode(), data):
            h.update(len(part).to_bytes(8, "little"))
            h.update(part)

    for f in _package_files(pkg_dir):
        feed(f"package/{f.relative_to(pkg_dir).as_posix()}", f.read_bytes())
    feed("build_fmus.py", Path(__file__).read_bytes())
    feed("shim", SHIM_SOURCE.read_bytes() if shim else b"no shim")
    feed("pythonfmu", importlib.metadata.version("pythonfmu").encode())
    feed("options", json.dumps(PYTHONFMU_OPTIONS, sort_keys=True).encode())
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


def _stage(pkg_dir: Path, script: Path, tag: str, stage: Path) -> tuple[Path, Path]:
    """Copy package and slave script under their build names; return both paths."""
    old, new = pkg_dir.name, f"{pkg_dir.name}_{tag}"
    staged_pkg = stage / new
    for f in _package_files(pkg_dir):
        if f == script or f.suffix == ".c":     # C sources are compiled, not shipped
            continue
        dest = staged_pkg / f.relative_to(pkg_dir)
        dest.parent.mkdir(parents=True, exist_ok=True)
        if f.suffix == ".py":
            dest.write_text(_rename_package(f.read_text(encoding="utf-8"), old, new, str(f)),
                            encoding="utf-8")
        else:
            shutil.copy2(f, dest)
    staged_pkg.mkdir(parents=True, exist_ok=True)
    staged_script = stage / f"{script.stem}_{tag}.py"
    staged_script.write_text(_rename_package(script.read_text(encoding="utf-8"), old, new,
                                             str(script)), encoding="utf-8")
    return staged_script, staged_pkg


def _build_kernel(pkg_dir: Path, staged_pkg: Path) -> Path | None:
    """Compile the package's optional kernel ``_kernel.c`` into the staged package.

    With the package's own ``native.build`` (the one compile command of the kernels),
    as ``_kernel<EXT_SUFFIX>`` of this Python. A failure only warns: the FMU then runs
    its pure-Python code, with the same results. Returns the library, or None.
    """
    source = pkg_dir / "_kernel.c"
    if not source.is_file():
        return None
    spec = importlib.util.spec_from_file_location(f"_native_of_{pkg_dir.name}",
                                                  pkg_dir / "native.py")
    native = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(native)
    target = staged_pkg / f"{native.KERNEL}{native.EXT_SUFFIX}"
    why = native.build(source, target)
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


def external_dependencies(model_name: str, shim: bool = True) -> str:
    """Text of ``documentation/externalDependencies.txt``."""
    needs = PYTHONFMU_LIBRARY_NEEDS
    requirements = "\n".join(f"    {r}" for r in RUNTIME_REQUIREMENTS)
    binary = (f"binaries/linux64/{model_name}.so is the project's FMI status shim (C, needs "
              f"glibc 2.17 or newer);\n  it loads pythonfmu {importlib.metadata.version('pythonfmu')}"
              f"'s library binaries/linux64/{model_name}_pythonfmu.so")
    if not shim:
        binary = f"binaries/linux64/{model_name}.so is pythonfmu's library"
    lines = [
        f"External dependencies of {model_name}.fmu",
        "=" * (26 + len(model_name)),
        "",
        "This FMU runs Python code (built with pythonfmu). needsExecutionTool is false: no",
        "separate tool is started, but the process that loads the FMU must provide:",
        "",
        f"1. A CPython {PYTHON_REQUIREMENT} interpreter, 64-bit Linux (x86_64):",
        f"   - {binary}, which needs",
        f"     glibc {needs['GLIBC']} or newer and libstdc++ with GLIBCXX_{needs['GLIBCXX']}",
        "     (GCC 12 or newer; e.g. Debian 12, Ubuntu 22.04+, RHEL/Alma/Rocky 10; not",
        "     Ubuntu 20.04, Debian 11 or RHEL 8/9 unless a newer libstdc++ is provided).",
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
        f"   or                  pythonfmu deploy -f {model_name}.fmu",
        "   The FMU bundles its own code and the pythonfmu package; nothing else is needed.",
        "",
        "Without them fmi2Instantiate returns NULL and logs (status fmi2Error) what to",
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


def documentation_html(interface: ModuleType, guid: str) -> str:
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
    return f"""<!DOCTYPE html>
<html lang="en">
<head><meta charset="utf-8"><title>{e(model)}</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:2px 6px;text-align:left}}</style>
</head>
<body>
<h1>{e(model)}</h1>
<p>{e(interface.MODEL_DESCRIPTION)}</p>
<p>FMI 2.0 co-simulation FMU built with pythonfmu by the spacerobot project.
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
return fmi2Error with a logged message naming the variable; the instance stays usable.</p>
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


def _rewrite_model_description(xml: bytes, interface: ModuleType, guid: str) -> bytes:
    """Return modelDescription.xml regenerated from pythonfmu's and the table."""
    source = ET.fromstring(xml)
    table = interface.VARIABLES
    model = interface.MODEL_NAME
    if source.get("modelName") != model:
        raise BuildError(f"the slave class is named {source.get('modelName')!r}, "
                         f"but MODEL_NAME is {model!r}")
    registered = source.findall("ModelVariables/ScalarVariable")
    if [sv.get("name") for sv in registered] != [var["name"] for var in table]:
        raise BuildError(f"{model}: the slave registers the variables "
                         f"{[sv.get('name') for sv in registered]}, but interface.VARIABLES "
                         f"lists {[var['name'] for var in table]} (same names, same order)")

    root = ET.Element("fmiModelDescription",
                      dict(source.attrib, description=interface.MODEL_DESCRIPTION, guid=guid))
    root.append(source.find("CoSimulation"))

    units = ET.SubElement(root, "UnitDefinitions")
    for name in dict.fromkeys(var["unit"] for var in table if var["type"] == "Real"):
        unit = ET.SubElement(units, "Unit", name=name)
        ET.SubElement(unit, "BaseUnit", {b: str(e) for b, e in parse_unit(name).items()})
    if not len(units):
        root.remove(units)

    if source.find("LogCategories") is not None:
        root.append(source.find("LogCategories"))
    ET.SubElement(root, "DefaultExperiment",
                  {key: repr(value) for key, value in DEFAULT_EXPERIMENT.items()})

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
        attrib = {"name": var["name"], "valueReference": sv.get("valueReference"),
                  "description": var["description"], "causality": var["causality"],
                  "variability": var["variability"]}
        value = {}
        if var["causality"] == "parameter":
            attrib["initial"] = "exact"
        elif var["causality"] == "output":
            attrib["initial"] = "calculated"
        if var["causality"] != "output":
            if not _same_start(slave_value.get("start"), var):
                raise BuildError(f"{where}: the slave starts at {slave_value.get('start')}, "
                                 f"the table at {var['start']!r}")
            value["start"] = _format_start(var)
        if var["type"] == "Real":
            value["unit"] = var["unit"]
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
               shim_library: Path | None, extra: dict[str, str]) -> None:
    """Write the final FMU from pythonfmu's archive, the new XML, the shim and ``extra``."""
    inner_name = f"{_PLATFORM_DIR}/{model_name}.so"
    with zipfile.ZipFile(raw_fmu) as raw, \
            zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as fmu:
        members = raw.namelist()
        if shim_library is not None and inner_name not in members:
            raise BuildError(f"pythonfmu wrote no {inner_name} into the FMU")
        clash = sorted(set(members) & set(extra))
        if clash:
            raise BuildError(f"{model_name}: the package itself ships {clash}, which the "
                             f"build generates; remove them from the package")
        fmu.writestr(_entry("modelDescription.xml"), model_description)
        for member in members:
            if member == "modelDescription.xml" or _is_junk(member) or member.endswith("/"):
                continue
            arcname = member
            if shim_library is not None and member == inner_name:
                arcname = f"{_PLATFORM_DIR}/{model_name}_pythonfmu.so"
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
                             "(logged errors then do not give fmi2Error)")
    args = parser.parse_args(argv)
    packages = [PACKAGES[args.only]] if args.only else list(PACKAGES.values())
    try:
        for package in packages:
            print(build_fmu(package, args.out, shim=not args.no_shim))
    except BuildError as exc:
        print(f"build_fmus: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
