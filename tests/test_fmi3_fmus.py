"""What only the FMI 3.0 FMUs (pythonfmu3 + the FMI 3.0 status shim) have, through fmpy
(docs/design.md, section 11).

Built once per session (``fmi3_fmus`` in conftest.py) and compared with the FMI 2.0
builds (``built_fmus``) in the same process: the same variables and start values, outputs
bit for bit, no shared module; Model Exchange derivatives equal ``dynamics.derivative``;
the ``--no-shim`` build and the shim's compilation. The checks that hold for both versions
(errors naming the variable, the start time, instantiation, missing numpy, FMU states,
validate_fmu, start values equal to the defaults) are written once and run for FMI 2.0
and 3.0 from ``project_fmus`` (tests/test_plant_fmu.py, tests/test_controller_fmu.py,
tests/test_fmu_errors.py, tests/test_fmu_robustness.py, tests/test_fmu_instantiate.py,
tests/test_build.py, tests/test_parameter_tables.py).
"""
from __future__ import annotations

import ctypes
import math
import os
import re
import subprocess
import sys
import zipfile

import pytest
from fmpy import read_model_description
from fmpy.fmi3 import fmi3Float64
from fmpy.validation import validate_fmu
from fmu_host import FmuHost

from fmu_controller import interface as ctl_itf
from fmu_plant import dynamics as dyn
from fmu_plant import interface as plant_itf

pytestmark = pytest.mark.xdist_group("fmi3")

INTERFACES = {"plant": plant_itf, "controller": ctl_itf}
FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}


def _float64s(values):
    return (fmi3Float64 * len(values))(*values)


# ------------------------------------------------------------------ modelDescription
@pytest.mark.parametrize("key", ["plant", "controller"])
def test_variables_and_start_values_equal_the_fmi2_build(built_fmus, fmi3_fmus, key):
    """The FMI 3.0 variables are the FMI 2.0 ones (with the FMI 3.0 type names), then the
    independent variable ``time``; the start values are the same text. (That they equal the
    dataclass defaults: tests/test_parameter_tables.py, for both versions.)"""
    md2 = read_model_description(str(built_fmus[key]))
    md3 = read_model_description(str(fmi3_fmus[key]))
    table = INTERFACES[key].VARIABLES
    v3 = md3.modelVariables[:len(table)]
    assert [(v.name, v.valueReference, v.causality, v.variability, v.description, v.unit)
            for v in v3] == [(v.name, v.valueReference, v.causality, v.variability,
                              v.description, v.unit) for v in md2.modelVariables]
    assert [v.type for v in v3] == [FMI3_TYPE[v.type] for v in md2.modelVariables]
    # start values: the same text, hence the same doubles (the build writes repr, where
    # pythonfmu3 writes %.16g), for every input and parameter
    starts2 = [(v.name, v.start) for v in md2.modelVariables if v.causality != "output"]
    assert [(v.name, v.start) for v in v3 if v.causality != "output"] == starts2
    assert all(start is not None for _, start in starts2)
    assert md3.modelVariables[len(table)].name == "time"
    assert md3.modelVariables[len(table)].causality == "independent"


def test_fmi2_and_fmi3_builds_never_share_a_module(built_fmus, fmi3_fmus):
    for key in ("plant", "controller"):
        with zipfile.ZipFile(built_fmus[key]) as z2, zipfile.ZipFile(fmi3_fmus[key]) as z3:
            m2, m3 = (z.read("resources/slavemodule.txt").decode() for z in (z2, z3))
            p2, p3 = ({n.split("/")[1] for n in z.namelist() if n.startswith("resources/fmu_")}
                      for z in (z2, z3))
            scripts3 = [n for n in z3.namelist() if n.startswith("resources/") and n.endswith(".py")
                        and n.count("/") == 1]
        assert m2 != m3 and p2.isdisjoint(p3) and len(p3) == 2      # the model package and the runtime
        assert scripts3 == [f"resources/{m3}.py"]       # the FMI 2.0 slave script is not shipped


# ------------------------------------------------------------------ Co-Simulation vs FMI 2.0
def _plant_inputs(k):
    return {"tau1": 0.5 * math.sin(0.01 * k), "tau2": -0.2, "d1": 0.01, "d2": 0.0}


