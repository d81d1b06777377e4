"""Optional compiled kernels of the pure functions, with an automatic pure-Python fallback.

Part of the FMU runtime (``fmu_runtime``, staged into each FMU beside its model package;
docs/design.md, section 9). No FMI import, no model code.

A package's kernel is the CPython extension module ``_kernel`` compiled from
``<package>/_kernel.c`` against this Python's (and numpy's) headers (docs/design.md,
section 7):

* in an FMU it is compiled at build time (``build/stage.py`` calls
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

No compiled file is loaded unverified. Its SHA-256 is recorded when it is made -- in an
FMU in the build's manifest ``resources/native.sha256`` (:data:`MANIFEST`: one
``<sha256>  <path in the FMU>`` line per compiled file, the format of ``sha256sum``), in
the cache in the entry's sidecar ``<entry>.sha256`` -- and it must match, and the file
must be a whole ELF shared object of this machine exporting what it is loaded for
(:func:`library_problem`), before it is opened. A file that fails is not opened: an
FMU's kernel falls back to the pure-Python code, a cache entry is compiled again (and
used once the new one verifies). Every compile runs with a time limit
(:func:`compile_timeout`, in its own process group, killed whole at the limit) and its
output is verified the same way and loaded once in a child process before it is kept.
Why the last :func:`load` or :func:`build_cached` did not use a file it found or could
have compiled is in :data:`LAST_PROBLEM` (and per package in :data:`PROBLEMS`), for the
caller to warn about; None means nothing was wrong.
"""
import hashlib
import importlib.util
import math
import os
import shlex
import shutil
import signal
import struct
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

#: The seconds a compile may take (an environment variable; default
#: :data:`DEFAULT_TIMEOUT`): a compiler still running then is stopped, with its children.
TIMEOUT_ENV = "SPACEROBOT_CC_TIMEOUT"
DEFAULT_TIMEOUT = 60.0

#: The manifest of an FMU's compiled files, in its ``resources/`` folder (written by the
#: build): ``<sha256>  <path from the FMU's root>`` per line.
MANIFEST = "native.sha256"
#: A cache entry's SHA-256 is in the file of its name plus this suffix.
SIDECAR_SUFFIX = ".sha256"

#: Why the last :func:`load` or :func:`build_cached` did not use a compiled file it found
#: or could have compiled (damaged, unverifiable, a compile that failed or hung), or that
#: it compiled a damaged cache entry again; None when nothing was wrong.
LAST_PROBLEM = None
#: The same per package (the ``package`` argument), for every package seen so far.
PROBLEMS = {}

# How a child process checks that a library loads (dlopen, all symbols bound now).
_PROBE = "import ctypes, sys\nctypes.CDLL(sys.argv[1])\n"


def compiler() -> list:
    """The C compiler command: ``$CC`` split as the shell would (default and empty: cc);
    ValueError naming the variable if it cannot be split (e.g. an unclosed quote)."""
    text = os.environ.get("CC", "cc")
    try:
        return shlex.split(text) or ["cc"]
    except ValueError as exc:
        raise ValueError(f"CC={text!r} cannot be read as a command ({exc})") from None


def compile_command(source, target) -> list:
    """The compiler command line that builds ``source`` into the extension ``target``."""
    cc = compiler()
    includes = [sysconfig.get_paths()["include"]]
    try:                                         # numpy's C API (the controller's kernel)
        import numpy
        includes.append(numpy.get_include())
    except ImportError:
        pass
    return [*cc, *COMPILE_FLAGS, *(f"-I{d}" for d in includes), "-o", str(target),
            str(source), "-lm"]


def compile_timeout() -> float:
    """The time limit of a compile in s (:data:`TIMEOUT_ENV`, default
    :data:`DEFAULT_TIMEOUT`); ValueError naming the variable for a value that is not a
    positive number of seconds."""
    text = os.environ.get(TIMEOUT_ENV, "").strip()
    if not text:
        return DEFAULT_TIMEOUT
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{TIMEOUT_ENV}={text!r}: expected a positive number of seconds")
    return value


def run_bounded(command, timeout: float, **kwargs) -> subprocess.CompletedProcess:
    """Run ``command`` (text output captured) in its own process group; at ``timeout``
    seconds, or when the caller is interrupted, the whole group is killed and
    :class:`subprocess.TimeoutExpired` (or the interruption) raised. OSError if it cannot
    be started."""
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL, text=True, errors="replace",
                            start_new_session=True, **kwargs)
    try:
        out, err = proc.communicate(timeout=timeout)
    except BaseException:
        _kill_group(proc)
        raise
    return subprocess.CompletedProcess(command, proc.returncode, out, err)


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except OSError:
        pass
    try:
        proc.communicate(timeout=5)
    except subprocess.TimeoutExpired:     # a child that left the group keeps the pipes open
        for stream in (proc.stdout, proc.stderr):
            stream.close()
        proc.wait()


