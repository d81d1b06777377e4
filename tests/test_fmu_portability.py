"""The platform floor of the FMUs, from evidence: every binary in each built FMU (the
shim, pythonfmu's / pythonfmu3's library, the compiled kernels) is read with binutils'
readelf and with the build's own reader (build/elf_needs.py, which writes the floors into
documentation/externalDependencies.txt), and

* its newest GLIBC_ / GLIBCXX_ symbol version is the one externalDependencies.txt states
  for that file (the shim: at most glibc 2.17; pythonfmu's libraries: the versions the
  README and build_fmus.PYTHONFMU*_LIBRARY_NEEDS state);
* every undefined symbol resolves on an old glibc too: a symbol that glibc 2.34 moved into
  libc.so.6 (dlopen & co. from libdl.so.2, pthread_once & co. from libpthread.so.0, ...)
  but that the binary binds to its pre-2.34 version must come from a library the binary
  names as NEEDED (the dynamic linker looks symbols up by version name in the NEEDED
  libraries, whatever file the version was recorded for);
* every library a symbol version is recorded for is NEEDED, and no Windows binary (which
  would have no shim) is shipped.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest
from conftest import build_fmus
from fmpy import read_model_description

from spacerobot_build.elf_needs import elf_needs

REPO = Path(__file__).resolve().parent.parent

#: Where a libc.so.6 symbol lived before glibc 2.34 (when it is not libc itself), by name.
OLD_HOMES = (
    (re.compile(r"dl(open|close|sym|vsym|addr|addr1|error|info|mopen)$"), "libdl.so.2"),
    (re.compile(r"(pthread_|sem_)\w+$"), "libpthread.so.0"),
    (re.compile(r"(shm_open|shm_unlink|mq_\w+|aio_\w+|lio_listio\w*|timer_\w+)$"), "librt.so.1"),
    (re.compile(r"(openpty|forkpty|login|login_tty|logout|logwtmp)$"), "libutil.so.1"),
    (re.compile(r"(getaddrinfo_a|gai_\w+)$"), "libanl.so.1"),
)
#: pthread functions that libc.so.6 itself exported before 2.34 (glibc's nptl forwarders).
OLD_LIBC_PTHREAD = set("""
    pthread_attr_destroy pthread_attr_init pthread_attr_getdetachstate
    pthread_attr_setdetachstate pthread_attr_getinheritsched pthread_attr_setinheritsched
    pthread_attr_getschedparam pthread_attr_setschedparam pthread_attr_getschedpolicy
    pthread_attr_setschedpolicy pthread_attr_getscope pthread_attr_setscope
    pthread_condattr_destroy pthread_condattr_init pthread_cond_broadcast pthread_cond_destroy
    pthread_cond_init pthread_cond_signal pthread_cond_wait pthread_cond_timedwait
    pthread_equal pthread_exit pthread_getschedparam pthread_setschedparam
    pthread_mutex_destroy pthread_mutex_init pthread_mutex_lock pthread_mutex_unlock
    pthread_self pthread_setcancelstate pthread_setcanceltype""".split())


def _version(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split("."))


def old_home(symbol: str, version: str) -> str | None:
    """The library that provided ``symbol@version`` (a libc.so.6 version) before glibc
    2.34, if not libc.so.6; None if libc itself did."""
    if not version.startswith("GLIBC_") or _version(version[6:]) >= (2, 34):
        return None
    if symbol.startswith("clock_") and _version(version[6:]) < (2, 17):
        return "librt.so.1"                  # clock_* moved into libc in 2.17
    if symbol in OLD_LIBC_PTHREAD:
        return None
    for pattern, library in OLD_HOMES:
        if pattern.match(symbol):
            return library
    return None


def readelf_needs(path: Path) -> tuple[list[str], dict[str, tuple[str, str]]]:
    """NEEDED and undefined symbol -> (library, version), as binutils' readelf reports them."""
    def run(*args):
        return subprocess.run(["readelf", "-W", *args, str(path)], capture_output=True,
                              text=True, check=True).stdout
    needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", run("-d"))
    files, current = {}, None                       # version index -> library (verneed)
    section = run("-V").split("Version needs section", 1)
    for line in (section[1] if len(section) > 1 else "").splitlines():
        m = re.search(r"File: (\S+)", line)
        if m:
            current = m.group(1)
        m = re.search(r"Name: (\S+)\s.*Version: (\d+)", line)
        if m and current:
            files[m.group(2)] = current
    undefined = {}
    for line in run("--dyn-syms").splitlines():
        fields = line.split()
        if len(fields) >= 8 and fields[6] == "UND" and fields[7]:
            name, _, version = fields[7].partition("@")
            index = fields[8].strip("()") if len(fields) > 8 else ""
            undefined[name] = (files.get(index, ""), version.lstrip("@"))
    return needed, undefined


