"""Checks of files and folders before anything runs: output folders, result names, FMUs.

Each helper returns the checked value (or a list of problems) or raises
:class:`orchestrator.errors.ConfigurationError` with a one-line message naming what was
given and what was expected. Values (numbers, Booleans, times, step multiples) are
checked by :mod:`orchestrator.values`.
"""
from __future__ import annotations

import contextlib
import functools
import os
import tempfile
import zipfile
from pathlib import Path

from fmu_runtime import native
from orchestrator.errors import ConfigurationError

#: Where an FMU built by this project lists the SHA-256 of each of its native files.
MANIFEST = f"resources/{native.MANIFEST}"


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


# archives from strangers (FMUs, SSPs) are refused past these before anything is extracted
# or decompressed: the sum of the members' uncompressed sizes and the number of members.
# Raised with the environment variables SPACEROBOT_MAX_ARCHIVE_BYTES (bytes, or with a
# suffix K, M, G: "4G") and SPACEROBOT_MAX_ARCHIVE_ENTRIES (docs/errors.md).
DEFAULT_MAX_ARCHIVE_BYTES = 2 ** 30          # 1 GiB (the project's FMUs: about 1 MB each)
DEFAULT_MAX_ARCHIVE_ENTRIES = 10_000         # (the project's FMUs: about 30 members)
_UNITS = {"": 1, "K": 2 ** 10, "M": 2 ** 20, "G": 2 ** 30, "T": 2 ** 40}


def _limit(env: str, default: int, sizes: bool) -> int:
    text = os.environ.get(env, "").strip()
    if not text:
        return default
    body, unit = text.upper().rstrip("IB"), ""
    if sizes and body and body[-1] in _UNITS:
        body, unit = body[:-1], body[-1]
    try:
        n = int(float(body) * _UNITS[unit])
    except (ValueError, OverflowError):
        n = 0
    if n < 1:
        raise ConfigurationError(f"{env}={text!r}: expected a positive "
                                 + ("size in bytes (e.g. 4G)" if sizes else "integer"))
    return n


def archive_limits() -> tuple[int, int]:
    """(most uncompressed bytes, most members) an FMU or SSP archive may have."""
    return (_limit("SPACEROBOT_MAX_ARCHIVE_BYTES", DEFAULT_MAX_ARCHIVE_BYTES, True),
            _limit("SPACEROBOT_MAX_ARCHIVE_ENTRIES", DEFAULT_MAX_ARCHIVE_ENTRIES, False))


def _member_problem(info: zipfile.ZipInfo) -> str | None:
    """Why one member may not be extracted (None: a plain file or folder inside)."""
    import stat

    name = info.filename
    parts = name.replace("\\", "/").split("/")
    if "\0" in name:
        return f"member {name!r} has a NUL in its name"
    if name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":") or ".." in parts:
        return f"member {name!r} lies outside the archive's folder"
    if "\\" in name:
        return f"member {name!r} has a backslash in its name"
    mode = info.external_attr >> 16
    if info.create_system == 3 and mode:          # made on Unix: the file type counts
        kind = stat.S_IFMT(mode)
        if stat.S_ISLNK(mode):
            return f"member {name!r} is a symbolic link"
        if kind and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
            return f"member {name!r} is a device, FIFO or socket, not a file"
    return None


def archive_problems(z: zipfile.ZipFile, path, what: str = "archive",
                     nested: bool = True) -> list[str]:
    """What makes an archive unsafe to extract, read from its directory alone (nothing is
    decompressed): more members or more uncompressed bytes than :func:`archive_limits`,
    a member outside the archive's folder (an absolute name, a drive, ``..``), a link, a
    device. ``nested``: the FMUs inside (an SSP's) are checked the same way, within the
    same budget. Each problem names the archive."""
    max_bytes, max_entries = archive_limits()
    infos = z.infolist()
    env = ("raise the limit with SPACEROBOT_MAX_ARCHIVE_ENTRIES" if len(infos) > max_entries
           else "")
    if len(infos) > max_entries:
        return [f"{what} {path} has {len(infos):,} members, more than the limit of "
                f"{max_entries:,} ({env} if the archive is trusted)"]
    total = sum(i.file_size for i in infos)
    if total > max_bytes:
        return [f"{what} {path} unpacks to {total:,} bytes, more than the limit of "
                f"{max_bytes:,} (an archive bomb? raise the limit with "
                f"SPACEROBOT_MAX_ARCHIVE_BYTES if the archive is trusted); nothing was "
                f"extracted"]
    problems = [f"{what} {path}: {why}; nothing was extracted"
                for why in map(_member_problem, infos) if why]
    if problems or not nested:
        return problems
    for info in infos:
        if info.filename.lower().endswith(".fmu") and not info.is_dir():
            import io

            try:
                with zipfile.ZipFile(io.BytesIO(z.read(info))) as inner:
                    problems += archive_problems(inner, f"{path}:{info.filename}", what,
                                                 nested=False)
            except (zipfile.BadZipFile, OSError, EOFError, ValueError):
                continue          # not a zip: the FMU checks say so
    return problems


