"""Writing the FMU archive (steps 5 and 7 of build_fmus.py): the tool's archive with the
rewritten modelDescription.xml, the shim in the place of the tool's library and the
generated files, every entry a regular file (0644, 0755 for shared libraries), the FMU
put in its place only when complete."""
from __future__ import annotations

import os
import secrets
import zipfile
from pathlib import Path

from .common import NATIVE, BuildError, is_junk
from .targets import target

_LIBRARY_SUFFIXES = NATIVE.NATIVE_SUFFIXES
#: The FMU's manifest of its native files (fmu_runtime/native.py reads it).
MANIFEST = f"resources/{NATIVE.MANIFEST}"


def _entry(name: str) -> zipfile.ZipInfo:
    """A zip entry for a regular file: mode 0755 for shared libraries, else 0644."""
    info = zipfile.ZipInfo(name, date_time=(2000, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    info.create_system = 3                                  # Unix: unzip honours the mode
    mode = 0o755 if name.endswith(_LIBRARY_SUFFIXES) else 0o644
    info.external_attr = (0o100000 | mode) << 16            # S_IFREG | mode
    return info


def write_fmu(raw_fmu: Path, path, model_name: str, model_description: bytes,
              shim_library: Path | None, extra: dict[str, str], fmi_version: int = 2) -> None:
    """Write the final FMU from pythonfmu's archive, the new XML, the shim and ``extra``,
    and last the manifest :data:`MANIFEST`: the SHA-256 of every native file written (the
    shim, the tool's libraries, the kernels), which the runtime checks before it loads a
    kernel and ``spacerobot validate`` checks for every file."""
    fmi = target(fmi_version)
    inner_name = f"{fmi.platform}/{model_name}.so"
    native = {}

    def write(name: str, data: bytes) -> None:
        fmu.writestr(_entry(name), data)
        if NATIVE.is_native(name, data):
            native[name] = NATIVE.sha256_hex(data)

    with zipfile.ZipFile(raw_fmu) as raw, \
            zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as fmu:
        members = raw.namelist()
        if shim_library is not None and inner_name not in members:
            raise BuildError(f"{fmi.tool} wrote no {inner_name} into the FMU")
        clash = sorted(set(members) & (set(extra) | {MANIFEST}))
        if clash:
            raise BuildError(f"{model_name}: the package itself ships {clash}, which the "
                             f"build generates; remove them from the package")
        write("modelDescription.xml", model_description)
        for member in members:
            if member == "modelDescription.xml" or is_junk(member) or member.endswith("/"):
                continue
            if not fmi.ships_sources and member.startswith("sources/"):
                continue
            arcname = member
            if shim_library is not None and member == inner_name:
                arcname = f"{fmi.platform}/{model_name}_{fmi.tool}.so"
            write(arcname, raw.read(member))
        if shim_library is not None:
            write(inner_name, shim_library.read_bytes())
        for name, text in extra.items():
            write(name, text.encode("utf-8"))
        fmu.writestr(_entry(MANIFEST), NATIVE.manifest_text(native).encode("ascii"))


def install_fmu(raw_fmu: Path, out_dir: Path, model_name: str, model_description: bytes,
                shim_library: Path | None, extra: dict[str, str], fmi_version: int = 2) -> Path:
    """:func:`write_fmu` into ``out_dir/<model_name>.fmu``, which appears only complete:
    written beside it under a name of its own (so that builds into one folder at once do
    not share a file), then renamed over it in one step; return its path."""
    path = out_dir / f"{model_name}.fmu"
    partial = out_dir / f".{model_name}.fmu.{os.getpid()}-{secrets.token_hex(6)}.partial"
    try:
        with open(partial, "xb") as f:          # created here, by this build only
            write_fmu(raw_fmu, f, model_name, model_description, shim_library, extra,
                      fmi_version)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return path
