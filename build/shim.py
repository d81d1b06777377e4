"""The FMI status shims (step 5 of build_fmus.py): their compile commands, the FMI 3.0
forwarders generated from the official headers, and running the compiler."""
from __future__ import annotations

import importlib.util
import json
import platform
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import fmpy

from .common import BUILD_DIR, NATIVE, RUNTIME_DIR, BuildError

#: The FMI 2.0 status shim's hand-written C; its plain forwarders are generated at build time
#: from fmpy's fmi2FunctionTypes.h (:func:`fmi2_forwarders`), never stored.
SHIM_SOURCE = BUILD_DIR / "fmi2_status_shim.c"
#: The FMI 3.0 status shim's hand-written C; its plain forwarders are generated at build
#: time from fmpy's fmi3FunctionTypes.h (:func:`fmi3_forwarders`), never stored.
SHIM3_SOURCE = BUILD_DIR / "fmi3_status_shim.c"
# Each shim source includes its parts, a header per concern, from this folder: shim_*.h
# shared by both versions, fmi2_shim_*.h / fmi3_shim_*.h its own (docs/design.md, section 9,
# "The shims' sources"); stage.shim_sources() hashes them all into the build's tag.


#: Optimisation of the status shims: forwarding glue with a few checks per call, where
#: -O1 compiles in about half the time of -O2 and runs as fast (docs/history.md).
SHIM_OPT = ("-O1",)

#: What the shims link. Before glibc 2.34 dlopen/dlsym/dladdr/dlerror/dlclose lived in
#: libdl.so.2 and pthread_once in libpthread.so.0; the shims bind them to those old
#: GLIBC_2.2.5 versions (.symver), and these flags name both libraries as NEEDED (on
#: glibc 2.34+ they are empty stubs), so the symbols resolve on an old glibc too
#: (tests/test_fmu_portability.py). A plain -ldl/-pthread links nothing on glibc 2.34+.
SHIM_LIBS = ("-Wl,--push-state,--no-as-needed", "-l:libdl.so.2", "-l:libpthread.so.0",
             "-Wl,--pop-state")


def python_min_minor() -> int:
    """The minor version of :data:`PYTHON_REQUIREMENT` (">=3.N"), compiled into the shims
    (the oldest Python they bring up in a host without one, shim_python.h)."""
    from .docs import PYTHON_REQUIREMENT  # here: docs imports targets, which imports us

    match = re.fullmatch(r">=3\.(\d+)", PYTHON_REQUIREMENT)
    if match is None:
        raise BuildError(f"PYTHON_REQUIREMENT {PYTHON_REQUIREMENT!r} is not '>=3.N'")
    return int(match.group(1))


def c_compiler() -> list[str]:
    """``$CC`` as a command (the kernels' compiler, fmu_runtime/native.py: default cc);
    a :class:`BuildError` naming the variable if it cannot be read as one."""
    try:
        return NATIVE.compiler()
    except ValueError as exc:
        raise BuildError(str(exc)) from None


def shim_compile_command(library: Path, guid: str, package: str, extra_flags=(),
                         states_dir: Path | None = None) -> list[str]:
    """The command that compiles the FMI status shim for an FMU of GUID ``guid``.

    ``package`` is the FMU's (staged) Python package; the shim's direct calls take the
    slave from its ``pythonfmu_compat`` (docs/design.md, section 9). ``states_dir`` gets
    the generated ``fmi2_states.h`` (:func:`write_state_table_header`) and
    ``fmi2_forwarders.h`` (:func:`fmi2_forwarders`; default: beside ``library``).
    """
    compiler = c_compiler()
    headers = Path(fmpy.__file__).parent / "c-code"  # the official FMI 2.0 headers
    states_dir = write_state_table_header(2, states_dir or Path(library).parent)
    (states_dir / "fmi2_forwarders.h").write_text(
        fmi2_forwarders((headers / "fmi2FunctionTypes.h").read_text(encoding="utf-8")),
        encoding="utf-8")
    return [*compiler, "-shared", "-fPIC", *SHIM_OPT, "-fvisibility=hidden", *extra_flags,
            f"-I{headers}", f"-I{states_dir}", f"-DSHIM_MODEL_GUID={json.dumps(guid)}",
            f"-DSHIM_PY_MODULE={json.dumps(package + '.pythonfmu_compat')}",
            f"-DSHIM_PYTHON_MIN_MINOR={python_min_minor()}",
            "-o", str(library), str(SHIM_SOURCE), *SHIM_LIBS]


