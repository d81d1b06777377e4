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

The build is split by job; this module is its entry point (the command line and the
public names) and runs the steps in order:

* ``common.py``: the folders, :class:`BuildError`, the project's packages, reading a
  package (its interface table, its files);
* ``targets.py``: what differs between FMI 2.0 and 3.0, one record per version
  (``FmiTarget``: tool, platform folder, script suffix, options, library needs, output
  sub-folder, error status, shim compiler, model-description writer);
* ``table.py``: the interface table's checks and the unit grammar (step 1);
* ``stage.py``: content identity and staging (step 2: :func:`content_digest`, the
  build names, the staged copy, the compiled kernel);
* ``tool.py``: pythonfmu / pythonfmu3 in a child process (step 3);
* ``description.py``: the modelDescription.xml writers (step 4);
* ``shim.py``: the status shims' compile commands and the generated FMI 3.0
  forwarders (step 5);
* ``docs.py``: requirements.txt, externalDependencies.txt and index.html (step 6);
* ``archive.py``: the FMU archive (steps 5 and 7).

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
host on most legal resource URIs, see ``build/fmi2_shim_uri.h``).
The shim exists for linux64 only, so the FMUs ship no Windows binary (pythonfmu's and
pythonfmu3's win64 DLLs are left out: without the shim a logged error would come back as OK
and a bad URI would reach pythonfmu unchecked); nothing of the FMUs has been run on Windows.
"""
from __future__ import annotations

import sys

if not __package__:
    # Run as a script (``python build/build_fmus.py``) or loaded by path: this folder is
    # the package ``spacerobot_build`` (pyproject.toml), whose modules import each other
    # relatively; import it from here, whichever one the interpreter has installed.
    import importlib.util
    from pathlib import Path

    _here = Path(__file__).resolve().parent
    if sys.path and Path(sys.path[0]).resolve() == _here:
        del sys.path[0]          # the build's modules are not top-level modules
    _package = sys.modules.get("spacerobot_build")
    if _package is None or [str(_here)] != [str(Path(p).resolve()) for p in _package.__path__]:
        _spec = importlib.util.spec_from_file_location(
            "spacerobot_build", _here / "__init__.py", submodule_search_locations=[str(_here)])
        _package = importlib.util.module_from_spec(_spec)
        sys.modules["spacerobot_build"] = _package
        _spec.loader.exec_module(_package)
    __package__ = "spacerobot_build"

import argparse  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402
import warnings  # noqa: E402
import zipfile  # noqa: E402
from pathlib import Path  # noqa: E402

from . import default_build_dir  # noqa: E402
from .archive import UNSHIPPED_BINARIES, binary_floors, install_fmu  # noqa: E402, F401
from .common import (  # noqa: E402, F401  (the public names of the build)
    BUILD_DIR,
    DEFAULT_EXPERIMENT,
    PACKAGES,
    REPO_ROOT,
    RUNTIME_DIR,
    BuildError,
    load_interface,
    package_dir,
)
from .docs import (  # noqa: E402, F401
    C_HOST_ENVIRONMENT,
    PYTHON_REQUIREMENT,
    RUNTIME_REQUIREMENTS,
    build_python_text,
    documentation_html,
    external_dependencies,
)
from .shim import (  # noqa: E402, F401
    FMI2_HAND_WRITTEN,
    FMI3_HAND_WRITTEN,
    FMI3_UNSUPPORTED,
    SHIM_LIBS,
    SHIM_OPT,
    check_compiler,
    fmi2_forwarders,
    fmi3_forwarders,
    shim3_compile_command,
    shim_compile_command,
    state_table_header,
    write_state_table_header,
)
from .stage import (  # noqa: E402, F401
    build_kernel,
    content_digest,
    identity,
    stage_sources,
    staged_name,
)
from .table import check_table, parse_unit, time_derivative_unit  # noqa: E402, F401
from .targets import (  # noqa: E402, F401
    FMI_CHOICES,
    FMI_VERSIONS,
    PYTHONFMU3_LIBRARY_NEEDS,
    PYTHONFMU3_OPTIONS,
    PYTHONFMU_LIBRARY_NEEDS,
    PYTHONFMU_OPTIONS,
    TARGETS,
    fmi_versions,
    output_dir,
    slave_script,
    target,
)
from .tool import run_pythonfmu  # noqa: E402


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
    fmi = target(fmi_version)
    pkg_dir = package_dir(package)
    interface = load_interface(pkg_dir)
    check_table(interface, pkg_dir.name)
    model_name = interface.MODEL_NAME
    script = slave_script(pkg_dir, fmi_version)
    if not script.is_file():
        raise BuildError(f"slave script {script} does not exist")
    out_dir = output_dir(out_dir, fmi_version)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not shim:
        warnings.warn(f"{model_name}: built without the FMI status shim; errors logged by "
                      f"the slave will not make FMI calls return {fmi.error}", stacklevel=2)

    if shim:
        check_compiler()          # (the shim is compiled after pythonfmu: say it first)
    tag, guid = identity(content_digest(pkg_dir, shim=shim, fmi_version=fmi_version))
    with tempfile.TemporaryDirectory(prefix=f"build_{model_name}_") as tmp:
        tmp = Path(tmp)
        staged_script, staged_pkg, staged_runtime = stage_sources(pkg_dir, script, tag,
                                                                  tmp / "stage")
        build_kernel(pkg_dir, staged_pkg)
        raw_fmu = run_pythonfmu(staged_script, [staged_pkg, staged_runtime], tmp, fmi_version)
        with zipfile.ZipFile(raw_fmu) as raw:
            model_description = fmi.model_description(raw.read("modelDescription.xml"),
                                                      interface, guid)
        shim_library = None
        if shim:                    # (after the modelDescription: does it have Model Exchange?)
            shim_library = fmi.compile_shim(tmp / f"{model_name}.so", guid,
                                            staged_name(RUNTIME_DIR, tag),
                                            b"<ModelExchange" in model_description)
        extra = {
            "resources/requirements.txt": "".join(f"{r}\n" for r in RUNTIME_REQUIREMENTS),
            **({"resources/build_python.txt": build_python_text()} if shim else {}),
            "documentation/externalDependencies.txt": external_dependencies(
                model_name, shim, fmi_version,
                binary_floors(raw_fmu, model_name, shim_library, fmi_version)),
            "documentation/index.html": documentation_html(interface, guid, fmi_version),
        }
        return install_fmu(raw_fmu, out_dir, model_name, model_description, shim_library,
                           extra, fmi_version)


def build_all(out_dir: str | os.PathLike | None = None, *, shim: bool = True,
              fmi_version: int = 2) -> list[Path]:
    """Build the plant and controller FMUs of one FMI version; see :func:`build_fmu`."""
    return [build_fmu(package, out_dir, shim=shim, fmi_version=fmi_version)
            for package in PACKAGES.values()]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=default_build_dir(),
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
