"""Checks of files and folders before anything runs: output folders, result names, FMUs.

Each helper returns the checked value (or a list of problems) or raises
:class:`orchestrator.errors.ConfigurationError` with a one-line message naming what was
given and what was expected. Values (numbers, Booleans, times, step multiples) are
checked by :mod:`orchestrator.values`.
"""
from __future__ import annotations

import functools
import os
import struct
import tempfile
import zipfile
import zlib
from pathlib import Path

from orchestrator.errors import ConfigurationError

# ELF header fields needed to see whether a shared library is whole (64/32-bit, LE/BE)
_ELF_MAGIC = b"\x7fELF"


def output_dir(path, what: str = "--out") -> Path:
    """A folder results can be written into: created if missing; refused if it is a file,
    cannot be created or is not writable (checked by creating a file in it)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigurationError(f"{what} {p} is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigurationError(f"{what} {p}: cannot create the folder: "
                                 f"{exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(prefix=".spacerobot-write-test-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigurationError(f"{what} {p}: cannot write into the folder: "
                                 f"{exc.strerror or exc}") from None
    return p


def result_name(name, what: str = "--name") -> str:
    """A file stem that stays inside the output folder: no path separators, not '.'/'..'."""
    text = str(name)
    bad = (not text.strip() or text in (".", "..") or "/" in text or "\\" in text
           or os.sep in text or (os.altsep and os.altsep in text) or "\0" in text)
    if bad:
        raise ConfigurationError(f"{what} must be a plain file name stem (no folders, not "
                                 f"'.' or '..'), got {text!r}; use --out for the folder")
    return text


def file_identity(path) -> tuple:
    """What identifies one version of a file: its resolved path, device, inode, size and
    modification and change times in ns. Any write, replacement or rename onto the path
    changes it."""
    p = Path(path)
    st = p.stat()
    return (str(p.resolve()), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def model_description(path):
    """fmpy's ModelDescription of the FMU archive ``path`` (not validated against the schema),
    read once per version of the file (:func:`file_identity`) and process; callers must not
    modify it. fmpy's exceptions pass through (nothing is cached for a file that fails)."""
    return _model_description(str(path), file_identity(path))


@functools.lru_cache(maxsize=64)
def _model_description(path: str, identity: tuple):
    from fmpy import read_model_description

    return read_model_description(path, validate=False)


# identities (file_identity + interface) of archives fmu_archive found nothing wrong with
_SOUND: set = set()


def fmu_archive(path, what: str = "FMU", shown=None, interface: str = "co-simulation") -> list[str]:
    """Problems that keep an FMU archive from loading, found without loading it: not a
    readable zip, no modelDescription.xml, no ``interface`` ("co-simulation" or "model
    exchange"), no binary for this platform (FMI 2.0 or 3.0 folder), a binary that is not a
    whole shared library (e.g. truncated), a pythonfmu FMU without its resources/.
    Empty list: loadable as far as can be seen from outside.

    An archive found sound is not read again in this process while its
    :func:`file_identity` stays the same (the whole-archive CRC test takes 14 ms for one of
    ours); one with problems is checked again at every call."""
    from fmpy import platform as fmpy_platform

    from orchestrator.cosim.fmi import binary_folder

    p = Path(path)
    if shown is not None:           # the name to print (e.g. the member of an SSP archive)
        return [m.replace(str(p), str(shown)) for m in fmu_archive(p, what, interface=interface)]
    if not p.is_file():
        return [f"{what} {p}: file not found"]
    if p.stat().st_size == 0:
        return [f"{what} {p} is not an FMU (the file is empty, 0 bytes)"]
    try:
        key = (*file_identity(p), interface)
    except OSError as exc:
        return [f"{what} {p}: cannot read the archive: {exc}"]
    if key in _SOUND:
        return []
    if not zipfile.is_zipfile(p):
        return [f"{what} {p} is not an FMU (not a zip archive)"]
    try:
        with zipfile.ZipFile(p) as z:
            names = set(z.namelist())
            bad = z.testzip()
            if bad is not None:
                return [f"{what} {p}: archive member {bad} is corrupt (CRC mismatch)"]
            if "modelDescription.xml" not in names:
                return [f"{what} cannot read modelDescription.xml of {p}: the archive has none"]
            try:
                md = model_description(p)
            except Exception as exc:  # noqa: BLE001 - fmpy raises many types
                return [f"{what} cannot read modelDescription.xml of {p}: {exc}"]
            kind = md.modelExchange if interface == "model exchange" else md.coSimulation
            if kind is None:
                return [f"{what} {p}: not a {interface} FMU"]
            ident = kind.modelIdentifier
            suffix = {"linux": ".so", "darwin": ".dylib", "win": ".dll"}
            ext = next((v for k, v in suffix.items() if fmpy_platform.startswith(k)), ".so")
            folder = binary_folder(md)
            lib = f"{folder}/{ident}{ext}"
            if lib not in names:
                return [f"{what} {p}: {lib} is missing (no binary for this platform)"]
            problems = []
            if ext == ".so":     # the model's library and any it loads from the same folder
                for member in sorted(n for n in names if n.startswith(f"{folder}/")
                                     and n.endswith(".so")):
                    why = _elf_problem(z.read(member))
                    if why:
                        problems.append(f"{what} {p}: {member} is not a whole shared library "
                                        f"({why})")
            tool = (md.generationTool or "").lower()
            if "pythonfmu" in tool and not any(n.startswith("resources/") for n in names):
                problems.append(f"{what} {p}: resources/ is missing (a pythonfmu FMU keeps its "
                                f"Python code there)")
            if not problems:
                _SOUND.add(key)
            return problems
    except (OSError, zipfile.BadZipFile, EOFError, zlib.error) as exc:   # zlib: a corrupt member
        return [f"{what} {p}: cannot read the archive (corrupt): {exc}"]