def compile_shim(library: Path, guid: str, package: str, model_exchange: bool = False) -> Path:
    """Compile the FMI status shim into ``library`` and return that path (``package``: the
    staged runtime, see :func:`shim_compile_command`; ``model_exchange`` is ignored: the
    FMI 2.0 FMUs are Co-Simulation only)."""
    return run_compiler(shim_compile_command(library, guid, package), fmi2_functions())


def _typedef_names(header: str, prefix: str) -> list[str]:
    """The functions ``<prefix><Name>`` a header declares as ``<prefix><Name>TYPE``."""
    source = re.sub(r"/\*.*?\*/", " ", header, flags=re.S)
    return [prefix + name for name in re.findall(rf"\b{prefix}(\w+)TYPE\s*\(", source)]


def fmi2_functions() -> list[str]:
    """Every FMI 2.0 function a co-simulation FMU exports (fmpy's fmi2FunctionTypes.h: the
    common and the co-simulation functions, not the model-exchange ones)."""
    path = Path(fmpy.__file__).parent / "c-code" / "fmi2FunctionTypes.h"
    try:
        header = path.read_text(encoding="utf-8")
        me, cs = header.index("for Model Exchange"), header.index("for Co-Simulation")
    except (OSError, ValueError):
        raise BuildError(f"{path}: cannot read the FMI 2.0 function types (fmpy's headers)") from None
    return _typedef_names(header[:me] + header[cs:], "fmi2")


def fmi3_functions() -> list[str]:
    """Every FMI 3.0 function (fmpy's fmi3FunctionTypes.h): the FMI 3.0 shim exports all."""
    path = fmi3_headers() / "fmi3FunctionTypes.h"
    try:
        return _typedef_names(path.read_text(encoding="utf-8"), "fmi3")
    except OSError:
        raise BuildError(f"{path}: cannot read the FMI 3.0 function types (fmpy's headers)") from None


def check_compiler(program: str | None = None) -> None:
    """A :class:`BuildError` unless the shim can be compiled here: linux64 and a C compiler
    (``program``, default ``$CC``). The build calls it before anything else is built."""
    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")):
        raise BuildError(f"the FMI status shim is only built for linux64, not "
                         f"{sys.platform}/{platform.machine()}; use --no-shim")
    program = c_compiler()[0] if program is None else program
    if not program or shutil.which(program) is None:
        raise BuildError(
            f"no C compiler found ({program or 'CC is empty'}): the FMI status "
            "shim needs one (e.g. 'apt-get install gcc', or set CC); or build with "
            "--no-shim, at the price of fmi2OK/fmi3OK instead of fmi2Error/fmi3Error for bad inputs")


