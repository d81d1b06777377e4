"""SSP 1.0 export (orchestrator.interop.ssp): archive layout, schema validity, what libcosim,
ecos and fmpy need from the file, parameter sets, bad input, CLI."""
from __future__ import annotations

import os
import re
import shutil
import zipfile
from pathlib import Path

import pytest
from lxml import etree

from orchestrator.cli import main as cli
from orchestrator.cosim.master import Slave
from orchestrator.errors import ConfigurationError
from orchestrator.interop import hosts, ssp

NS = ssp.NS


@pytest.fixture(scope="module")
def archive(built_fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("ssp") / "loop.ssp"
    return ssp.export_ssp(out, None, stop_time=3.0, step=1e-3, fmus=built_fmus)


@pytest.fixture(scope="module")
def ssd_root(archive):
    with zipfile.ZipFile(archive) as z:
        return etree.fromstring(z.read("SystemStructure.ssd"))


def _ssv(archive, name):
    with zipfile.ZipFile(archive) as z:
        return etree.fromstring(z.read(f"resources/{name}.ssv"))


def test_archive_layout(archive, built_fmus):
    with zipfile.ZipFile(archive) as z:
        names = set(z.namelist())
        assert names == {"SystemStructure.ssd", "resources/SpaceRobotPlant.fmu",
                         "resources/FlexJointController.fmu", "resources/plant.ssv",
                         "resources/controller.ssv"}
        assert z.read("resources/SpaceRobotPlant.fmu") == built_fmus["plant"].read_bytes()
        assert z.read("resources/FlexJointController.fmu") == \
            built_fmus["controller"].read_bytes()


def test_validates_against_ssp_schema(archive):
    from fmpy.ssp.ssd import read_ssd, read_ssv

    assert ssp.validate_ssp(archive) == []
    sd = read_ssd(str(archive), validate=True)          # fmpy's own reader + XSD
    assert sd.version == "1.0"
    assert sorted(c.name for c in sd.system.elements) == ["controller", "plant"]
    for name in ("plant", "controller"):
        ps = read_ssv(str(archive), resource=f"resources/{name}.ssv", validate=True)
        assert ps.name == ssp.PARAMETER_SET and ps.parameters


def test_validation_reports_schema_errors(archive, tmp_path):
    bad = tmp_path / "bad.ssp"
    with zipfile.ZipFile(archive) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.namelist():
            data = zin.read(item)
            if item == "SystemStructure.ssd":
                data = data.replace(b' version="1.0" name=', b" name=", 1)  # required attribute
                data = data.replace(b'kind="output"', b'kind="sideways"', 1)
            if item == "resources/plant.ssv":
                data = data.replace(b'<ssv:Real value="100.0"', b'<ssv:Real value="heavy"', 1)
            zout.writestr(item, data)
    problems = ssp.validate_ssp(bad)
    text = "\n".join(problems)
    assert "version" in text and "sideways" in text and "heavy" in text, text
    broken = tmp_path / "broken.ssp"
    with zipfile.ZipFile(archive) as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.namelist():
            data = zin.read(item)
            zout.writestr(item, data[:200] if item == "SystemStructure.ssd" else data)
    assert "not well-formed XML" in ssp.validate_ssp(broken)[0]


def test_what_libcosim_and_ecos_parse(archive, ssd_root):
    """Literal prefixes, a flat list of components, a type on every connector and
    the base step as osp:FixedStepAlgorithm (libcosim has no default step)."""
    with zipfile.ZipFile(archive) as z:
        text = z.read("SystemStructure.ssd").decode()
    assert text.splitlines()[1].startswith("<ssd:SystemStructureDescription ")
    for tag in re.findall(r"<(/?)([A-Za-z_][\w.-]*(?::[\w.-]+)?)", text):
        name = tag[1]
        assert name.split(":")[0] in ("ssd", "ssc", "osp"), f"unprefixed or foreign tag {name}"
    elements = ssd_root.find("ssd:System/ssd:Elements", NS)
    assert [e.tag for e in elements] == [f"{{{NS['ssd']}}}Component"] * 2
    for con in ssd_root.iterfind(".//ssd:Connector", NS):
        assert con.find("ssc:Real", NS) is not None
    step = ssd_root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/"
                         "osp:FixedStepAlgorithm", NS)
    assert float(step.get("baseStepSize")) == 1e-3
    assert hosts.ssd_base_step(archive) == 1e-3
    assert float(ssd_root.find("ssd:DefaultExperiment", NS).get("stopTime")) == 3.0


