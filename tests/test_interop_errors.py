"""Corrupt or non-FMU files given to our master, and the CLI's message for them."""
from __future__ import annotations

import shutil
import zipfile

import pytest

from orchestrator.cli import main as cli
from orchestrator.cosim.master import Slave
from orchestrator.errors import ConfigurationError


def _corrupt_files(tmp_path, good):
    text = tmp_path / "text.fmu"
    text.write_text("this is not an FMU\n")
    truncated = tmp_path / "truncated.fmu"
    data = good.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    no_md = tmp_path / "no_md.fmu"
    with zipfile.ZipFile(no_md, "w") as z:
        z.writestr("resources/readme.txt", "no modelDescription.xml here")
    bad_xml = tmp_path / "bad_xml.fmu"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(bad_xml, "w") as zout:
        for item in zin.namelist():
            payload = zin.read(item)
            if item == "modelDescription.xml":
                payload = payload[: len(payload) // 3]           # cut mid-element
            zout.writestr(item, payload)
    return {
        "text": (text, "is not an FMU (not a zip archive)"),
        "truncated": (truncated, "is not an FMU (not a zip archive)"),
        "no_md": (no_md, "cannot read modelDescription.xml"),
        "bad_xml": (bad_xml, "cannot read modelDescription.xml"),
        "missing": (tmp_path / "missing.fmu", "file not found"),
        "folder": (tmp_path, "file not found"),
    }


@pytest.mark.parametrize("kind", ["text", "truncated", "no_md", "bad_xml", "missing", "folder"])
def test_slave_rejects_bad_files(kind, built_fmus, tmp_path):
    path, message = _corrupt_files(tmp_path, built_fmus["plant"])[kind]
    with pytest.raises(ConfigurationError, match="FMU 'plant': .*" + message.replace("(", r"\(")
                       .replace(")", r"\)")):
        Slave("plant", path)


@pytest.mark.parametrize("kind", ["text", "no_md", "bad_xml"])
def test_simulate_cli_message(kind, built_fmus, tmp_path, capsys):
    build = tmp_path / "build"
    build.mkdir()
    shutil.copy(built_fmus["controller"], build / "FlexJointController.fmu")
    path, message = _corrupt_files(tmp_path, built_fmus["plant"])[kind]
    shutil.copy(path, build / "SpaceRobotPlant.fmu")      # newer than the sources: no rebuild
    rc = cli.main(["simulate", "--stop-time", "0.01", "--build-dir", str(build), "--out",
                   str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("spacerobot simulate: error: FMU 'plant': ")
    assert message in err and "SpaceRobotPlant.fmu" in err
    assert "Traceback" not in err