def test_plant_cs_outputs_equal_fmi2_bit_for_bit(built_fmus, fmi3_fmus):
    names = [v["name"] for v in plant_itf.OUTPUTS]
    with FmuHost(built_fmus["plant"], name="p2") as a, FmuHost(fmi3_fmus["plant"], name="p3") as b:
        for host in (a, b):
            host.init(K1=150.0)
        t, h = 0.0, 1e-3
        for k in range(300):
            for host in (a, b):
                host.set(**_plant_inputs(k))
                host.step(t, h)
            t += h
            assert a.get(*names) == b.get(*names), k
        assert b.value("time") == t
        assert not a.errors() and not b.errors()


def test_controller_cs_outputs_equal_fmi2_bit_for_bit(built_fmus, fmi3_fmus):
    names = [v["name"] for v in ctl_itf.OUTPUTS]
    inputs = [v["name"] for v in ctl_itf.INPUTS]
    with FmuHost(built_fmus["controller"], name="c2") as a, \
            FmuHost(fmi3_fmus["controller"], name="c3") as b:
        for host in (a, b):
            host.init(n_hidden=12, enable_fast=True, seed=3)
        t, h = 0.0, 1e-3
        for k in range(300):
            u = [0.2 + 0.3 * math.sin(0.02 * k), 1.4 - 0.1 * k * h, 0.1, -0.05, 0.12, -0.04]
            for host in (a, b):
                host.set_values(inputs, u)
            assert a.get(*names) == b.get(*names), k
            for host in (a, b):
                host.step(t, h)
            t += h
        assert a.get(*names) == b.get(*names)
        assert not a.errors() and not b.errors()


# ------------------------------------------------------------------ Model Exchange
def test_me_states_and_derivatives_are_the_dynamics(fmi3_fmus):
    n = len(dyn.STATE_NAMES)
    with FmuHost(fmi3_fmus["plant"], model_exchange=True) as me:
        md = me.md
        assert [d.variable.derivative.name for d in md.derivatives] == list(dyn.STATE_NAMES)
        assert [d.variable.name for d in md.derivatives] == [f"der({s})" for s in dyn.STATE_NAMES]
        me.init(q1_0=0.3, K2=180.0)
        p = dyn.PlantParams(q1_0=0.3, K2=180.0)
        mdl = dyn.make_model(p)
        y0 = dyn.initial_state(q=(p.q1_0, p.q2_0), theta=(p.theta1_0, p.theta2_0), q0=p.q0_0)
        states = _float64s([0.0] * n)
        me.fmu.getContinuousStates(states, n)
        assert tuple(states) == y0
        me.fmu.enterContinuousTimeMode()
        y = tuple(a + 0.01 * (i + 1) for i, a in enumerate(y0))
        me.fmu.setTime(0.25)
        me.fmu.setContinuousStates(_float64s(y), n)
        me.set(tau1=0.7, tau2=-0.3, d1=0.02, d2=-0.01)
        der = _float64s([0.0] * n)
        me.fmu.getContinuousStateDerivatives(der, n)
        assert tuple(der) == dyn.derivative(y, 0.7, -0.3, 0.02, -0.01, mdl)
        # the derivative variables, the outputs and p0 follow the state
        assert me.get(*(f"der({s})" for s in dyn.STATE_NAMES)) == list(der)
        assert me.get("q1", "dtheta2", "p0", "time") == [y[1], y[9], y[3], 0.25]
        assert me.get("energy") == [dyn.outputs(y, dyn.centre_of_mass(y0, (p.x0_0, p.y0_0), mdl),
                                                mdl)["energy"]]
        assert not me.errors()


def test_me_bad_states_and_counts_are_refused(fmi3_fmus):
    n = len(dyn.STATE_NAMES)
    with FmuHost(fmi3_fmus["plant"], model_exchange=True) as me:
        me.init()
        me.fmu.enterContinuousTimeMode()
        good = _float64s([0.0] * n)
        me.fmu.getContinuousStates(good, n)
        bad = list(good)
        bad[2] = math.nan
        assert "q2" in me.error(me.fmu.setContinuousStates, _float64s(bad), n)
        assert "nContinuousStates = 3" in me.error(me.fmu.getContinuousStates, _float64s([0.0] * 3), 3)
        after = _float64s([0.0] * n)
        me.fmu.getContinuousStates(after, n)                 # unchanged and still usable
        assert list(after) == list(good)
        assert "cannot be set" in me.error(me.fmu.setFloat64, [me.vr["p0"]], [1.0])