def test_connectors_and_connections(ssd_root, built_fmus):
    comps = {c.get("name"): c for c in ssd_root.iterfind(".//ssd:Component", NS)}
    kinds = {name: {con.get("name"): con.get("kind")
                    for con in c.iterfind("ssd:Connectors/ssd:Connector", NS)}
             for name, c in comps.items()}
    plant = Slave("plant", built_fmus["plant"])
    ctrl = Slave("controller", built_fmus["controller"])
    # every output is declared (fmpy records exactly the connectors) ...
    for s in (plant, ctrl):
        outs = {n for n, v in s.vars.items() if v.causality == "output"}
        assert outs <= set(kinds[s.name])
    # ... inputs only when connected (fmpy mis-wires an unconnected input connector)
    assert {n for n, k in kinds["plant"].items() if k == "input"} == {"tau1", "tau2"}
    assert {n for n, k in kinds["controller"].items() if k == "input"} == {
        "q1", "q2", "dq1", "dq2", "dtheta1", "dtheta2"}
    cons = {(c.get("startElement"), c.get("startConnector"), c.get("endElement"),
             c.get("endConnector")) for c in ssd_root.iterfind(".//ssd:Connection", NS)}
    expected = {("plant", n, "controller", n) for n in ("q1", "q2", "dq1", "dq2", "dtheta1",
                                                         "dtheta2")}
    expected |= {("controller", n, "plant", n) for n in ("tau1", "tau2")}
    assert cons == expected
    # units referenced by connectors are defined
    units = {u.get("name") for u in ssd_root.iterfind("ssd:Units/ssc:Unit", NS)}
    for con in ssd_root.iterfind(".//ssd:Connector/ssc:Real", NS):
        assert con.get("unit") is None or con.get("unit") in units


def _values(root):
    out = {}
    for p in root.iterfind("ssv:Parameters/ssv:Parameter", NS):
        (child,) = list(p)
        out[p.get("name")] = (etree.QName(child).localname, child.get("value"))
    return out


def test_parameter_sets_hold_the_paper_settings(archive, built_fmus):
    for name in ("plant", "controller"):
        root = _ssv(archive, name)
        assert root.get("name") == ssp.PARAMETER_SET
        vals = _values(root)
        s = Slave(name, built_fmus[name])
        params = {n: v for n, v in s.vars.items() if v.causality == "parameter"}
        assert set(vals) == set(params)
        for n, v in params.items():
            typ, lit = vals[n]
            assert typ == v.type
            if v.type == "Real":
                assert float(lit) == float(v.start)
            elif v.type == "Boolean":
                assert lit == ("true" if str(v.start).lower() in ("true", "1") else "false")
            else:
                assert int(lit) == int(v.start)
    ctrl = _values(_ssv(archive, "controller"))
    # a few of the paper's numbers (docs/design.md, section 3)
    assert ctrl["Kv1"] == ("Real", "25.0") and ctrl["gamma"] == ("Real", "45.0")
    assert ctrl["n_hidden"] == ("Integer", "35") and ctrl["enable_fast"] == ("Boolean", "true")
    assert _values(_ssv(archive, "plant"))["K1"] == ("Real", "200.0")


