"""fmi2Instantiate of the real FMUs, as a stranger's tool calls it (issues 9 and 10).

Every legal form of fmuResourceLocation (file:///abs, file:/abs,
file://localhost/abs, percent-encoded spaces, %25, a literal "%20" in a folder
name, UTF-8) must work, and every bad argument (a malformed, non-file, empty or
NULL URI, a missing folder, a wrong GUID, a NULL instance name) must give NULL
and a logged message, never a crash. Tried two ways, each in a child process so
that a crash shows as its exit code:

* ctypes: a Python process that loads the FMU's binary with ``ctypes.CDLL``
  and calls the FMI functions itself (no fmpy);
* a small C host of our own (``tests/fmi2_c_host.c``, compiled here, plain
  ``dlopen``), run with the environment a C host needs (``spacerobot env``).

Through fmpy, the tests that take ``project_fmus`` check instantiation for FMI 2.0 and 3.0
alike (``fmi``: what differs between the two, tests/fmi_versions.py): another build's GUID
(instantiation token) or a missing resources folder give NULL and the instance after them
still works; a Python without numpy gives NULL and says what to install.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from c_host import compile_c_host, run_c_host
from fmpy import extract, read_model_description
from fmu_host import FMI_ERROR, FmuHost

from orchestrator.interop.hosts import c_host_env

FMI2_OK, FMI2_ERROR = 0, 3
N_STEPS = 20

# folder name -> what it exercises
FOLDERS = {
    "plain": "no escapes",
    "with space": "%20",
    "100% sure": "%25 and %20",
    "a%20b": "a literal %20 after decoding (pythonfmu would read a space)",
    "Ünïcødé €": "UTF-8 escapes",
    "latin1-\udce9": "a byte that is not UTF-8 (%E9; pythonfmu's Python call needs UTF-8)",
}


# pytest-xdist (--dist loadgroup): the C host (module fixture) is compiled once.
pytestmark = pytest.mark.xdist_group("fmu_instantiate")


def _uri_forms(resources: Path) -> dict[str, str]:
    """Legal URIs of one resources folder, by form."""
    encoded = resources.as_uri()                       # file:///... percent-encoded
    path = encoded[len("file://"):]
    return {
        "file:///": encoded,
        "file:/": "file:" + path,
        "file://localhost/": "file://localhost" + path,
        "FILE://LOCALHOST/": "FILE://LOCALHOST" + path,   # scheme and host are case-insensitive
        "trailing slash": encoded + "/",
    }


@pytest.fixture(scope="module")
def fmus(built_fmus, tmp_path_factory):
    """Per FMU: binary path, GUID, the value reference read, and the legal URIs."""
    root = tmp_path_factory.mktemp("uri")
    out = {}
    for key, fmu in built_fmus.items():
        md = read_model_description(str(fmu))
        model = md.coSimulation.modelIdentifier
        uris = {}
        for folder in FOLDERS:
            unzipped = root / key / folder
            extract(str(fmu), unzipdir=str(unzipped))
            for form, uri in _uri_forms(unzipped / "resources").items():
                uris[f"{folder} / {form}"] = uri
        # unescaped space: not a legal URI, but many tools write it; taken as it is
        uris["with space / unescaped"] = "file://" + str(root / key / "with space" / "resources")
        read = "q1" if key == "plant" else "tau1"
        vr = next(v.valueReference for v in md.modelVariables if v.name == read)
        binary = root / key / "plain" / "binaries" / "linux64" / f"{model}.so"
        out[key] = dict(binary=binary, guid=md.guid, vr=vr, uris=uris,
                        plain=uris["plain / file:///"], root=root / key)
    return out


def _bad_uris(fmu) -> dict[str, str | None]:
    plain = fmu["plain"]
    path = plain[len("file://"):]
    return {
        "NULL": None,
        "empty": "",
        "plain path, no scheme": path,
        "http scheme": "http://example.com" + path,
        "other host": "file://otherhost" + path,
        "relative": "file:resources",
        "bad escape": plain + "%2",
        "non-hex escape": plain + "%zz",
        "escaped NUL": plain + "%00x",
        "query": plain + "?x=1",
        "missing folder": plain + "/does-not-exist",
        "not a resources folder": fmu["root"].as_uri(),
    }


# ------------------------------------------------------------------ ctypes host

CTYPES_HOST = textwrap.dedent('''
    import ctypes, json, sys
    binary, guid, vr, n_steps, cases = sys.argv[1], sys.argv[2], int(sys.argv[3]), \\
        int(sys.argv[4]), json.loads(sys.argv[5])
    lib = ctypes.CDLL(binary)
    LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                              ctypes.c_char_p, ctypes.c_char_p)
    CALLOC = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t)
    FREE = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
    class Callbacks(ctypes.Structure):
        _fields_ = [("logger", LOGGER), ("allocateMemory", CALLOC), ("freeMemory", FREE),
                    ("stepFinished", ctypes.c_void_p), ("componentEnvironment", ctypes.c_void_p)]
    libc = ctypes.CDLL(None)
    libc.calloc.restype = ctypes.c_void_p
    libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    messages = []
    def log(env, name, status, category, message):
        messages.append([status, (category or b"").decode(), (message or b"").decode()])
    callbacks = Callbacks(LOGGER(log), CALLOC(lambda n, s: libc.calloc(n, s)),
                          FREE(lambda p: libc.free(p)), None, None)
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                                    ctypes.c_char_p, ctypes.POINTER(Callbacks),
                                    ctypes.c_int, ctypes.c_int]
    for f in ("fmi2SetupExperiment", "fmi2EnterInitializationMode",
              "fmi2ExitInitializationMode", "fmi2DoStep", "fmi2GetReal",
              "fmi2FreeInstance"):
        getattr(lib, f).argtypes = None
    def enc(x):
        return None if x is None else x.encode()
    for case in cases:
        del messages[:]
        c = lib.fmi2Instantiate(enc(case["name"]), 1, enc(case.get("guid", guid)),
                                enc(case["uri"]), ctypes.byref(callbacks), 0, 0)
        result = {"instantiated": bool(c)}
        if c:
            c = ctypes.c_void_p(c)
            st = [lib.fmi2SetupExperiment(c, 0, ctypes.c_double(0), ctypes.c_double(0), 0,
                                          ctypes.c_double(0)),
                  lib.fmi2EnterInitializationMode(c), lib.fmi2ExitInitializationMode(c)]
            for k in range(n_steps):
                st.append(lib.fmi2DoStep(c, ctypes.c_double(k * 1e-3), ctypes.c_double(1e-3), 1))
            value = ctypes.c_double()
            ref = ctypes.c_uint(vr)
            st.append(lib.fmi2GetReal(c, ctypes.byref(ref), ctypes.c_size_t(1),
                                      ctypes.byref(value)))
            lib.fmi2FreeInstance(c)
            result.update(statuses=st, value=value.value)
        result["messages"] = list(messages)
        print(json.dumps(result), flush=True)
''')


def run_ctypes_host(fmu, cases, tmpdir):
    env = dict(os.environ, TMPDIR=str(tmpdir))
    proc = subprocess.run(
        [sys.executable, "-c", CTYPES_HOST, str(fmu["binary"]), fmu["guid"], str(fmu["vr"]),
         str(N_STEPS), json.dumps(cases)], capture_output=True, text=True, env=env,
        timeout=300)
    assert proc.returncode == 0, f"ctypes host exited with {proc.returncode}:\n{proc.stderr}"
    results = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(results) == len(cases)
    return results


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_every_legal_uri_form_works_through_ctypes(fmus, key, tmp_path):
    fmu = fmus[key]
    names = list(fmu["uris"])
    results = run_ctypes_host(fmu, [{"name": "inst", "uri": fmu["uris"][n]} for n in names],
                              tmp_path)
    for name, result in zip(names, results):
        assert result["instantiated"], (name, fmu["uris"][name], result["messages"])
        assert result["statuses"] == [FMI2_OK] * (3 + N_STEPS + 1), (name, result)
        assert [m for m in result["messages"] if m[0] >= FMI2_ERROR] == [], name
    values = {r["value"] for r in results}
    assert len(values) == 1, dict(zip(names, (r["value"] for r in results)))
    # the private symlink folders (literal "%20") are gone after fmi2FreeInstance
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_bad_arguments_give_null_and_a_message_through_ctypes(fmus, key, tmp_path):
    fmu = fmus[key]
    bad = _bad_uris(fmu)
    cases = [{"name": "inst", "uri": uri} for uri in bad.values()]
    cases += [{"name": None, "uri": fmu["plain"]}, {"name": "", "uri": fmu["plain"]},
              {"name": "inst", "uri": fmu["plain"], "guid": "not-the-guid"},
              {"name": "inst", "uri": fmu["plain"], "guid": None}]
    labels = [*bad, "NULL name", "empty name", "wrong GUID", "NULL GUID"]
    expected = {"NULL": "fmuResourceLocation is NULL", "empty": "fmuResourceLocation is empty",
                "plain path, no scheme": "is not a URI", "http scheme": "scheme 'http'",
                "other host": "host 'otherhost'", "relative": "no absolute path",
                "bad escape": "malformed percent escape", "non-hex escape":
                "malformed percent escape", "escaped NUL": "%00", "query": "query or fragment",
                "missing folder": "cannot open the folder", "not a resources folder":
                "is not the resources folder", "NULL name": "instanceName is NULL",
                "empty name": "instanceName is blank", "wrong GUID": "fmuGUID 'not-the-guid'",
                "NULL GUID": "fmuGUID '(NULL)'"}
    results = run_ctypes_host(fmu, cases, tmp_path)
    for label, result in zip(labels, results):
        assert not result["instantiated"], label
        errors = [m for m in result["messages"] if m[0] == FMI2_ERROR]
        assert len(errors) == 1 and expected[label] in errors[0][2], (label, result)
        assert errors[0][1] == "logStatusError"
    wrong_guid = results[labels.index("wrong GUID")]["messages"][0][2]
    assert fmu["guid"] in wrong_guid                     # the message names the right one


# ------------------------------------------------------------------ C host

@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    return compile_c_host(tmp_path_factory.mktemp("c_host"))


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_c_host_instantiates_steps_and_frees_with_every_uri_form(fmus, c_host, key, tmp_path):
    fmu = fmus[key]
    names = list(fmu["uris"])
    env = dict(c_host_env(), TMPDIR=str(tmp_path))
    runs = run_c_host(c_host, fmu["binary"], fmu["guid"], "inst", N_STEPS, fmu["vr"],
                      [fmu["uris"][n] for n in names], env)
    for name, run in zip(names, runs):
        assert run["instantiated"], (name, run["log"])
        assert set(run["status"].values()) == {FMI2_OK}, (name, run)
        assert not [m for m in run["log"] if m[0] >= FMI2_ERROR], (name, run["log"])
    assert len({run["value"] for run in runs}) == 1
    ctypes_value = run_ctypes_host(fmu, [{"name": "i", "uri": fmu["plain"]}], tmp_path)[0]
    assert runs[0]["value"] == ctypes_value["value"]        # same numbers as a Python host
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_c_host_bad_uris_give_null_and_a_message(fmus, c_host, key):
    fmu = fmus[key]
    bad = _bad_uris(fmu)
    runs = run_c_host(c_host, fmu["binary"], fmu["guid"], "inst", 1, fmu["vr"],
                      list(bad.values()), c_host_env())
    for label, run in zip(bad, runs):
        assert not run["instantiated"], label
        assert [m[0] for m in run["log"]] == [FMI2_ERROR], (label, run["log"])
        assert "fmuResourceLocation" in run["log"][0][2], (label, run["log"])
    other_guid = "00000000-0000-0000-0000-000000000000"
    run, = run_c_host(c_host, fmu["binary"], other_guid, "inst", 1, fmu["vr"],
                      [fmu["plain"]], c_host_env())
    assert not run["instantiated"] and "does not match the GUID" in run["log"][0][2]
    run, = run_c_host(c_host, fmu["binary"], fmu["guid"], "(null)", 1, fmu["vr"],
                      [fmu["plain"]], c_host_env())
    assert not run["instantiated"] and "instanceName is NULL" in run["log"][0][2]


def _python_home_without_site_packages(root: Path) -> Path:
    """A PYTHONHOME with this Python's standard library but no site-packages."""
    import sysconfig

    stdlib = Path(sysconfig.get_paths()["stdlib"])
    home = root / "home"
    lib = home / "lib" / stdlib.name
    lib.mkdir(parents=True)
    for entry in stdlib.iterdir():
        if entry.name != "site-packages":
            (lib / entry.name).symlink_to(entry)
    return home


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_missing_numpy_says_what_to_install(fmus, c_host, key, tmp_path):
    """A C host whose Python has no numpy: NULL and an fmi2Error message naming it."""
    fmu = fmus[key]
    env = dict(c_host_env(), PYTHONHOME=str(_python_home_without_site_packages(tmp_path)))
    env.pop("PYTHONPATH")
    base_python = Path(sys.base_prefix) / "bin" / "python3"
    check = subprocess.run([str(base_python), "-c", "import numpy"],
                           env=dict(env, LD_PRELOAD=""), capture_output=True, text=True)
    assert check.returncode != 0 and "numpy" in check.stderr      # numpy really is missing
    run, = run_c_host(c_host, fmu["binary"], fmu["guid"], "inst", 1, fmu["vr"],
                      [fmu["plain"]], env)
    assert not run["instantiated"]
    errors = [m for m in run["log"] if m[0] == FMI2_ERROR]
    assert len(errors) == 1, run["log"]
    text = errors[0][2]
    assert "cannot import numpy" in text and "requirements.txt" in text
    assert "pip install" in text and "pythonfmu deploy" in text