@pytest.fixture(scope="module")
def binaries(built_fmus, fmi3_fmus, tmp_path_factory):
    """(fmi, key, archive name) -> (path of the extracted binary, externalDependencies.txt)."""
    if shutil.which("readelf") is None:
        pytest.fail("readelf (binutils) is needed: apt-get install binutils", pytrace=False)
    out = {}
    for fmi, fmus in ((2, built_fmus), (3, fmi3_fmus)):
        for key, fmu in fmus.items():
            folder = tmp_path_factory.mktemp(f"fmi{fmi}_{key}")
            with zipfile.ZipFile(fmu) as z:
                z.extractall(folder)
                text = z.read("documentation/externalDependencies.txt").decode()
                names = [n for n in z.namelist() if n.endswith((".so", ".dll", ".dylib"))]
            assert names
            for name in names:
                out[(fmi, key, name)] = (folder / name, text, fmu)
    return out


def test_only_linux_x86_64_binaries_are_shipped(binaries):
    for (_, _, name), (path, _, _) in binaries.items():
        assert name.endswith(".so"), name                  # no win64 DLL without a shim
        assert name.startswith(("binaries/linux64/", "binaries/x86_64-linux/", "resources/"))
        header = path.read_bytes()[:20]
        assert header[:4] == b"\x7fELF" and header[18] == 62, name     # EM_X86_64


def test_the_build_reads_the_binaries_as_readelf_does(binaries):
    for (_, _, name), (path, _, _) in binaries.items():
        ours = elf_needs(path.read_bytes())
        needed, undefined = readelf_needs(path)
        assert ours.needed == needed, name
        assert {s: v for s, v in ours.undefined.items() if v[1]} == \
               {s: v for s, v in undefined.items() if v[1]}, name


def test_every_symbol_resolves_on_glibc_before_2_34(binaries):
    checked = 0
    for (_, _, name), (path, _, _) in binaries.items():
        needed, undefined = readelf_needs(path)
        for symbol, (library, version) in undefined.items():
            if library:
                assert library in needed, (name, symbol, library)
            home = old_home(symbol, version)
            if home is not None:
                checked += 1
                assert home in needed, f"{name}: {symbol}@{version} is in {home} before " \
                                       f"glibc 2.34, which it does not name as NEEDED"
    assert checked >= 4 * 6            # each shim: dlopen, dlsym, dladdr, ..., pthread_once


def test_the_shims_bind_the_old_dl_and_pthread_once_versions(binaries):
    shims = [(k, v) for k, v in binaries.items()
             if Path(k[2]).name == read_model_description(str(v[2])).coSimulation
             .modelIdentifier + ".so"]
    assert len(shims) == 4
    for (_, _, name), (path, _, _) in shims:
        needs = elf_needs(path.read_bytes())
        for symbol in ("dlopen", "dlsym", "dladdr", "dlerror", "pthread_once"):
            assert needs.undefined[symbol][1] == "GLIBC_2.2.5", (name, symbol)
        assert {"libdl.so.2", "libpthread.so.0"} <= set(needs.needed), name
        assert needs.highest("GLIBC") <= (2, 17) and needs.highest("GLIBCXX") is None, name


def test_external_dependencies_state_each_files_floor(binaries):
    readme = (REPO / "docs" / "other-tools.md").read_text()    # the floors, for users
    for (fmi, _, name), (path, text, fmu) in binaries.items():
        needs = elf_needs(path.read_bytes())
        glibc = ".".join(map(str, needs.highest("GLIBC")))
        line = re.search(rf"{re.escape(name)}\n\s+\([^)]*\): (.*)", text)
        assert line, (name, text)
        assert line.group(1).startswith(f"glibc {glibc}"), (name, line.group(1))
        if needs.highest("GLIBCXX"):
            assert f"GLIBCXX_{'.'.join(map(str, needs.highest('GLIBCXX')))}" in line.group(1)
        assert f"NEEDED: {', '.join(needs.needed)}" in line.group(1)
        model = read_model_description(str(fmu)).coSimulation.modelIdentifier
        tool = "pythonfmu" if fmi == 2 else "pythonfmu3"
        if name.endswith(f"_{tool}.so"):          # pythonfmu's library: the stated floor
            stated = (build_fmus.PYTHONFMU_LIBRARY_NEEDS if fmi == 2
                      else build_fmus.PYTHONFMU3_LIBRARY_NEEDS)
            assert glibc == stated["GLIBC"], name
            assert ".".join(map(str, needs.highest("GLIBCXX"))) == stated["GLIBCXX"], name
            assert f"glibc {stated['GLIBC']}" in readme
            assert f"GLIBCXX_{stated['GLIBCXX']}" in readme
        elif name.endswith(f"/{model}.so"):
            assert "glibc 2.17" in readme and "libdl.so.2" in readme
        assert "nothing of this FMU was run on Windows" in text
