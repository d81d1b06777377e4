"""Tests of build/build_fmus.py and the FMI status shim, on a tiny probe FMU.

The probe package ``fmu_probe`` (written to a temporary folder) follows the
project conventions: ``interface.py`` with the table, ``ProbeModel.py`` with
the slave, which reports bad values with ``self.log(..., Fmi2Status.error)``.
Its model: input u [m], parameter gain [1] (must be >= 0), outputs
y = gain * integral of u dt [m.s] (no direct feedthrough) and v = gain * u [m].
"""
from __future__ import annotations

import compileall
import contextlib
import math
import os
import shutil
import subprocess
import sys
import threading
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
import pythonfmu
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Error, fmi2OK
from fmpy.validation import validate_fmu
from fmu_host import FmuHost

from spacerobot_build import build_fmus
from spacerobot_build.build_fmus import BuildError, build_fmu, parse_unit

PROBE_INTERFACE = '''\
"""Interface table of the ProbeModel test FMU."""
MODEL_NAME = "ProbeModel"
MODEL_DESCRIPTION = "Probe FMU of the build tests: y = gain * integral of u, v = gain * u"
VARIABLES = [
    dict(name="u", causality="input", unit="m", description="Probe input",
         start=0.0, variability="continuous", type="Real"),
    dict(name="gain", causality="parameter", unit="1", description="Gain, must be >= 0",
         start=1.0, variability="fixed", type="Real"),
    dict(name="y", causality="output", unit="m.s", description="gain times the integral of u",
         variability="continuous", type="Real", depends_on=()),
    dict(name="v", causality="output", unit="m", description="gain times u",
         variability="continuous", type="Real", depends_on=("u",)),
]
'''

PROBE_SLAVE = '''\
"""Probe slave following the error convention of build/build_fmus.py."""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

from fmu_probe.interface import VARIABLES


class ProbeModel(Fmi2Slave):

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.integral = 0.0
        for var in VARIABLES:
            if "start" in var:
                setattr(self, var["name"], var["start"])
        special = {
            "u": dict(setter=self._set_u),
            "y": dict(getter=lambda: self.gain * self.integral),
            "v": dict(getter=lambda: self.gain * self.u),
        }
        for var in VARIABLES:
            self.register_variable(Real(
                var["name"], causality=Fmi2Causality[var["causality"]],
                variability=Fmi2Variability[var["variability"]],
                description=var["description"], **special.get(var["name"], {})))

    def _set_u(self, value):
        if not math.isfinite(value):
            self.log(f"input u = {value} is not finite; value ignored, 0% applied",
                     Fmi2Status.error)
            return
        self.u = value

    def exit_initialization_mode(self):
        if not self.gain >= 0:
            self.log(f"parameter gain = {self.gain} must be >= 0", Fmi2Status.error)
        else:
            self.log(f"initialized with gain = {self.gain}")

    def do_step(self, current_time, step_size):
        if abs(self.u) > 1e6:
            self.log(f"u = {self.u} too large for a step", Fmi2Status.error)
            return False
        self.integral += self.u * step_size
        return True

    def _get_fmu_state(self):
        return dict(super()._get_fmu_state(), integral=self.integral)
'''

U, GAIN, Y, V = range(4)  # value references, in table order
PYTHONFMU_LIBRARY = (Path(pythonfmu.__file__).parent
                     / "resources/binaries/linux64/libpythonfmu-export.so")


def write_probe(root: Path, interface: str = PROBE_INTERFACE) -> Path:
    """Write the probe package under ``root`` and return its directory."""
    package = root / "fmu_probe"
    package.mkdir(parents=True)
    (package / "interface.py").write_text(interface)
    (package / "ProbeModel.py").write_text(PROBE_SLAVE)
    return package


# pytest-xdist (--dist loadgroup): the probe FMUs (module fixtures) are built once.
pytestmark = pytest.mark.xdist_group("build")


@pytest.fixture(scope="module")
def probe_dir(tmp_path_factory) -> Path:
    package = write_probe(tmp_path_factory.mktemp("probe_src"))
    compileall.compile_dir(package, quiet=1)  # a __pycache__ the build must drop
    return package


@pytest.fixture(scope="module")
def probe_fmu(probe_dir, tmp_path_factory) -> Path:
    return build_fmu(probe_dir, tmp_path_factory.mktemp("probe_fmu"))