def check_archive(path, what: str = "archive") -> Path:
    """ConfigurationError listing :func:`archive_problems` of the archive ``path``."""
    p = Path(path)
    try:
        with zipfile.ZipFile(p) as z:
            problems = archive_problems(z, p, what)
    except (zipfile.BadZipFile, EOFError, RuntimeError, NotImplementedError, ValueError) as exc:
        raise ConfigurationError(f"{what} {p} is not a readable zip archive: {exc}") from None
    if problems:
        raise ConfigurationError("; ".join(problems))
    return p


def safe_extract(path, folder, what: str = "FMU") -> str:
    """Extract the archive ``path`` into ``folder`` after :func:`check_archive` (fmpy's
    ``extract`` checks names only). Returns the folder."""
    check_archive(path, what)
    try:
        with zipfile.ZipFile(path) as z:
            z.extractall(folder)
    except (zipfile.BadZipFile, EOFError, RuntimeError, NotImplementedError) as exc:
        raise ConfigurationError(f"{what} {path} cannot be extracted: {exc}") from None
    return str(folder)


@contextlib.contextmanager
def writing(path):
    """Around writing the file ``path``: an OSError without a file name (a full disk,
    ENOSPC, raised by a write or a flush) gets ``path`` as its file name, so the command's
    one-line message names what could not be written (exit 2, docs/errors.md)."""
    try:
        yield
    except OSError as exc:
        if exc.filename is None and exc.errno is not None:
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        raise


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
    whole shared library (e.g. truncated) or, in an FMU with a manifest
    (:data:`MANIFEST`), that is not listed there or does not match its SHA-256, a
    pythonfmu FMU without its resources/. Empty list: loadable as far as can be seen from
    outside. (Its other native files, the kernels its Python code loads, are checked by
    its runtime before they are loaded, and by :func:`native_problems`.)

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
            unsafe = archive_problems(z, p, what)    # before anything is decompressed
            if unsafe:
                return unsafe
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
            manifest = _manifest(z, names)
            if ext == ".so":     # the model's library and any it loads from the same folder
                for member in sorted(n for n in names if n.startswith(f"{folder}/")
                                     and n.endswith(".so")):
                    data = z.read(member)
                    why = native.elf_problem(data)
                    if why:
                        problems.append(f"{what} {p}: {member} is not a whole shared library "
                                        f"({why})")
                    elif manifest is not None:
                        problems += _against_manifest(what, p, member, data, manifest)
            tool = (md.generationTool or "").lower()
            if "pythonfmu" in tool and not any(n.startswith("resources/") for n in names):
                problems.append(f"{what} {p}: resources/ is missing (a pythonfmu FMU keeps its "
                                f"Python code there)")
            if not problems:
                _SOUND.add(key)
            return problems
    except (OSError, zipfile.BadZipFile, EOFError, RuntimeError, NotImplementedError,
            ValueError) as exc:     # also an encrypted member, an unknown compression method
        return [f"{what} {p}: cannot read the archive: {exc}"]


def _manifest(z: zipfile.ZipFile, names) -> dict | None:
    """``{member: sha256}`` of the archive's :data:`MANIFEST`, None if it has none."""
    if MANIFEST not in names:
        return None
    return native.parse_manifest(z.read(MANIFEST).decode("utf-8", "replace"))


def _against_manifest(what, p, member: str, data: bytes, manifest: dict) -> list[str]:
    recorded = manifest.get(member)
    if recorded is None:
        return [f"{what} {p}: {member} is a native file that {MANIFEST} does not list"]
    if native.sha256_hex(data) != recorded:
        return [f"{what} {p}: {member} does not match its SHA-256 in {MANIFEST} "
                f"({len(data)} bytes): damaged or replaced; rebuild the FMU"]
    return []


def native_problems(path, what: str = "FMU") -> list[str]:
    """Problems of the native files of the FMU archive ``path`` (``spacerobot validate``):
    with a manifest (:data:`MANIFEST`, written by the build), every native file (by its
    name or its first bytes) must be listed there and match its SHA-256, and every file
    listed must be in the archive; without one, a native file among the resources (a
    compiled kernel, which this project's builds list) cannot be verified. An ELF file
    among the resources must also be a whole shared library."""
    p = Path(path)
    try:
        with zipfile.ZipFile(p) as z:
            names = z.namelist()
            manifest = _manifest(z, names)
            problems = []
            for member in names:
                if member.endswith("/"):
                    continue
                data = z.read(member)
                if not native.is_native(member, data):
                    continue
                found = []
                if manifest is not None:
                    found = _against_manifest(what, p, member, data, manifest)
                elif member.startswith("resources/"):
                    found = [f"{what} {p}: {member} is a native file, but the FMU has no "
                             f"{MANIFEST} to verify it against"]
                if not found and member.startswith("resources/") and data.startswith(b"\x7fELF"):
                    why = native.elf_problem(data)
                    if why is not None:
                        found = [f"{what} {p}: {member} is not a whole shared library ({why})"]
                problems += found
            problems += [f"{what} {p}: {MANIFEST} lists {member}, which the archive lacks"
                         for member in sorted(set(manifest or ()) - set(names))]
            return problems
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        return [f"{what} {p}: cannot read the archive: {exc}"]


def require_fmu(path, what: str = "FMU", interface: str = "co-simulation"):
    """ConfigurationError listing :func:`fmu_archive`'s problems, if any."""
    problems = fmu_archive(path, what, interface=interface)
    if problems:
        raise ConfigurationError("; ".join(problems))