def test_overrides_and_fmpy_parameter_set(built_fmus, tmp_path):
    out = ssp.export_ssp(tmp_path / "p.ssp", None, stop_time=1.0, fmus=built_fmus,
                         parameters={"plant.m_payload": 5, "controller.enable_fast": "off",
                                     "seed": 7, "plant.K1": 150})
    assert ssp.validate_ssp(out) == []
    plant, ctrl = _values(_ssv(out, "plant")), _values(_ssv(out, "controller"))
    assert plant["m_payload"] == ("Real", "5.0") and plant["K1"] == ("Real", "150.0")
    assert ctrl["enable_fast"] == ("Boolean", "false") and ctrl["seed"] == ("Integer", "7")
    k1 = Slave("controller", built_fmus["controller"]).vars["K1"].start
    assert ctrl["K1"] == ("Real", repr(float(k1)))         # controller.K1 untouched
    ps = {p.name: p for p in hosts.fmpy_parameter_set(out).parameters}
    assert ps["plant.m_payload"].value == "5.0"
    assert ps["controller.enable_fast"].value == 0.0       # fmpy sets Booleans as value != 0.0
    assert ps["controller.adapt_widths"].value == 1.0
    assert all(n.split(".")[0] in ("plant", "controller") for n in ps)


@pytest.mark.parametrize("params, message", [
    ({"nope": 1}, "unknown parameter 'nope'"),
    ({"K1": 1}, "ambiguous"),
    ({"plant.q1": 1}, "plant has no parameter q1"),
    ({"plant.m_payload": "heavy"}, "plant.m_payload"),
    ({"plant.m_payload": float("nan")}, "finite"),
    ({"controller.n_hidden": 2.5}, "integer"),
    ({"controller.enable_nn": "maybe"}, "true/false"),
])
def test_bad_parameters(built_fmus, tmp_path, params, message):
    out = tmp_path / "x.ssp"
    with pytest.raises(ConfigurationError, match=re.escape(message)):
        ssp.export_ssp(out, None, fmus=built_fmus, parameters=params)
    assert not out.exists()


def test_unwritable_paths(built_fmus, tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    cases = [
        (tmp_path / "missing" / "x.ssp", "does not exist"),
        (a_file / "x.ssp", "is not a folder"),
        (tmp_path, "must end in .ssp"),
        (tmp_path / "x.zip", "must end in .ssp"),
    ]
    (tmp_path / "dir.ssp").mkdir()
    cases.append((tmp_path / "dir.ssp", "it is a directory"))
    if os.path.isdir("/sys"):
        cases.append((__import__("pathlib").Path("/sys/spacerobot.ssp"), "Permission denied"))
    for out, message in cases:
        with pytest.raises(ssp.ExportError, match=re.escape(message)):
            ssp.export_ssp(out, None, fmus=built_fmus)
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".spacerobot-")]
    assert leftovers == []


def test_read_only_folder(built_fmus, tmp_path):
    """An archive into a folder the user cannot write is refused with the system's reason.
    Root writes anywhere: as root (CI) the export runs in a child process as user nobody
    (tests/as_user.py), into a folder of root's."""
    from as_user import can_read, nobody, python_as, python_for, shared_folder

    prefix = nobody()
    if prefix is not None and python_for(prefix) is None:
        pytest.skip("as root this test runs as user nobody: needs a Python of this version "
                    "that nobody can run (e.g. Debian's python3)")
    if prefix is None:
        if os.geteuid() == 0:
            pytest.skip("as root this test runs as user nobody: needs setpriv (util-linux)")
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            with pytest.raises(ssp.ExportError, match="Permission denied"):
                ssp.export_ssp(ro / "x.ssp", None, fmus=built_fmus)
        finally:
            ro.chmod(0o700)
        return
    root = shared_folder("ssp_read_only_")
    try:
        fmus = {k: Path(shutil.copy(p, root / p.name)) for k, p in built_fmus.items()}
        for p in fmus.values():
            p.chmod(0o644)
        ro = root / "ro"
        ro.mkdir(mode=0o755)                       # root's: nobody may read, not write
        assert can_read(prefix, fmus.values()), "nobody cannot read the FMUs"
        code = ("import sys\nfrom pathlib import Path\nfrom orchestrator.interop import ssp\n"
                "try:\n    ssp.export_ssp(Path(sys.argv[1]), None, fmus={'plant': "
                "Path(sys.argv[2]), 'controller': Path(sys.argv[3])})\n"
                "except ssp.ExportError as exc:\n    print('ExportError:', exc)\n"
                "else:\n    print('exported')\n")
        r = python_as(prefix, code, ro / "x.ssp", fmus["plant"], fmus["controller"], cwd=root)
        assert r.returncode == 0, r.stderr[-3000:]
        assert r.stdout.startswith("ExportError:") and "Permission denied" in r.stdout, r.stdout
        assert list(ro.iterdir()) == []
    finally:
        shutil.rmtree(root)


