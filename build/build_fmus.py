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
2. runs pythonfmu's ``FmuBuilder.build_FMU`` on the slave script
   ``<pkg>/<MODEL_NAME>.py`` in a child process (so the build never imports
   slave code into the caller), bundling only ``<pkg>`` itself;
3. rewrites modelDescription.xml from the table, so that
   ``fmpy.validation.validate_fmu`` reports no problem: units and
   ``UnitDefinitions`` (SI base-unit exponents), descriptions, parameters
   ``fixed``/``tunable`` with ``initial="exact"``, outputs
   ``initial="calculated"``, ``DefaultExperiment`` (0 to 20 s, step 1e-3 s),
   ``ModelStructure/Outputs`` with the direct dependencies from ``depends_on``,
   and ``ModelStructure/InitialUnknowns`` listing every output (dependencies:
   its ``depends_on`` inputs and all parameters). The variable names, order,
   types, causalities and start values registered by the slave class must
   agree with the table, otherwise the build fails;
4. installs the FMI status shim (``build/fmi2_status_shim.c``, compiled with
   the C compiler ``$CC``, default ``cc``) as ``binaries/linux64/<MODEL_NAME>.so``
   and ships pythonfmu's own library beside it as
   ``binaries/linux64/<MODEL_NAME>_pythonfmu.so``; drops ``__pycache__``,
   ``*.pyc`` and hidden files from the archive.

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

An error logged while no FMI call is running (e.g. in ``__init__``) is
delivered with, and fails, the next call that reaches Python. Without the shim
(``--no-shim``) logged errors are only messages: the calls return ``fmi2OK``.
The shim exists for linux64 only; pythonfmu's win64 library is shipped as it is.
"""
from __future__ import annotations

import argparse
import importlib.util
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

    with tempfile.TemporaryDirectory(prefix=f"build_{model_name}_") as tmp:
        tmp = Path(tmp)
        shim_library = _compile_shim(tmp / f"{model_name}.so") if shim else None
        raw_fmu = _run_pythonfmu(script, pkg_dir, tmp)
        with zipfile.ZipFile(raw_fmu) as raw:
            model_description = _rewrite_model_description(
                raw.read("modelDescription.xml"), interface)
        target = out_dir / f"{model_name}.fmu"
        partial = out_dir / f".{model_name}.fmu.partial"
        try:
            _write_fmu(raw_fmu, partial, model_name, model_description, shim_library)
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


def _compile_shim(library: Path) -> Path:
    """Compile the FMI status shim into ``library`` and return that path."""
    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")):
        raise BuildError(f"the FMI status shim is only built for linux64, not "
                         f"{sys.platform}/{platform.machine()}; use --no-shim")
    compiler = shlex.split(os.environ.get("CC", "cc"))
    if not compiler or shutil.which(compiler[0]) is None:
        raise BuildError(
            f"no C compiler found ({' '.join(compiler) or 'CC is empty'}): the FMI status "
            "shim needs one (e.g. 'apt-get install gcc', or set CC); or build with "
            "--no-shim, at the price of fmi2OK instead of fmi2Error for bad inputs")
    headers = Path(fmpy.__file__).parent / "c-code"  # the official FMI 2.0 headers
    command = [*compiler, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", f"-I{headers}",
               "-o", str(library), str(SHIM_SOURCE), "-ldl", "-pthread"]
    proc = subprocess.run(command, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"compiling the FMI status shim failed ({shlex.join(command)}):\n"
                         f"{proc.stderr.strip()}")
    return library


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


def _rewrite_model_description(xml: bytes, interface: ModuleType) -> bytes:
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
                      dict(source.attrib, description=interface.MODEL_DESCRIPTION))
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


def _write_fmu(raw_fmu: Path, target: Path, model_name: str, model_description: bytes,
               shim_library: Path | None) -> None:
    """Write the final FMU from pythonfmu's archive, the new XML and the shim."""
    inner_name = f"{_PLATFORM_DIR}/{model_name}.so"
    with zipfile.ZipFile(raw_fmu) as raw, \
            zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as fmu:
        members = raw.namelist()
        if shim_library is not None and inner_name not in members:
            raise BuildError(f"pythonfmu wrote no {inner_name} into the FMU")
        for member in members:
            if member == "modelDescription.xml" or _is_junk(member):
                continue
            arcname = member
            if shim_library is not None and member == inner_name:
                arcname = f"{_PLATFORM_DIR}/{model_name}_pythonfmu.so"
            fmu.writestr(arcname, raw.read(member))
        fmu.writestr("modelDescription.xml", model_description)
        if shim_library is not None:
            fmu.write(shim_library, inner_name)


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