def run_compiler(command: list[str], exports=()) -> Path:
    """Run a shim compile command (its ``-o`` target is returned); clear errors otherwise.

    The compile has the time limit of the kernels' (``SPACEROBOT_CC_TIMEOUT``, see
    fmu_runtime/native.py) and what it wrote must be a whole ELF shared object of this
    machine that exports every function of ``exports`` and loads (in a child process):
    a compiler that hangs, fails or writes anything else fails the build, naming why."""
    check_compiler(command[0])
    try:
        timeout = NATIVE.compile_timeout()
    except ValueError as exc:
        raise BuildError(str(exc)) from None
    try:
        proc = NATIVE.run_bounded(command, timeout)
    except subprocess.TimeoutExpired:
        raise BuildError(f"compiling the FMI status shim did not finish within {timeout:g} s "
                         f"({shlex.join(command)}); the compiler was stopped (the limit is "
                         f"{NATIVE.TIMEOUT_ENV})") from None
    except OSError as exc:
        raise BuildError(f"cannot run the C compiler for the FMI status shim "
                         f"({shlex.join(command)}): {exc}") from None
    if proc.returncode != 0:
        raise BuildError(f"compiling the FMI status shim failed ({shlex.join(command)}):\n"
                         f"{(proc.stderr or proc.stdout).strip() or f'exit status {proc.returncode}'}")
    library = Path(command[command.index("-o") + 1])
    why = NATIVE.compiled_problem(library, exports, timeout)
    if why is not None:
        raise BuildError(f"compiling the FMI status shim ({shlex.join(command)}) exited 0, but "
                         f"what it wrote, {library.name}, {why}")
    return library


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
    out = [f"/* Generated by build/shim.py (state_table_header) from "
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
#: Functions written by hand in build/fmi3_status_shim.c and its fmi3_shim_*.h.
FMI3_HAND_WRITTEN = ("GetVersion", "SetDebugLogging", "InstantiateModelExchange",
                     "InstantiateCoSimulation", "InstantiateScheduledExecution", "FreeInstance",
                     "EnterInitializationMode", "DoStep", "GetFMUState", "SetFMUState",
                     "FreeFMUState", "SerializedFMUStateSize", "SerializeFMUState",
                     "DeserializeFMUState")


#: FMI 2.0 functions written by hand in build/fmi2_status_shim.c and its fmi2_shim_*.h (the others of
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
    out = ["/* Generated by build/shim.py (fmi2_forwarders) from fmi2FunctionTypes.h. */",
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
    out = ["/* Generated by build/shim.py (fmi3_forwarders) from fmi3FunctionTypes.h. */",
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


def fmi3_headers() -> Path:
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
    compiler = c_compiler()
    states_dir = write_state_table_header(3, forwarders_dir)
    return [*compiler, "-shared", "-fPIC", *SHIM_OPT, "-fvisibility=hidden", *extra_flags,
            f"-I{fmi3_headers()}", f"-I{forwarders_dir}", f"-I{states_dir}",
            f"-DSHIM_MODEL_TOKEN={json.dumps(token)}", f"-DSHIM_START_TIME_VR={start_time_vr}u",
            f"-DSHIM_PYTHON_MIN_MINOR={python_min_minor()}",
            f"-DSHIM_MODEL_EXCHANGE={int(model_exchange)}",
            "-o", str(library), str(SHIM3_SOURCE), *SHIM_LIBS]


def start_time_vr() -> int:
    """``START_TIME_VR`` of the runtime's pythonfmu_compat.py (the shim's start-time channel)."""
    path = RUNTIME_DIR / "pythonfmu_compat.py"
    match = re.search(r"^START_TIME_VR = (0x[0-9A-Fa-f]+|[0-9]+)$",
                      path.read_text(encoding="utf-8") if path.is_file() else "", re.M)
    if match is None:
        raise BuildError(f"{path} does not define START_TIME_VR (the FMI 3.0 shim needs it)")
    return int(match.group(1), 0)


def compile_shim3(library: Path, token: str, package: str, model_exchange: bool = True) -> Path:
    """Generate the forwarders and compile the FMI 3.0 status shim into ``library``.

    ``package`` (the staged runtime) is not compiled in: the FMI 3.0 shim makes no direct
    calls into Python; the argument is there so that both shims compile with one call.
    ``model_exchange``: the FMU's modelDescription declares Model Exchange.
    """
    header = fmi3_headers() / "fmi3FunctionTypes.h"
    if not header.is_file():
        raise BuildError(f"{header} is missing: the FMI 3.0 shim needs fmpy's FMI 3.0 headers")
    forwarders = library.parent / "fmi3_forwarders"
    forwarders.mkdir(exist_ok=True)
    (forwarders / "fmi3_forwarders.h").write_text(
        fmi3_forwarders(header.read_text(encoding="utf-8")), encoding="utf-8")
    command = shim3_compile_command(library, token, forwarders, start_time_vr(),
                                    model_exchange=model_exchange)
    return run_compiler(command, fmi3_functions())