def test_me_update_discrete_states_writes_every_output(fmi3_fmus):
    """pythonfmu3 leaves discreteStatesNeedUpdate and nominalsOfContinuousStatesChanged
    unwritten; a host that starts them at true (the Reference-FMUs' fmusim) iterated for
    ever. The shim answers "nothing happened" unless the inner writes otherwise."""
    from fmpy.fmi3 import fmi3Boolean
    with FmuHost(fmi3_fmus["plant"], model_exchange=True) as me:
        me.init()
        flags = [fmi3Boolean(True) for _ in range(5)]
        next_time = fmi3Float64(-1.0)
        status = me.fmu.fmi3UpdateDiscreteStates(me.fmu.component,
                                                 *(ctypes.byref(f) for f in flags),
                                                 ctypes.byref(next_time))
        assert status == 0 and [f.value for f in flags] == [False] * 5
        assert next_time.value == 0.0
        assert "NULL" in me.error(me.fmu.fmi3UpdateDiscreteStates, me.fmu.component, None,
                                  *(ctypes.byref(f) for f in flags[1:]), ctypes.byref(next_time))
        assert not [m for m in me.errors() if "NULL" not in m]


# ------------------------------------------------------------------ --no-shim
def test_no_shim_fmi3_build_needs_no_compiler_and_still_fails_bad_steps(tmp_path):
    cli = [sys.executable, "-m", "orchestrator.cli", "build", "--fmi", "3", "--no-shim",
           "--out", str(tmp_path)]
    p = subprocess.run(cli, capture_output=True, text=True, timeout=600,
                       env=dict(os.environ, CC="no-such-cc"))
    assert p.returncode == 0, p.stderr
    fmu = tmp_path / "fmi3" / "SpaceRobotPlant.fmu"
    with zipfile.ZipFile(fmu) as z:
        libs = [n for n in z.namelist() if n.startswith("binaries/x86_64-linux/")]
    assert libs == ["binaries/x86_64-linux/SpaceRobotPlant.so"]
    assert validate_fmu(str(fmu)) == []
    with FmuHost(fmu) as host:
        host.init()
        assert "step size" in host.error(host.step, 0.0, -1.0)   # do_step's own fmi3Error
        n = len(host.messages)
        host.set(tau1=math.nan)               # without the shim: only a message, fmi3OK
        assert any("tau1" in m for m in host.errors(n))
        host.step(0.0, 1e-3)


def test_shim_source_compiles_without_warnings(tmp_path):
    from spacerobot_build import build_fmus, shim

    header = (shim.fmi3_headers() / "fmi3FunctionTypes.h").read_text()
    (tmp_path / "fmi3_forwarders.h").write_text(build_fmus.fmi3_forwarders(header))
    command = build_fmus.shim3_compile_command(tmp_path / "shim.so", "token", tmp_path,
                                               0x7FFFFF00, ["-Wall", "-Wextra"])
    proc = subprocess.run(command, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    listing = subprocess.run(["nm", "-D", "--defined-only", str(tmp_path / "shim.so")],
                             capture_output=True, text=True, check=True).stdout
    exported = {line.split()[-1] for line in listing.splitlines() if " T fmi3" in line}
    declared = set(re.findall(r"fmi3(\w+)TYPE\s*\(", header))
    assert exported == {f"fmi3{n}" for n in declared}
    versions = subprocess.run(["objdump", "-T", str(tmp_path / "shim.so")], capture_output=True,
                              text=True, check=True).stdout
    glibc = {tuple(map(int, v.split("."))) for v in re.findall(r"GLIBC_([0-9.]+)", versions)}
    assert max(glibc) <= (2, 17)
    assert ctypes.CDLL(str(tmp_path / "shim.so")).fmi3GetVersion