def _exit_reason(proc: subprocess.CompletedProcess) -> str:
    text = (proc.stderr or proc.stdout or "").strip()[-2000:]
    if proc.returncode < 0:
        try:
            name = signal.Signals(-proc.returncode).name
        except ValueError:
            name = f"signal {-proc.returncode}"
        return f"killed by {name}" + (f": {text}" if text else "")
    return text or f"exit status {proc.returncode}"


# ------------------------------------------------------------------ ELF


_ELF_HEADER = {2: ("Q", 0x20, 0x36, 56, 64), 1: ("I", 0x1C, 0x2A, 32, 40)}


def _machine_of_this_python():
    try:
        with open(sys.executable, "rb") as f:
            head = f.read(20)
    except OSError:
        return None
    if len(head) < 20 or head[:4] != b"\x7fELF" or head[5] not in (1, 2):
        return None
    return struct.unpack_from("<H" if head[5] == 1 else ">H", head, 0x12)[0]


#: ``e_machine`` of this interpreter's own executable (None where it is not ELF).
MACHINE = _machine_of_this_python()


def elf_problem(data: bytes, machine=None) -> "str | None":
    """Why ``data`` is not a whole ELF shared object (None: it is): its header, program and
    section header tables and every loadable segment lie inside the file, its type is a
    shared object; with ``machine``, built for that ``e_machine``."""
    n = len(data)
    if n < 64 or data[:4] != b"\x7fELF":
        return f"no ELF header ({n} bytes)"
    if data[4] not in _ELF_HEADER or data[5] not in (1, 2):
        return "not a valid ELF class or byte order"
    word, offsets, counts, phsize, shsize = _ELF_HEADER[data[4]]
    end = "<" if data[5] == 1 else ">"
    e_type, e_machine = struct.unpack_from(end + "HH", data, 0x10)
    phoff, shoff = struct.unpack_from(end + 2 * word, data, offsets)
    phentsize, phnum, shentsize, shnum = struct.unpack_from(end + "HHHH", data, counts)
    if e_type != 3:
        return f"an ELF file of type {e_type}, not a shared object (3)"
    if machine is not None and e_machine != machine:
        return f"built for ELF machine {e_machine}, this one is {machine}"
    if (phnum and phentsize < phsize) or (shnum and shentsize < shsize):
        return "malformed ELF header tables"
    if phoff + phentsize * phnum > n:
        return f"{n} bytes, program headers end at {phoff + phentsize * phnum}"
    if shoff + shentsize * shnum > n:
        return f"{n} bytes, section headers end at {shoff + shentsize * shnum}"
    for i in range(phnum):
        off = phoff + i * phentsize
        if word == "Q":
            ptype, _, p_offset, _, _, p_filesz = struct.unpack_from(end + "IIQQQQ", data, off)
        else:
            ptype, p_offset, _, _, p_filesz = struct.unpack_from(end + "IIIII", data, off)
        if ptype == 1 and p_offset + p_filesz > n:
            return f"{n} bytes, a loadable segment ends at {p_offset + p_filesz}"
    return None


