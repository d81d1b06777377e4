"""What the FMU needs and what it is (step 6 of build_fmus.py): the Python requirements,
``documentation/externalDependencies.txt`` and ``documentation/index.html``."""
from __future__ import annotations

import html
import importlib.metadata
import re
from types import ModuleType

from .common import DEFAULT_EXPERIMENT, BuildError
from .table import format_start
from .targets import target

#: pythonfmu package they bundle (pip requirement lines, the same as the
#: project's ``numpy`` dependency in pyproject.toml): ``resources/requirements.txt``.
RUNTIME_REQUIREMENTS = ("numpy>=1.24",)

#: Python versions the FMUs' code supports (pyproject.toml ``requires-python``).
PYTHON_REQUIREMENT = ">=3.10"

#: Shell lines that set up a C host for the FMUs (the values for the Python
#: that has numpy; ``spacerobot env`` prints the same for the project's Python).
C_HOST_ENVIRONMENT = (
    "export LD_PRELOAD=\"$(python3 -c 'import os, sysconfig; print(os.path.join("
    "sysconfig.get_config_var(\"LIBDIR\"), sysconfig.get_config_var(\"INSTSONAME\")))')\"",
    "export PYTHONHOME=\"$(python3 -c 'import sys; print(sys.base_prefix)')\"",
    "export PYTHONPATH=\"$(python3 -c 'import os, numpy; "
    "print(os.path.dirname(os.path.dirname(numpy.__file__)))')\"",
)


def external_dependencies(model_name: str, shim: bool = True, fmi_version: int = 2) -> str:
    """Text of ``documentation/externalDependencies.txt``."""
    fmi = target(fmi_version)
    needs, tool, where = fmi.library_needs, fmi.tool, fmi.platform
    requirements = "\n".join(f"    {r}" for r in RUNTIME_REQUIREMENTS)
    binary = (f"{where}/{model_name}.so is the project's FMI status shim (C, needs "
              f"glibc 2.17 or newer);\n  it loads {tool} {importlib.metadata.version(tool)}"
              f"'s library {where}/{model_name}_{tool}.so")
    if not shim:
        binary = f"{where}/{model_name}.so is {tool}'s library"
    lines = [
        f"External dependencies of {model_name}.fmu",
        "=" * (26 + len(model_name)),
        "",
        f"This FMI {fmi.version}.0 FMU runs Python code (built with {tool}). needsExecutionTool is",
        "false: no",
        "separate tool is started, but the process that loads the FMU must provide:",
        "",
        f"1. A CPython {PYTHON_REQUIREMENT} interpreter, 64-bit Linux (x86_64):",
        f"   - {binary}, which needs",
        f"     glibc {needs['GLIBC']} or newer and libstdc++ with GLIBCXX_{needs['GLIBCXX']}",
        *fmi.library_systems,
        "   - Python hosts (fmpy, libcosimpy, ecospy, ...): the host's own interpreter",
        "     runs the FMU; nothing else to set up.",
        "   - C/C++ hosts (libcosim, ecos, OMSimulator, ...): the Python library must be",
        "     loaded into the host process and told where its standard library and",
        "     packages are. Run the host with these three variables (the commands print",
        "     the values for the python3 on your PATH, which must have numpy):",
        "",
        *(f"       {line}" for line in C_HOST_ENVIRONMENT),
        "",
        "2. These Python packages in that interpreter (resources/requirements.txt):",
        "",
        requirements,
        "",
        "   Install them with   python3 -m pip install -r resources/requirements.txt",
        f"   or                  {tool} deploy -f {model_name}.fmu",
        f"   The FMU bundles its own code and the {tool} package; nothing else is needed.",
        "",
        f"Without them {fmi.instantiate} returns NULL "
        f"and logs (status {fmi.error}) what to",
        "install. Several instances and several builds of this FMU can share one process.",
        "",
        "Optional: resources/<package>/_kernel.<ABI tag>.so (if present), the compiled hot",
        "path, is used when the interpreter has the ABI tag of the Python that built the FMU",
        "(its name says which); any other interpreter runs the FMU's Python code instead,",
        "with the same results.",
    ]
    return "\n".join(lines) + "\n"


