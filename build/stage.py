"""Staging and content identity (step 2 of build_fmus.py): the digest of everything a
build is made from, the build-unique names and GUID it gives, the staged copy of the
package and the runtime under those names, and the package's compiled kernel."""
from __future__ import annotations

import hashlib
import importlib.metadata
import io
import json
import os
import shutil
import tokenize
import uuid
import warnings
from pathlib import Path

from .common import BUILD_DIR, NATIVE, RUNTIME_DIR, BuildError, package_dir, package_files
from .targets import FMI_VERSIONS, slave_script, target

#: Namespace of the UUID5 GUIDs (fixed: changing it changes every GUID).
GUID_NAMESPACE = uuid.UUID("6f1c2f0e-3a5b-5d7e-9c1a-2b4d6e8f0a1c")

_TAG_LENGTH = 12


def build_modules() -> list[Path]:
    """The build's own code (every module of this folder): part of every digest."""
    return sorted(BUILD_DIR.glob("*.py"))


def shim_sources() -> list[Path]:
    """The shims' C (every C source and header of this folder)."""
    return sorted([*BUILD_DIR.glob("*.c"), *BUILD_DIR.glob("*.h")])


def content_digest(package: str | os.PathLike, *, shim: bool = True, fmi_version: int = 2) -> str:
    """SHA-256 (hex) of everything a build of ``package`` is made from.

    Covers each file of the package and of the runtime (relative path and bytes), every
    module of the build (:func:`build_modules`), the shims' C (:func:`shim_sources`) or
    that there is no shim, the FMI version, the versions of the version's tools
    (``FmiTarget.distributions``: pythonfmu; for FMI 3.0 also pythonfmu3 and fmpy, whose
    FMI 3.0 headers the shim is generated from) and the tool's options, so the FMI 2.0
    and 3.0 builds of a model never share a module name. Equal inputs give an equal
    digest, hence equal module names and GUID; any change (code, a default in the table,
    the build itself) gives another.
    """
    fmi = target(fmi_version)
    pkg_dir = package_dir(package)
    h = hashlib.sha256()

    def feed(label: str, data: bytes) -> None:
        for part in (label.encode(), data):
            h.update(len(part).to_bytes(8, "little"))
            h.update(part)

    for f in package_files(pkg_dir):
        feed(f"package/{f.relative_to(pkg_dir).as_posix()}", f.read_bytes())
    for f in package_files(RUNTIME_DIR):
        feed(f"runtime/{f.relative_to(RUNTIME_DIR).as_posix()}", f.read_bytes())
    for f in build_modules():
        feed(f"build/{f.name}", f.read_bytes())
    if shim:
        for f in shim_sources():
            feed(f"shim/{f.name}", f.read_bytes())
    else:
        feed("shim", b"no shim")
    feed("fmi", str(fmi.version).encode())
    for distribution in fmi.distributions:
        feed(distribution, importlib.metadata.version(distribution).encode())
    feed("options", json.dumps(fmi.options, sort_keys=True).encode())
    return h.hexdigest()


def identity(digest: str) -> tuple[str, str]:
    """``(tag, guid)`` of a build of digest ``digest``: the tag (its first hex digits) is
    in the build's Python names, the GUID is a UUID5 of the whole digest."""
    return digest[:_TAG_LENGTH], str(uuid.uuid5(GUID_NAMESPACE, digest))


def rename_package(source: str, old: str, new: str, where: str) -> str:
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


def staged_name(pkg_dir: Path, tag: str) -> str:
    """The name of the package in the FMU (unique per build, section 9 of docs/design.md)."""
    return f"{pkg_dir.name}_{tag}"


def stage_sources(pkg_dir: Path, script: Path, tag: str, stage: Path) -> tuple[Path, Path, Path]:
    """Copy package, runtime and slave script under their build names into ``stage``;
    return the staged script, package and runtime. Every Python name token of either
    package's name is rewritten to its build name in every staged file."""
    renames = {pkg_dir.name: staged_name(pkg_dir, tag),
               RUNTIME_DIR.name: staged_name(RUNTIME_DIR, tag)}

    def rename(f: Path) -> str:
        source = f.read_text(encoding="utf-8")
        for old, new in renames.items():
            source = rename_package(source, old, new, str(f))
        return source

    scripts = {script} | {slave_script(pkg_dir, v) for v in FMI_VERSIONS}
    staged = []
    for src in (pkg_dir, RUNTIME_DIR):
        staged_dir = stage / renames[src.name]
        for f in package_files(src):
            if f in scripts or f.suffix == ".c":  # this build's script is staged below; the
                continue                         # other FMI version's is not shipped; C sources
                                                 # are compiled (build_kernel), not shipped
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


def build_kernel(pkg_dir: Path, staged_pkg: Path) -> Path | None:
    """Compile the package's optional kernel ``_kernel.c`` into the staged package.

    With the runtime's ``native`` module (the one compile command of the kernels),
    as ``_kernel<EXT_SUFFIX>`` of this Python, copied from the kernel cache (compiled
    there on first use; the same entry a source checkout uses), or compiled straight into
    the staged package when the cache cannot be written. Every compile and every cache
    entry is verified (``native.build`` / ``native.build_cached``: a whole library that
    exports ``PyInit__kernel`` and loads; a cache entry that does not match its SHA-256 is
    compiled again, with a warning), and so is the copy. A failure only warns: the FMU
    then runs its pure-Python code, with the same results. Returns the library, or None.
    """
    source = pkg_dir / "_kernel.c"
    if not source.is_file():
        return None
    native = NATIVE
    library = staged_pkg / f"{native.KERNEL}{native.EXT_SUFFIX}"
    exports = (f"PyInit_{native.KERNEL}",)
    try:
        cached, why = native.build_cached(source, pkg_dir.name, exports)
    except OSError:                              # the cache folder cannot be written
        cached, why = None, native.build(source, library, exports)
    except ValueError as exc:                    # a $CC that is no command
        cached, why = None, str(exc)
    if cached is not None:
        if native.LAST_PROBLEM is not None:      # a damaged cache entry, compiled again
            warnings.warn(f"{pkg_dir.name}: {native.LAST_PROBLEM}", stacklevel=3)
        digest = native.sha256_hex(cached.read_bytes())
        shutil.copyfile(cached, library)
        why = native.library_problem(library, digest, exports)
        if why is not None:
            why = f"its copy {library} {why}"
            library.unlink()
    if why is not None:
        warnings.warn(f"{pkg_dir.name}: its compiled kernel was not built, the FMU will run "
                      f"the pure-Python code (same results, slower): {why}", stacklevel=3)
        return None
    return library
