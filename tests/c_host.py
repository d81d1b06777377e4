"""Compile and run ``tests/fmi2_c_host.c`` and ``tests/fmi3_c_host.c``, the project's
minimal C FMI hosts (same arguments and output; FMI 3.0 takes resource paths, not URIs)."""
from __future__ import annotations

import subprocess
import zipfile
from pathlib import Path

import fmpy

HERE = Path(__file__).resolve().parent


def compile_c_host(out_dir: Path, fmi_version: int = 2) -> Path:
    """Compile the FMI ``fmi_version`` (2 or 3) C host into ``out_dir``; return the
    executable."""
    exe = Path(out_dir) / f"fmi{fmi_version}_c_host"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run(["cc", "-O1", "-Wall", "-Werror", f"-I{headers}", "-o", str(exe),
                    str(HERE / f"fmi{fmi_version}_c_host.c"), "-ldl"], check=True,
                   capture_output=True, text=True)
    exe.chmod(0o755)
    return exe


def compile_c_loop(out_dir: Path) -> Path:
    """Compile ``tests/fmi2_c_loop.c`` (a Gauss-Seidel loop of two FMI 2.0 FMUs in C)
    into ``out_dir``; return the executable."""
    exe = Path(out_dir) / "fmi2_c_loop"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run(["cc", "-O1", "-Wall", "-Werror", f"-I{headers}", "-o", str(exe),
                    str(HERE / "fmi2_c_loop.c"), "-ldl"], check=True, capture_output=True,
                   text=True)
    return exe


def fmu_without_build_python(fmu: Path, target: Path) -> Path:
    """A copy of the FMU archive whose build_python.txt names a Python that does not exist."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "resources/build_python.txt":
                data = b"/nonexistent/bin/python\n"
            dst.writestr(info, data)
    return target


def run_c_host(exe: Path, binary: Path, guid: str | None, name: str | None, n_steps: int,
               vr: int, uris: list[str | None], env: dict, user: list[str] | None = None,
               timeout: float = 300) -> list[dict]:
    """Run the C host; return one dict per URI: instantiated, log, status, value, and
    rss_kb (resident memory after the instance was freed) and libpython (how many
    libpython files the process has loaded then).

    ``None`` stands for a NULL pointer. ``user`` prefixes the command (e.g.
    ``setpriv --reuid=...``). Fails if the host does not exit normally."""
    null = "(null)"
    command = [*(user or []), str(exe), str(binary), guid or null, name or null,
               str(n_steps), str(vr), *(null if u is None else u for u in uris)]
    proc = subprocess.run(command, capture_output=True, text=True, env=env, timeout=timeout)
    assert proc.returncode == 0, (f"C host exited with {proc.returncode}\nstdout:\n"
                                  f"{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}")
    runs, current = [], None
    for line in proc.stdout.splitlines():
        word, _, rest = line.partition(" ")
        if word == "BEGIN":
            current = dict(uri=rest, instantiated=None, log=[], status={}, value=None)
        elif word == "LOG":
            status, category, message = rest.split(" ", 2)
            current["log"].append((int(status), category, message))
        elif word in ("INSTANTIATED", "NULL"):
            current["instantiated"] = word == "INSTANTIATED"
        elif word == "STATUS":
            function, status = rest.split()
            current["status"][function] = int(status)
        elif word == "VALUE":
            current["value"] = float(rest)
        elif word == "END":
            runs.append(current)
            current = None
        elif word == "RSS" and runs:
            runs[-1]["rss_kb"] = int(rest)
        elif word == "LIBPYTHON" and runs:
            runs[-1]["libpython"] = int(rest)
        elif current is not None and current["log"]:
            # a multi-line message (e.g. a Python traceback) continues the last LOG line
            status, category, message = current["log"][-1]
            current["log"][-1] = (status, category, message + "\n" + line)
    assert len(runs) == len(uris), proc.stdout
    return runs