_EQUATION_CITE = re.compile(r"\beqs? (\d+(?:\s*[-,]\s*\d+)*)")


def cited_equations(text: str) -> set[int]:
    numbers = set()
    for group in _EQUATION_CITE.findall(text):
        for part in re.split(r"\s*,\s*", group):
            a, _, b = part.partition("-")
            numbers.update(range(int(a), int(b or a) + 1))
    return numbers


def documentation_html(interface: ModuleType, guid: str, fmi_version: int = 2) -> str:
    """``documentation/index.html``: the model, its variables, equations and an example."""
    fmi = target(fmi_version)
    e = html.escape
    model = interface.MODEL_NAME
    table = interface.VARIABLES
    equations = dict(getattr(interface, "EQUATIONS", ()))
    cited = set().union(*(cited_equations(v["description"]) for v in table))
    missing = sorted(cited - set(equations))
    if equations and missing:
        raise BuildError(f"{model}: interface.EQUATIONS lacks the equation(s) {missing} "
                         f"that variable descriptions cite")

    def start(var):
        return format_start(var) if "start" in var else ""

    rows = "\n".join(
        f"<tr><td><code>{e(v['name'])}</code></td><td>{e(v['causality'])}</td>"
        f"<td>{e(v['variability'])}</td><td>{e(v['type'])}</td>"
        f"<td>{e(v.get('unit') or '')}</td><td>{e(start(v))}</td>"
        f"<td>{e(v['description'])}</td></tr>" for v in table)
    eq_rows = "\n".join(f"<tr><td>({n})</td><td><code>{e(equations[n])}</code></td></tr>"
                         for n in sorted(equations))
    outputs = [v["name"] for v in table if v["causality"] == "output"][:4]
    parameter = next((v for v in table if v["causality"] == "parameter"
                      and v["type"] == "Real"), None)
    start_values = (f"start_values={{{parameter['name']!r}: {format_start(parameter)}}}, "
                    if parameter else "")
    example = (f"from fmpy import simulate_fmu\n\n"
               f"result = simulate_fmu({model + '.fmu'!r}, stop_time=1.0, output_interval=0.01,\n"
               f"                      {start_values}output={outputs!r})\n"
               f"print(result[-1])")
    experiment = ", ".join(f"{k} = {v!r}" for k, v in DEFAULT_EXPERIMENT.items())
    kinds = ("Co-Simulation" + (" and Model Exchange" if getattr(interface, "STATE_LOCALS", None)
                                else "") if fmi.model_exchange else "co-simulation")
    return f"""<!DOCTYPE html>
<html lang="en">
<head><meta charset="utf-8"><title>{e(model)}</title>
<style>body{{font-family:sans-serif;max-width:70em;margin:auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:2px 6px;text-align:left}}</style>
</head>
<body>
<h1>{e(model)}</h1>
<p>{e(interface.MODEL_DESCRIPTION)}</p>
<p>FMI {fmi.version}.0 {kinds} FMU built with {fmi.tool} by the spacerobot project.
GUID <code>{e(guid)}</code>. Default experiment: {e(experiment)}.
Equation numbers refer to Zhou, "Vibration Suppression of Flexible Joints Space Robot
based on Neural Network". What the FMU needs to run (Python, numpy, platform, the
environment of a C host) is in <a href="externalDependencies.txt">externalDependencies.txt</a>.</p>
<h2>Variables</h2>
<table>
<tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th><th>start</th><th>description</th></tr>
{rows}
</table>
<h2>Equations cited</h2>
{f"<table>{chr(10)}{eq_rows}{chr(10)}</table>" if equations else "<p>(none listed)</p>"}
<h2>Example</h2>
<p>With fmpy and numpy installed (<code>python3 -m pip install fmpy numpy</code>):</p>
<pre>{e(example)}</pre>
<p>Errors (a NaN input, an invalid parameter, a call in the wrong state) make the call
return {fmi.error} with a logged message naming the variable; the instance stays usable.</p>
</body>
</html>
"""
