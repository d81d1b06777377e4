"""Optional compiled kernels of the pure functions, with an automatic pure-Python fallback.

Part of the FMU runtime (``fmu_runtime``, staged into each FMU beside its model package;
docs/design.md, section 9). No FMI import, no model code.

A package's kernel is the CPython extension module ``_kernel`` compiled from
``<package>/_kernel.c`` against this Python's (and numpy's) headers (docs/design.md,
section 7):

* in an FMU it is compiled at build time (``build/build_fmus.py`` calls
  :func:`build_cached`, or :func:`build` when the cache cannot be written) and shipped
  in the package as ``_kernel<EXT_SUFFIX>``; the C source is not shipped, so the host
  that loads the FMU never compiles anything;
* in a source checkout (the in-process runner, the tests) it is compiled on first use
  into a cache folder (:func:`cache_dir`), named by the SHA-256 of the source, the
  compile command, the compiler and the Python it is built for, and reused after that;
  the FMU build takes its copy from the same cache (:func:`build_cached`).

Whenever the kernel is absent or unusable -- another Python version or platform than
the build's (the file name carries the ABI tag), no C compiler in a source checkout, a
failed compile or load, or ``SPACEROBOT_PURE_PYTHON=1`` in the environment -- :func:`load`
returns None and the pure-Python functions run instead, with the same results.
"""
import hashlib
import importlib.util
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

#: Set to a non-empty value other than "0" to run the pure-Python functions only.
PURE_PYTHON_ENV = "SPACEROBOT_PURE_PYTHON"

#: Flags of every kernel compile. -ffp-contract=off: no fused multiply-add, so each
#: operation rounds as Python's float arithmetic does; no -ffast-math, so sums are never
#: reordered (-O3 vectorises element-wise loops only, which rounds the same).
COMPILE_FLAGS = ("-O3", "-shared", "-fPIC", "-ffp-contract=off", "-fno-strict-aliasing")

KERNEL = "_kernel"
EXT_SUFFIX = sysconfig.get_config_var("EXT_SUFFIX") or ".so"


def compile_command(source, target) -> list:
    """The compiler command line that builds ``source`` into the extension ``target``."""
    cc = shlex.split(os.environ.get("CC", "cc")) or ["cc"]
    includes = [sysconfig.get_paths()["include"]]
    try:                                         # numpy's C API (the controller's kernel)
        import numpy
        includes.append(numpy.get_include())
    except ImportError:
        pass
    return [*cc, *COMPILE_FLAGS, *(f"-I{d}" for d in includes), "-o", str(target),
            str(source), "-lm"]


def build(source, target) -> str | None:
    """Compile ``source`` into ``target`` (atomically); None on success, else why not."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, partial = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    os.close(fd)
    try:
        proc = subprocess.run(compile_command(source, partial), capture_output=True, text=True)
    except OSError as exc:                       # no compiler
        os.unlink(partial)
        return str(exc)
    if proc.returncode != 0:
        os.unlink(partial)
        return (proc.stderr or proc.stdout).strip()[-2000:] or f"exit status {proc.returncode}"
    os.replace(partial, target)
    return None


def cache_dir() -> Path:
    """Where compiled kernels are kept ($XDG_CACHE_HOME/spacerobot/kernels)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "spacerobot" / "kernels"


def _compiler_identity(program: str) -> tuple:
    """The compiler that runs (resolved path, size, mtime): another compiler, or the same
    one upgraded, is another cache entry; no compiler at all is never a cache hit."""
    path = shutil.which(program)
    if path is None:
        return (program, None)
    st = os.stat(path)
    return (os.path.realpath(path), st.st_size, st.st_mtime_ns)


def cache_path(source, package: str) -> Path:
    """The cache file of ``source`` compiled for ``package``: named by the SHA-256 of the
    source, the compile command, the compiler, this Python and numpy."""
    source = Path(source)
    command = compile_command(source, "")         # imports numpy when it is installed
    numpy = sys.modules.get("numpy")
    digest = hashlib.sha256(source.read_bytes() + repr(
        (command, _compiler_identity(command[0]), sys.version, sys.executable,
         getattr(numpy, "__version__", None))).encode()).hexdigest()[:16]
    return cache_dir() / f"{package.replace('.', '_')}-{digest}{EXT_SUFFIX}"


def build_cached(source, package: str):
    """``(library, None)``: ``source`` compiled in the cache (:func:`cache_path`), on first
    use only; ``(None, why)`` if it does not compile (no compiler, a compile error).
    Raises OSError when the cache folder cannot be created or written."""
    built = cache_path(source, package)
    if built.is_file():
        return built, None
    why = build(source, built)
    return (None, why) if why is not None else (built, None)


def disabled() -> bool:
    """True when the environment asks for the pure-Python functions only."""
    return os.environ.get(PURE_PYTHON_ENV, "") not in ("", "0")


def load(package: str, package_file: str):
    """The kernel module of ``package`` (its ``__name__`` and ``__file__``), or None.

    Never raises: any problem means None, i.e. the pure-Python fallback.
    """
    if disabled():
        return None
    here = Path(package_file).resolve().parent
    built = here / f"{KERNEL}{EXT_SUFFIX}"
    try:
        if not built.is_file():
            source = here / f"{KERNEL}.c"
            if not source.is_file():
                return None
            built, _ = build_cached(source, package)
            if built is None:
                return None
        spec = importlib.util.spec_from_file_location(f"{package}.{KERNEL}", built)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    except Exception:  # noqa: BLE001 - an unusable kernel is the fallback, never an error
        return None
