"""Running the FMU tool (pythonfmu, FMI 3.0: pythonfmu3) on the staged slave script, in a
child process (step 3 of build_fmus.py): its archive is the raw material of the FMU."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from .common import BuildError
from .targets import target

# Run in a child process: pythonfmu imports the slave script (and with it the
# FMU package) into the interpreter that builds, and caches it there.
_PYTHONFMU_STEP = """\
import importlib, json, sys
tool, script, dest, projects, options = sys.argv[1:]
FmuBuilder = importlib.import_module(tool).FmuBuilder
FmuBuilder.build_FMU(script_file=script, dest=dest, project_files=json.loads(projects),
                     **json.loads(options))
"""


def run_pythonfmu(script: Path, projects: list[Path], tmp: Path, fmi_version: int = 2) -> Path:
    """Run pythonfmu's (FMI 3.0: pythonfmu3's) builder on the slave script, bundling the
    staged packages ``projects`` (model and runtime, in one folder); return its FMU."""
    fmi = target(fmi_version)
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    # The slave imports its packages by name (e.g. ``from fmu_plant import ...``).
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(projects[0].parent),
                                                      env.get("PYTHONPATH")]))
    dest = tmp / "pythonfmu"
    proc = subprocess.run(
        [sys.executable, "-c", _PYTHONFMU_STEP, fmi.tool, str(script), str(dest),
         json.dumps([str(p) for p in projects]), json.dumps(fmi.options)],
        cwd=tmp, env=env, capture_output=True, text=True)
    fmus = list(dest.glob("*.fmu"))
    if proc.returncode != 0 or len(fmus) != 1:
        raise BuildError(f"{fmi.tool} failed to build {script.name}:\n"
                         f"{proc.stderr.strip()}")
    return fmus[0]