@pytest.fixture(scope="module")
def probe_fmu_no_shim(probe_dir, tmp_path_factory) -> Path:
    with pytest.warns(UserWarning, match="without the FMI status shim"):
        return build_fmu(probe_dir, tmp_path_factory.mktemp("probe_no_shim"), shim=False)


@contextlib.contextmanager
def instance(fmu: Path, unzip_dir: Path, name: str = "probe", logging_on: bool = False):
    """An instantiated FMU2Slave and the list of (status, message) it logs."""
    with FmuHost(fmu, unzip_dir, name, logging_on=logging_on) as host:
        yield host.fmu, host.messages


def initialize(slave: FMU2Slave, gain: float = 1.0) -> None:
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.setReal([GAIN], [gain])
    slave.exitInitializationMode()


def errors(messages) -> list[str]:
    return [text for status, text in messages if status == fmi2Error]


# --- the unit parser and the checks of the interface table --------------------

@pytest.mark.parametrize("unit, exponents", [
    ("rad", {"rad": 1}),
    ("rad/s", {"rad": 1, "s": -1}),
    ("rad/s2", {"rad": 1, "s": -2}),
    ("m", {"m": 1}),
    ("m/s", {"m": 1, "s": -1}),
    ("kg", {"kg": 1}),
    ("kg.m2", {"kg": 1, "m": 2}),
    ("kg.m/s", {"kg": 1, "m": 1, "s": -1}),
    ("kg.m2/s", {"kg": 1, "m": 2, "s": -1}),
    ("N.m", {"kg": 1, "m": 2, "s": -2}),
    ("N.m/rad", {"kg": 1, "m": 2, "s": -2, "rad": -1}),
    ("N.m.s/rad", {"kg": 1, "m": 2, "s": -1, "rad": -1}),
    ("J", {"kg": 1, "m": 2, "s": -2}),
    ("s", {"s": 1}),
    ("1/s", {"s": -1}),
    ("1", {}),
    ("m.s", {"m": 1, "s": 1}),
    ("s-1", {"s": -1}),
])
def test_parse_unit(unit, exponents):
    assert parse_unit(unit) == exponents


@pytest.mark.parametrize("unit", ["furlong", "mm", "m/s/s", "N m", "kg.", ""])
def test_parse_unit_rejects_unknown_units(unit):
    with pytest.raises(BuildError, match=f"unit {unit!r}"):
        parse_unit(unit)


@pytest.mark.parametrize("old, new, culprit", [
    ('unit="m.s"', 'unit="furlong/fortnight"', "'furlong/fortnight'"),
    ('description="gain times u"', 'description=""', "variable 'v' has no description"),
    ('depends_on=("u",)', 'depends_on=("w",)', "variable 'v': depends_on"),
    ('variability="fixed"', 'variability="continuous"', "variable 'gain'"),
])
def test_bad_interface_table_fails_the_build(tmp_path, old, new, culprit):
    package = write_probe(tmp_path, PROBE_INTERFACE.replace(old, new))
    with pytest.raises(BuildError, match=culprit):
        build_fmu(package, tmp_path / "out")
    assert not (tmp_path / "out" / "ProbeModel.fmu").exists()


def test_missing_slave_script_fails_the_build(tmp_path):
    package = write_probe(tmp_path)
    (package / "ProbeModel.py").unlink()
    with pytest.raises(BuildError, match="ProbeModel.py does not exist"):
        build_fmu(package, tmp_path)