# ------------------------------------------------------------------ fmpy, FMI 2.0 and 3.0

def test_instantiation_checks_token_and_resource_path(project_fmus, fmi, tmp_path):
    """The GUID / instantiation token of another build and a resources folder that does not
    exist give NULL (fmpy: "Failed to instantiate"), the latter with a message naming the
    argument (fmuResourceLocation / resourcePath) and the folder it cannot open; a good
    instance made before them still instantiates and initialises after them."""
    plant = project_fmus["plant"]
    with pytest.raises(Exception, match="Failed to instantiate"):
        FmuHost(plant, tmp_path / "a", guid="not-this-build")
    host = FmuHost(plant, tmp_path / "b", instantiate=False)
    host.fmu.unzipDirectory = str(tmp_path / "nowhere")
    with pytest.raises(Exception, match="Failed to instantiate"):
        host.instantiate()
    assert any(fmi.resource_argument in m and "cannot open the folder" in m
               for m in host.errors()), host.messages
    host2 = FmuHost(plant, tmp_path / "c", instantiate=False)
    with pytest.raises(Exception, match="Failed to instantiate"):
        FmuHost(plant, tmp_path / "a2", guid="x")
    host2.instantiate()                                     # a good one still works after
    host2.init()
    host2.close()


# The FMU of argv[1] through fmpy's FMU2Slave or FMU3Slave (by its modelDescription), in a
# process whose numpy import fails: prints NULL or INSTANTIATED, then "status message" lines.
_NO_NUMPY = """
import sys
from fmpy import calloc, extract, free, read_model_description
path = sys.argv[1]
md = read_model_description(path)
log = []
if md.fmiVersion.startswith("3."):
    from fmpy.fmi3 import FMU3Slave as Slave
    kwargs = dict(logMessage=lambda env, status, category, message: log.append((status, message)))
else:
    from fmpy.fmi2 import FMU2Slave as Slave
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(
        lambda env, name, status, category, message: log.append((status, message)))
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    kwargs = dict(callbacks=callbacks)
fmu = Slave(guid=md.guid, unzipDirectory=extract(path), instanceName="n",
            modelIdentifier=md.coSimulation.modelIdentifier)
sys.modules["numpy"] = None          # fmpy has loaded its numpy; the FMU's import fails
try:
    fmu.instantiate(**kwargs)
    print("INSTANTIATED")
except Exception:
    print("NULL")
for status, message in log:
    print(status, message.decode())
"""


@pytest.mark.parametrize("key", ["plant", "controller"])
def test_missing_numpy_fails_instantiation_and_says_what_to_install(project_fmus, fmi, key):
    """A Python host that cannot import numpy: NULL and one error message naming numpy, the
    requirements file, pip and the tool's deploy command (pythonfmu / pythonfmu3)."""
    p = subprocess.run([sys.executable, "-c", _NO_NUMPY, str(project_fmus[key])],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert lines[0] == "NULL"
    errors = [line for line in lines[1:] if line.startswith(f"{FMI_ERROR} ")]
    assert len(errors) == 1, lines
    assert "cannot import numpy" in errors[0] and "/resources/requirements.txt" in errors[0]
    assert "//" not in errors[0]                      # the resources folder named as it is
    assert "pip install" in errors[0] and f"{fmi.tool} deploy" in errors[0]