def elf_exports(data: bytes) -> set:
    """The functions a whole ELF shared object (:func:`elf_problem` is None) defines and
    exports in its dynamic symbol table (global or weak, default or protected visibility);
    an empty set when it has none or the table cannot be read."""
    try:
        word, _, _, _, _ = _ELF_HEADER[data[4]]
        end = "<" if data[5] == 1 else ">"
        shoff = struct.unpack_from(end + word, data, 0x28 if word == "Q" else 0x20)[0]
        shentsize, shnum = struct.unpack_from(end + "HH", data, 0x3A if word == "Q" else 0x2E)
        layout = end + ("IIQQQQIIQQ" if word == "Q" else "IIIIIIIIII")

        def section(i):
            # name, type, flags, addr, offset, size, link, info, addralign, entsize
            return struct.unpack_from(layout, data, shoff + i * shentsize)

        names = set()
        for i in range(shnum):
            _, sh_type, _, _, offset, size, link, _, _, entsize = section(i)
            if sh_type != 11 or not entsize or link >= shnum:     # SHT_DYNSYM
                continue
            strings = section(link)
            str_off, str_end = strings[4], strings[4] + strings[5]
            for k in range(size // entsize):
                at = offset + k * entsize
                if word == "Q":
                    st_name, st_info, st_other, st_shndx = struct.unpack_from(end + "IBBH", data, at)
                else:
                    st_name, _, _, st_info, st_other, st_shndx = struct.unpack_from(
                        end + "IIIBBH", data, at)
                if (st_shndx == 0 or st_info >> 4 not in (1, 2) or (st_info & 0xF) not in (2, 10)
                        or (st_other & 3) not in (0, 3)):
                    continue
                start = str_off + st_name
                stop = data.find(b"\0", start, str_end)
                if stop > start:
                    names.add(data[start:stop].decode("ascii", "replace"))
        return names
    except (struct.error, KeyError, IndexError):
        return set()


#: How native files begin: ELF, PE (Windows), Mach-O (32/64-bit, both byte orders, fat).
NATIVE_MAGIC = (b"\x7fELF", b"MZ", b"\xfe\xed\xfa\xce", b"\xfe\xed\xfa\xcf", b"\xce\xfa\xed\xfe",
                b"\xcf\xfa\xed\xfe", b"\xca\xfe\xba\xbe")
#: How the names of native libraries end.
NATIVE_SUFFIXES = (".so", ".dll", ".dylib")


def is_native(name: str, data: bytes) -> bool:
    """Whether a file (an FMU's entry) is native code, by its name or its first bytes: what
    a manifest (:data:`MANIFEST`) lists."""
    return name.endswith(NATIVE_SUFFIXES) or data.startswith(NATIVE_MAGIC)


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def library_problem(path, sha256=None, exports=()) -> "str | None":
    """Why the file ``path`` must not be loaded (None: it may): unreadable, not the
    SHA-256 ``sha256`` (when given), not a whole ELF shared object of this machine
    (:func:`elf_problem`), or not exporting each function of ``exports``. The reason
    reads after the file's name ("<path> <reason>")."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    if sha256 is not None and sha256_hex(data) != sha256:
        return (f"does not match its recorded SHA-256 ({len(data)} bytes, SHA-256 "
                f"{sha256_hex(data)[:16]}..., recorded {str(sha256)[:16]}...): damaged or replaced")
    why = elf_problem(data, MACHINE)
    if why is not None:
        return f"is not a whole shared library of this machine ({why})"
    missing = sorted(set(exports) - elf_exports(data))
    if missing:
        return f"does not export {', '.join(missing)}"
    return None


def probe_load(path, timeout: float) -> "str | None":
    """Why ``path`` does not load in a child process of this Python (None: it does)."""
    try:
        proc = run_bounded([sys.executable, "-c", _PROBE, str(path)], timeout)
    except subprocess.TimeoutExpired:
        return f"loading it did not finish within {timeout:g} s"
    except OSError as exc:
        return f"cannot start {sys.executable} to load it: {exc}"
    return None if proc.returncode == 0 else f"it does not load: {_exit_reason(proc)}"


def compiled_problem(library, exports=(), timeout=None) -> "str | None":
    """Why a freshly compiled ``library`` is not what was asked for (None: it is):
    :func:`library_problem` (no recorded SHA-256 yet), then a load in a child process."""
    why = library_problem(library, exports=exports)
    if why is None:
        why = probe_load(library, compile_timeout() if timeout is None else timeout)
    return why


def parse_manifest(text: str) -> dict:
    """``{path: sha256}`` of the lines of a manifest (:data:`MANIFEST`); lines that are not
    ``<64 hex digits> <path>`` are ignored."""
    entries = {}
    for line in text.splitlines():
        digest, _, name = line.strip().partition(" ")
        name = name.strip().lstrip("*")
        if len(digest) == 64 and name and all(c in "0123456789abcdef" for c in digest.lower()):
            entries[name] = digest.lower()
    return entries


def manifest_text(entries: dict) -> str:
    """The text of a manifest listing ``{path: sha256}`` (sorted by path)."""
    return "".join(f"{digest}  {name}\n" for name, digest in sorted(entries.items()))


def _note(package: str, why) -> None:
    global LAST_PROBLEM
    LAST_PROBLEM = why
    if why is None:
        PROBLEMS.pop(package, None)
    else:
        PROBLEMS[package] = why


# ------------------------------------------------------------------ compile and cache


def build(source, target, exports=(), record=False) -> "str | None":
    """Compile ``source`` into ``target`` (atomically); None on success, else why not.

    The compile runs with :func:`compile_timeout`; its output must pass
    :func:`compiled_problem` (a whole shared library of this machine exporting
    ``exports`` that loads in a child process) before it replaces ``target``. With
    ``record``, the library's SHA-256 is written into ``target``'s sidecar first.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, partial = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    os.close(fd)
    try:
        try:
            timeout = compile_timeout()
            command = compile_command(source, partial)
        except ValueError as exc:
            return str(exc)
        try:
            proc = run_bounded(command, timeout)
        except OSError as exc:                   # no compiler
            return str(exc)
        except subprocess.TimeoutExpired:
            return (f"the C compiler ({command[0]}) did not finish within {timeout:g} s "
                    f"(the limit is {TIMEOUT_ENV}); it was stopped")
        if proc.returncode != 0:
            return _exit_reason(proc)
        why = compiled_problem(partial, exports, timeout)
        if why is not None:
            return f"the C compiler ({command[0]}) exited 0, but its output {why}"
        if record:
            _write_atomically(sidecar(target), sha256_hex(Path(partial).read_bytes()) + "\n")
        os.replace(partial, target)
        return None
    finally:
        if os.path.exists(partial):
            os.unlink(partial)


def _write_atomically(path: Path, text: str) -> None:
    fd, partial = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(text)
        os.replace(partial, path)
    finally:
        if os.path.exists(partial):
            os.unlink(partial)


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


def sidecar(entry) -> Path:
    """The file holding the SHA-256 of the cache entry ``entry``."""
    entry = Path(entry)
    return entry.with_name(entry.name + SIDECAR_SUFFIX)


def _recorded(entry: Path):
    try:
        digest = sidecar(entry).read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError):
        return None
    return digest if len(digest) == 64 else None