def test_missing_c_compiler_fails_the_build(probe_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc")
    with pytest.raises(BuildError, match="no C compiler found .*--no-shim"):
        build_fmu(probe_dir, tmp_path)


# --- modelDescription.xml and archive ----------------------------------------

def test_validate_fmu_reports_no_problem(probe_fmu, probe_fmu_no_shim):
    assert validate_fmu(str(probe_fmu)) == []
    assert validate_fmu(str(probe_fmu_no_shim)) == []


def test_units_and_unit_definitions(probe_fmu):
    md = read_model_description(str(probe_fmu))
    assert {v.name: v.unit for v in md.modelVariables} == {
        "u": "m", "gain": "1", "y": "m.s", "v": "m"}
    base = {unit.name: unit.baseUnit for unit in md.unitDefinitions}
    assert set(base) == {"m", "1", "m.s"}
    exponents = ("kg", "m", "s", "A", "K", "mol", "cd", "rad", "factor", "offset")
    assert [getattr(base["m.s"], e) for e in exponents] == [0, 1, 1, 0, 0, 0, 0, 0, 1, 0]
    assert [getattr(base["1"], e) for e in exponents] == [0] * 8 + [1, 0]


def test_variable_attributes(probe_fmu):
    md = read_model_description(str(probe_fmu))
    variables = {v.name: v for v in md.modelVariables}
    assert all(v.description for v in md.modelVariables)
    gain = variables["gain"]
    assert (gain.causality, gain.variability, gain.initial) == ("parameter", "fixed", "exact")
    assert float(gain.start) == 1.0
    assert (variables["u"].causality, float(variables["u"].start)) == ("input", 0.0)
    assert {variables[n].initial for n in ("y", "v")} == {"calculated"}
    assert variables["y"].start is None


def test_model_structure(probe_fmu):
    md = read_model_description(str(probe_fmu))
    outputs = {u.variable.name: ([d.name for d in u.dependencies], u.dependenciesKind)
               for u in md.outputs}
    assert outputs == {"y": ([], None), "v": (["u"], ["dependent"])}
    initial = {u.variable.name: [d.name for d in u.dependencies] for u in md.initialUnknowns}
    assert initial == {"y": ["gain"], "v": ["u", "gain"]}


def test_model_attributes(probe_fmu):
    md = read_model_description(str(probe_fmu))
    assert md.description.startswith("Probe FMU of the build tests")
    experiment = md.defaultExperiment
    assert [float(experiment.startTime), float(experiment.stopTime),
            float(experiment.stepSize)] == [0.0, 20.0, 1e-3]
    cs = md.coSimulation
    assert not cs.needsExecutionTool
    assert cs.canHandleVariableCommunicationStepSize
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    xml = zipfile.ZipFile(probe_fmu).read("modelDescription.xml").decode()
    assert 'needsExecutionTool="false"' in xml


def test_archive_contents(probe_fmu, probe_dir):
    assert (probe_dir / "__pycache__").is_dir()
    with zipfile.ZipFile(probe_fmu) as fmu:
        names = fmu.namelist()
        shim = fmu.read("binaries/linux64/ProbeModel.so")
        inner = fmu.read("binaries/linux64/ProbeModel_pythonfmu.so")
    for name in names:
        parts = name.split("/")
        assert "__pycache__" not in parts and not name.endswith(".pyc"), name
        assert not {"orchestrator", "tests", "build"} & set(parts), name
    resources = {n.split("/")[1] for n in names if n.startswith("resources/")}
    tag = build_fmus.content_digest(probe_dir)[:12]
    assert resources == {f"ProbeModel_{tag}.py", "slavemodule.txt", "pythonfmu",
                         f"fmu_probe_{tag}", f"fmu_runtime_{tag}", "requirements.txt",
                         "native.sha256", "build_python.txt"}
    with zipfile.ZipFile(probe_fmu) as fmu:       # the interpreter a C host tries second
        assert fmu.read("resources/build_python.txt").decode() == f"{sys.executable}\n"
    assert not [n for n in names if n.startswith("binaries/") and
                not n.startswith("binaries/linux64/")], names   # no unshimmed Windows DLL
    assert f"resources/fmu_probe_{tag}/interface.py" in names
    # the runtime is staged under the build's name, with its imports renamed
    assert f"resources/fmu_runtime_{tag}/pythonfmu_compat.py" in names
    assert inner == PYTHONFMU_LIBRARY.read_bytes()
    assert shim != inner


def test_no_shim_build_ships_pythonfmu_binary_alone(probe_fmu_no_shim, tmp_path):
    with zipfile.ZipFile(probe_fmu_no_shim) as fmu:
        assert "binaries/linux64/ProbeModel_pythonfmu.so" not in fmu.namelist()
        assert fmu.read("binaries/linux64/ProbeModel.so") == PYTHONFMU_LIBRARY.read_bytes()
    # Without the shim a logged error is only a message: fmi2SetReal returns fmi2OK.
    with instance(probe_fmu_no_shim, tmp_path / "x", logging_on=True) as (slave, messages):
        initialize(slave)
        slave.setReal([U], [math.nan])
        # pythonfmu passes the text unescaped as the printf format: a formatting host
        # (e.g. fmpy's default logger) would read "0% a" as a conversion.
        assert errors(messages) == ["input u = nan is not finite; value ignored, 0% applied"]


def test_build_all_and_cli(probe_dir, tmp_path, monkeypatch):
    monkeypatch.setitem(build_fmus.PACKAGES, "plant", str(probe_dir))
    monkeypatch.setitem(build_fmus.PACKAGES, "controller", str(probe_dir))
    assert build_fmus.build_all(tmp_path / "all") == [tmp_path / "all" / "ProbeModel.fmu"] * 2
    assert build_fmus.main(["--only", "plant", "--out", str(tmp_path / "cli")]) == 0
    assert (tmp_path / "cli" / "ProbeModel.fmu").is_file()
    script = Path(build_fmus.__file__)
    help_text = subprocess.run([sys.executable, str(script), "--help"],
                               capture_output=True, text=True, check=True).stdout
    assert "--only" in help_text and "--no-shim" in help_text


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_project_fmu_hygiene(project_fmus, fmi, key):
    """The real FMUs meet docs/design.md, section 4, in both FMI versions: validate_fmu
    reports zero problems; the model identifier, the default experiment (20 s, 1 ms steps);
    the table's variables with their descriptions and units come first (FMI 3.0 adds
    ``time`` and the plant's Model Exchange variables after them: tests/test_fmi3_fmus.py),
    every Real / Float64 has a declared unit; the outputs in order, and as the initial
    unknowns; FMU state, a variable communication step and no execution tool declared as
    written; both libraries and exactly the project's resources shipped, no sources and no
    byte code. Only the FMI 3.0 plant has Model Exchange (in the same FMU as Co-Simulation)."""
    package = build_fmus.PACKAGES[key]
    fmu = project_fmus[key]
    assert validate_fmu(str(fmu)) == []
    interface = build_fmus.load_interface(package)
    table = interface.VARIABLES
    md = read_model_description(str(fmu))
    assert md.fmiVersion == fmi.fmi_version and md.coSimulation.modelIdentifier == interface.MODEL_NAME
    assert (md.modelExchange is not None) == (key == "plant" and fmi.version == 3)
    assert md.defaultExperiment.stopTime == "20.0" and md.defaultExperiment.stepSize == "0.001"
    variables = [(v.name, v.description, v.unit) for v in md.modelVariables]
    assert variables[:len(table)] == [
        (var["name"], var["description"], var["unit"] if var["type"] == "Real" else None)
        for var in table]
    if fmi.version == 2:
        assert len(variables) == len(table)
    units = {u.name for u in md.unitDefinitions}
    reals = [v for v in md.modelVariables if v.type == fmi.real]
    assert reals and all(v.unit in units for v in reals)
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [u.variable for u in md.outputs] == outputs
    output_names = {var["name"] for var in table if var["causality"] == "output"}
    initial_unknowns = {u.variable.name for u in md.initialUnknowns}
    if md.modelExchange is None:
        assert initial_unknowns == output_names
    else:                        # FMI 3.0 Model Exchange: also the derivatives (and p0)
        assert output_names < initial_unknowns
    assert not md.coSimulation.needsExecutionTool
    model = md.coSimulation.modelIdentifier
    with zipfile.ZipFile(fmu) as archive:
        names = archive.namelist()
        root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    for kind in ("CoSimulation", "ModelExchange"):            # the flags as written
        flags = root.find(kind)
        if flags is not None:
            assert [flags.get(flag) for flag in fmi.state_flags] == ["true", "true"], kind
            assert flags.get("needsExecutionTool") == "false"
    assert root.find("CoSimulation").get("canHandleVariableCommunicationStepSize") == "true"
    binaries = f"binaries/{fmi.platform}"
    assert {f"{binaries}/{model}.so", f"{binaries}/{model}_{fmi.tool}.so"} <= set(names)
    tag = build_fmus.content_digest(package, fmi_version=fmi.version)[:12]
    assert {n.split("/")[1] for n in names if n.startswith("resources/")} == {
        f"{model}{fmi.slave_suffix}_{tag}.py", "slavemodule.txt", fmi.tool, f"{package}_{tag}",
        f"fmu_runtime_{tag}", "requirements.txt", "native.sha256", "build_python.txt"}
    assert not [n for n in names
                if n.startswith("sources/") or "__pycache__" in n or n.endswith(".pyc")]


# --- FMI status shim ----------------------------------------------------------

def run_probe(slave, inputs, bad=None):
    """Step with ``inputs`` (dt = 0.1); before step ``bad[0]``, set u = ``bad[1]``."""
    results = []
    for k, u in enumerate(inputs):
        slave.setReal([U], [u])
        if bad is not None and k == bad[0]:
            with pytest.raises(FMICallException) as failure:
                slave.setReal([U], [bad[1]])
            assert failure.value.status == fmi2Error
        slave.doStep(0.1 * k, 0.1)
        results.append(slave.getReal([Y, V]))
    return results


@pytest.mark.parametrize("bad_value", [math.nan, math.inf, -math.inf])
def test_bad_input_gives_error_and_instance_keeps_working(probe_fmu, tmp_path, bad_value):
    inputs = [1.0, 2.0, 3.0, 4.0, 5.0]
    with instance(probe_fmu, tmp_path / "x", "reference") as (slave, _):
        initialize(slave, gain=2.0)
        expected = run_probe(slave, inputs)
    with instance(probe_fmu, tmp_path / "x", "faulty") as (slave, messages):
        initialize(slave, gain=2.0)
        assert run_probe(slave, inputs, bad=(2, bad_value)) == expected
        slave.terminate()
    # The shim doubles '%': the message is a printf format printing the text verbatim.
    assert errors(messages) == [f"input u = {bad_value} is not finite; value ignored, 0%% applied"]
    assert expected[-1] == pytest.approx([2.0 * 1.5, 10.0])


def test_failed_do_step_gives_error_and_instance_keeps_working(probe_fmu, tmp_path):
    with instance(probe_fmu, tmp_path / "x") as (slave, messages):
        initialize(slave)
        slave.setReal([U], [1.0])
        slave.doStep(0.0, 0.1)
        slave.setReal([U], [1e7])
        with pytest.raises(FMICallException) as failure:
            slave.doStep(0.1, 0.1)  # do_step logs an error and returns False
        assert failure.value.status == fmi2Error
        assert errors(messages) == ["u = 10000000.0 too large for a step"]
        slave.setReal([U], [1.0])
        slave.doStep(0.1, 0.1)
        assert slave.getReal([Y]) == pytest.approx([0.2])


def test_bad_parameter_gives_error_in_exit_initialization_mode(probe_fmu, tmp_path):
    with instance(probe_fmu, tmp_path / "x") as (slave, messages):
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.setReal([GAIN], [-1.0])
        with pytest.raises(FMICallException) as failure:
            slave.exitInitializationMode()
        assert failure.value.status == fmi2Error
        assert errors(messages) == ["parameter gain = -1.0 must be >= 0"]
        slave.reset()  # the instance recovers through fmi2Reset
        initialize(slave, gain=3.0)
        slave.setReal([U], [1.0])
        slave.doStep(0.0, 0.5)
        assert slave.getReal([Y, V]) == pytest.approx([1.5, 3.0])


def test_bad_parameter_fails_simulate_fmu(probe_fmu):
    with pytest.raises(FMICallException) as failure:
        simulate_fmu(str(probe_fmu), stop_time=0.1, output_interval=0.01,
                     start_values={"gain": -1.0})
    assert failure.value.function == "fmi2ExitInitializationMode"
    assert failure.value.status == fmi2Error


def test_simulate_fmu(probe_fmu):
    signal = np.array([(0.0, 2.0), (1.0, 2.0)], dtype=[("time", float), ("u", float)])
    result = simulate_fmu(str(probe_fmu), stop_time=1.0, output_interval=0.01,
                          start_values={"gain": 0.5}, input=signal)
    assert result["y"][-1] == pytest.approx(1.0)
    assert result["v"][-1] == pytest.approx(1.0)


def test_errors_reach_logger_with_logging_off(probe_fmu, tmp_path):
    with instance(probe_fmu, tmp_path / "x", logging_on=False) as (slave, messages):
        initialize(slave)
        assert messages == []  # the OK message of exit_initialization_mode is held back
        with pytest.raises(FMICallException):
            slave.setReal([U], [math.nan])
        assert messages == [(fmi2Error, "input u = nan is not finite; value ignored, 0%% applied")]


@pytest.mark.parametrize("logging_on, categories, expected", [
    (False, None, []),
    (True, None, [(fmi2OK, "initialized with gain = 1.0")]),
    (False, [], [(fmi2OK, "initialized with gain = 1.0")]),      # setDebugLogging(True)
    (True, ["logStatusError"], []),                              # OK messages are "logAll"
    (True, ["logAll"], [(fmi2OK, "initialized with gain = 1.0")]),
], ids=["off", "on", "switched-on", "other-category", "logAll"])
def test_ok_messages_follow_host_logging(probe_fmu, tmp_path, logging_on, categories, expected):
    with instance(probe_fmu, tmp_path / "x", logging_on=logging_on) as (slave, messages):
        if categories is not None:
            slave.setDebugLogging(True, categories)
        initialize(slave)
        assert messages == expected


def test_fmu_state_round_trip(probe_fmu, tmp_path):
    with instance(probe_fmu, tmp_path / "x") as (slave, _):
        initialize(slave)
        slave.setReal([U], [1.0])
        slave.doStep(0.0, 0.5)
        state = slave.getFMUstate()
        serialized = slave.serializeFMUstate(state)
        slave.doStep(0.5, 0.5)
        assert slave.getReal([Y]) == pytest.approx([1.0])
        slave.setFMUstate(state)
        assert slave.getReal([Y]) == pytest.approx([0.5])
        slave.doStep(0.5, 0.5)
        restored = slave.deSerializeFMUstate(serialized)
        slave.setFMUstate(restored)
        assert slave.getReal([Y]) == pytest.approx([0.5])
        slave.freeFMUstate(state)
        slave.freeFMUstate(restored)


def test_two_instances_are_independent(probe_fmu, tmp_path):
    unzip_dir = tmp_path / "x"
    with instance(probe_fmu, unzip_dir, "a") as (a, a_messages), \
            instance(probe_fmu, unzip_dir, "b") as (b, b_messages):
        initialize(a, gain=1.0)
        initialize(b, gain=3.0)
        for k in range(4):
            a.setReal([U], [1.0])
            b.setReal([U], [2.0])
            if k == 1:
                with pytest.raises(FMICallException):
                    a.setReal([U], [math.nan])
                b.doStep(0.1 * k, 0.1)  # b is unaffected by a's failed call
                a.doStep(0.1 * k, 0.1)
            else:
                a.doStep(0.1 * k, 0.1)
                b.doStep(0.1 * k, 0.1)
        assert a.getReal([Y, V]) == pytest.approx([0.4, 1.0])
        assert b.getReal([Y, V]) == pytest.approx([2.4, 6.0])
    assert len(errors(a_messages)) == 1
    assert b_messages == []


def test_instances_in_parallel_threads(probe_fmu, tmp_path):
    """Errors are per instance even when two instances run in two threads."""
    unzip_dir = tmp_path / "x"
    n_steps = 300
    outcome = {}
    start = threading.Barrier(2)

    def run(name, inject_nan):
        with instance(probe_fmu, unzip_dir, name) as (slave, messages):
            initialize(slave)
            failures = 0
            start.wait()
            for k in range(n_steps):
                try:
                    slave.setReal([U], [math.nan if inject_nan and k % 3 == 1 else 1.0])
                except FMICallException:
                    failures += 1
                slave.doStep(0.01 * k, 0.01)
            outcome[name] = (failures, len(errors(messages)), slave.getReal([Y])[0])

    extract(str(probe_fmu), unzipdir=str(unzip_dir))
    threads = [threading.Thread(target=run, args=("faulty", True)),
               threading.Thread(target=run, args=("clean", False))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert outcome["faulty"][:2] == (n_steps // 3, n_steps // 3)
    assert outcome["faulty"][2] == pytest.approx(0.01 * n_steps)  # NaN ignored, u stays 1
    assert outcome["clean"] == (0, 0, pytest.approx(0.01 * n_steps))


def test_shim_source_compiles_without_warnings(tmp_path):
    command = build_fmus.shim_compile_command(tmp_path / "shim.so", "some-guid",
                                              "fmu_plant_0123", ["-Wall", "-Wextra"])
    proc = subprocess.run(command, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr


def test_shim_source_needs_a_guid(tmp_path):
    command = [c for c in build_fmus.shim_compile_command(tmp_path / "shim.so", "x", "p")
               if not c.startswith("-DSHIM_MODEL_GUID")]
    proc = subprocess.run(command, capture_output=True, text=True)
    assert proc.returncode != 0 and "SHIM_MODEL_GUID" in proc.stderr


def test_shim_exports_the_fmi2_co_simulation_api(probe_fmu, tmp_path):
    shim = tmp_path / "ProbeModel.so"
    shim.write_bytes(zipfile.ZipFile(probe_fmu).read("binaries/linux64/ProbeModel.so"))
    listing = subprocess.run(["nm", "-D", "--defined-only", str(shim)],
                             capture_output=True, text=True, check=True).stdout
    assert {line.split()[-1] for line in listing.splitlines()} == set("""
        fmi2GetTypesPlatform fmi2GetVersion fmi2SetDebugLogging fmi2Instantiate
        fmi2FreeInstance fmi2SetupExperiment fmi2EnterInitializationMode
        fmi2ExitInitializationMode fmi2Terminate fmi2Reset fmi2GetReal fmi2GetInteger
        fmi2GetBoolean fmi2GetString fmi2SetReal fmi2SetInteger fmi2SetBoolean
        fmi2SetString fmi2GetFMUstate fmi2SetFMUstate fmi2FreeFMUstate
        fmi2SerializedFMUstateSize fmi2SerializeFMUstate fmi2DeSerializeFMUstate
        fmi2GetDirectionalDerivative fmi2SetRealInputDerivatives
        fmi2GetRealOutputDerivatives fmi2DoStep fmi2CancelStep fmi2GetStatus
        fmi2GetRealStatus fmi2GetIntegerStatus fmi2GetBooleanStatus fmi2GetStringStatus
        """.split())


@pytest.mark.parametrize("fmi_version", [2, 3])
def test_no_use_after_free_at_process_exit(fmi_version, request, tmp_path):
    """pythonfmu 0.7.0 and pythonfmu3 0.3.4 free their interpreter state twice at exit (a
    static destructor, then finalizePythonInterpreter writing into the freed block), which
    intermittently aborted hosts with "corrupted double-linked list" after all work was
    done. Both status shims call finalizePythonInterpreter from an atexit handler first;
    valgrind must report no invalid access in it.

    The host is the project's C host (dlopen, no fmpy): the exit path is the library's
    own, whoever loaded it, and valgrind runs a third faster without a host interpreter.
    With an FMU built ``--no-shim`` this host does report the invalid read (docs/design.md,
    section 9)."""
    plant_fmu = (request.getfixturevalue("plant_fmu") if fmi_version == 2
                 else request.getfixturevalue("fmi3_fmus")["plant"])
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind is not installed")
    from c_host import compile_c_host, run_c_host

    from orchestrator.interop.hosts import c_host_env

    folder = tmp_path / "fmu"
    zipfile.ZipFile(plant_fmu).extractall(folder)
    # byte-compiled here, natively: compiling the package under valgrind takes 2 s of the
    # run and has nothing to do with the exit path
    assert compileall.compile_dir(str(folder / "resources"), quiet=1)
    md = read_model_description(str(plant_fmu))
    model = md.coSimulation.modelIdentifier
    vr = next(v.valueReference for v in md.modelVariables if v.causality == "output")
    platform, resources = (("linux64", (folder / "resources").as_uri()) if fmi_version == 2
                           else ("x86_64-linux", f"{folder}/resources/"))
    report = tmp_path / "valgrind.txt"
    # addressability errors only (--undef-value-errors=no): an invalid read is one of them.
    # --vex-guest-chase=no translates the code in smaller blocks (a third less CPU for this
    # run, where translating the interpreter and numpy is most of the work), --leak-check=no
    # skips the leak scan at exit; the --no-shim builds are still reported with both
    run, = run_c_host(compile_c_host(tmp_path, fmi_version),
                      folder / "binaries" / platform / f"{model}.so", md.guid, "plant", 10, vr,
                      [resources], dict(os.environ, **c_host_env()),
                      user=[valgrind, "--error-limit=no", "--undef-value-errors=no",
                            "--vex-guest-chase=no", "--leak-check=no",
                            f"--log-file={report}"], timeout=500)
    assert run["instantiated"] and set(run["status"].values()) == {0}, run
    text = report.read_text()
    assert "ERROR SUMMARY" in text                        # valgrind really ran
    assert "finalizePythonInterpreter" not in text, text[-4000:]