def fmu_problems(path, what: str = "FMU") -> list[str]:
    """Every problem found in an FMU archive of any origin (``spacerobot validate``):
    :func:`fmu_archive`'s (checked for co-simulation if the FMU offers it, else for model
    exchange) and fmpy.validation.validate_fmu's (schema, variables, structure). An
    archive that is no readable zip gets only the first kind (fmpy cannot open it)."""
    from fmpy.validation import validate_fmu

    p = Path(path)
    interface = "co-simulation"
    try:
        md = model_description(p)
        if md.coSimulation is None and md.modelExchange is not None:
            interface = "model exchange"
    except Exception:  # noqa: BLE001 - fmu_archive below names what is wrong
        md = None
    problems = fmu_archive(p, what, interface=interface)
    if md is None and problems:          # not an FMU fmpy can open: nothing more to check
        return problems
    try:
        found = validate_fmu(str(p))
    except Exception as exc:  # noqa: BLE001 - fmpy raises many types on bad input
        found = [f"fmpy.validation.validate_fmu failed: {type(exc).__name__}: {exc}"]
    return problems + [f for f in found if f not in problems]


def _elf_problem(data: bytes) -> str | None:
    """Why ``data`` is not a complete ELF file (None: header and tables fit in the file)."""
    if len(data) < 64 or data[:4] != _ELF_MAGIC:
        return "no ELF header"
    is64 = data[4] == 2
    end = "<" if data[5] == 1 else ">"
    if is64:
        phoff, shoff = struct.unpack_from(end + "QQ", data, 0x20)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(end + "HHHH", data, 0x36)
    else:
        phoff, shoff = struct.unpack_from(end + "II", data, 0x1C)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(end + "HHHH", data, 0x2A)
    n = len(data)
    if phoff + phentsize * phnum > n:
        return f"{n} bytes, program headers end at {phoff + phentsize * phnum}"
    if shoff + shentsize * shnum > n:
        return f"{n} bytes, section headers end at {shoff + shentsize * shnum}"
    # every loadable segment must be inside the file
    for i in range(phnum):
        off = phoff + i * phentsize
        if is64:
            ptype, _, p_offset, _, _, p_filesz = struct.unpack_from(end + "IIQQQQ", data, off)
        else:
            ptype, p_offset, _, _, p_filesz = struct.unpack_from(end + "IIIII", data, off)
        if ptype == 1 and p_offset + p_filesz > n:
            return f"{n} bytes, a loadable segment ends at {p_offset + p_filesz}"
    return None


def require_fmu(path, what: str = "FMU", interface: str = "co-simulation"):
    """ConfigurationError listing :func:`fmu_archive`'s problems, if any."""
    problems = fmu_archive(path, what, interface=interface)
    if problems:
        raise ConfigurationError("; ".join(problems))