def build_cached(source, package: str, exports=()):
    """``(library, None)``: ``source`` compiled in the cache (:func:`cache_path`), on first
    use only; ``(None, why)`` if it does not compile (no compiler, a compile error, a
    compiler that hangs or writes something else than a loadable library).

    A cache entry is used only if it matches the SHA-256 of its sidecar and passes
    :func:`library_problem` (with ``exports``); otherwise it is compiled again (silently
    when it merely has no sidecar, e.g. made before sidecars existed; with
    :data:`LAST_PROBLEM` saying why when it does not match). Raises OSError when the
    cache folder cannot be created or written, ValueError for a ``$CC`` that is no
    command (:func:`compiler`)."""
    built = cache_path(source, package)
    damaged = None
    if built.is_file():
        recorded = _recorded(built)
        if recorded is not None:
            damaged = library_problem(built, recorded, exports)
            if damaged is None:
                _note(package, None)
                return built, None
    why = build(source, built, exports=exports, record=True)
    if why is not None:
        _note(package, f"{Path(source).name} was not compiled: {why}" if damaged is None
              else f"the cached {built} {damaged}, and compiling it again failed: {why}")
        return None, why
    _note(package, None if damaged is None else
          f"the cached {built} {damaged}; it was compiled again")
    return built, None


def disabled() -> bool:
    """True when the environment asks for the pure-Python functions only."""
    return os.environ.get(PURE_PYTHON_ENV, "") not in ("", "0")


def _manifest_digest(library: Path):
    """The SHA-256 the FMU's manifest records for ``library``, which lies in a package
    folder of the FMU's resources/ (None: no manifest, or no line for it)."""
    try:
        text = (library.parent.parent / MANIFEST).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    return parse_manifest(text).get(f"resources/{library.parent.name}/{library.name}")


def load(package: str, package_file: str):
    """The kernel module of ``package`` (its ``__name__`` and ``__file__``), or None.

    Never raises: any problem means None, i.e. the pure-Python fallback, with the reason
    in :data:`LAST_PROBLEM` (and ``PROBLEMS[package]``) when a kernel exists or could be
    compiled but is not used. A kernel shipped beside the package (an FMU) is loaded only
    if the FMU's manifest records its SHA-256 and it matches; in a source checkout (the
    C source beside the package) the kernel comes from the cache (:func:`build_cached`).
    """
    _note(package, None)
    if disabled():
        return None
    here = Path(package_file).resolve().parent
    built = here / f"{KERNEL}{EXT_SUFFIX}"
    source = here / f"{KERNEL}.c"
    exports = (f"PyInit_{KERNEL}",)
    try:
        if built.is_file() and not source.is_file():
            recorded = _manifest_digest(built)
            why = ("has no SHA-256 in the FMU's resources/" + MANIFEST if recorded is None
                   else library_problem(built, recorded, exports))
            if why is not None:
                _note(package, f"the compiled kernel {built} {why}; running the Python code")
                return None
        else:
            if not source.is_file():
                return None
            built, why = build_cached(source, package, exports)
            if built is None:
                return None
        spec = importlib.util.spec_from_file_location(f"{package}.{KERNEL}", built)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    except Exception as exc:  # noqa: BLE001 - an unusable kernel is the fallback, never an error
        _note(package, f"the compiled kernel of {package} did not load ({type(exc).__name__}: "
                       f"{exc}); running the Python code")
        return None