def test_bad_steps(built_fmus, tmp_path):
    for kw, message in (({"step": 0.0}, "step must be > 0"),
                        ({"stop_time": -1.0}, "stop time must be > 0"),
                        ({"stop_time": 1.0005, "step": 1e-3}, "not a multiple")):
        with pytest.raises(ssp.ExportError, match=message):
            ssp.export_ssp(tmp_path / "x.ssp", None, fmus=built_fmus, **kw)


def test_missing_or_corrupt_fmu(built_fmus, tmp_path):
    junk = tmp_path / "junk.fmu"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ConfigurationError, match="not an FMU"):
        ssp.export_ssp(tmp_path / "x.ssp", None,
                       fmus={"plant": junk, "controller": built_fmus["controller"]})
    with pytest.raises(ConfigurationError, match="file not found"):
        ssp.export_ssp(tmp_path / "x.ssp", tmp_path / "empty_build")


# ---------------------------------------------------------------- CLI
def test_cli_export_and_validate(built_fmus, tmp_path, capsys):
    build_dir = built_fmus["plant"].parent
    out = tmp_path / "cli.ssp"
    rc = cli.main(["export-ssp", "--out", str(out), "--build-dir", str(build_dir),
                   "--stop-time", "2", "--set", "plant.m_payload=2.5", "--tau-f", "off"])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "schema validation (fmpy SSP 1.0 XSDs): OK" in text
    assert _values(_ssv(out, "plant"))["m_payload"] == ("Real", "2.5")
    assert _values(_ssv(out, "controller"))["enable_fast"] == ("Boolean", "false")
    assert cli.main(["validate-ssp", str(out)]) == 0
    assert "0 problem(s)" in capsys.readouterr().out


def test_cli_errors(built_fmus, tmp_path, capsys):
    build_dir = built_fmus["plant"].parent
    rc = cli.main(["export-ssp", "--out", "/nonexistent-dir/x.ssp", "--build-dir",
                   str(build_dir)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("spacerobot export-ssp: error: cannot write the SSP archive to "
                          "/nonexistent-dir/x.ssp: folder /nonexistent-dir does not exist")
    rc = cli.main(["export-ssp", "--out", str(tmp_path / "x.ssp"), "--build-dir",
                   str(build_dir), "--set", "Kv1=fast"])
    assert rc == 2 and "parameter controller.Kv1" in capsys.readouterr().err
    junk = tmp_path / "junk.ssp"
    junk.write_text("hello")
    assert cli.main(["validate-ssp", str(junk)]) == 1
    assert "not a zip archive" in capsys.readouterr().out
    assert cli.main(["validate-ssp", str(tmp_path / "none.ssp")]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["export-ssp", "validate-ssp", "env", "run-ssp"])
def test_cli_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([command, "--help"])
    assert exc.value.code == 0
    assert "usage: spacerobot " + command in capsys.readouterr().out
