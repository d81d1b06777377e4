"""The closed loop in other FMI tools: OSP libcosim (libcosimpy), ecos (ecospy and the
``ecos`` C++ command-line tool) and fmpy's SSP runner -- through their APIs and from
the exported SSP -- against our master with the same algorithm (Jacobi) and step.

Measured agreement (3 s, h = 1 ms; plant states, qd, w_norm and, for libcosim, tau):
libcosim ~2e-14 (tau ~3e-13), ecos ~5e-14, ecos CLI ~5e-7 (its CSV has 6 decimals),
fmpy's SSP runner vs. a Jacobi loop without initial exchange ~6e-13. Asserted: 1e-9
(1e-5 for the CLI's CSV).
"""
from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main as cli
from orchestrator.cosim.master import Master
from orchestrator.errors import ConfigurationError
from orchestrator.interop import hosts, ssp

T = 3.0          # s; tracking is checked over [2 s, T]
H = 1e-3
TOL = 1e-9
NOT_TAU = [r for r in hosts.RECORD if ".tau" not in r]


# pytest-xdist (--dist loadgroup): the SSP archive and the Jacobi reference run (module
# fixtures) are made once.
pytestmark = pytest.mark.xdist_group("interop_hosts")


def _need(module):
    """The tool's Python package; pip install -e '.[test]' installs it, so a missing
    one fails the test (as does a broken installation, e.g. ecospy without libtbb12)."""
    if importlib.util.find_spec(module) is None:
        pytest.fail(f"{module} is not installed (pip install -e '.[test]')", pytrace=False)


@pytest.fixture(scope="module")
def archive(built_fmus, tmp_path_factory):
    return ssp.export_ssp(tmp_path_factory.mktemp("ssp") / "loop.ssp", None, stop_time=T,
                          step=H, fmus=built_fmus)


@pytest.fixture(scope="module")
def jacobi(built_fmus):
    res = Master(hosts.loop_slaves(built_fmus), algorithm="jacobi", base_step=H).run(
        T, output_interval=H, record=list(hosts.RECORD))
    assert res.complete, res.error
    return res


def _diff(res, ref, names, first):
    """max |res - ref| over ``names``; res row 0 is ref row ``first``."""
    n = len(res.time)
    assert np.allclose(res.time, ref.time[first:first + n], rtol=0, atol=1e-9)
    return max(float(np.max(np.abs(res.data[k] - ref.data[k][first:first + n]))) for k in names)


def _tracking(res, t_from=2.0):
    w = res.time >= t_from - 1e-12
    return [float(np.sqrt(np.mean((res.data[f"controller.qd{i}"] - res.data[f"plant.q{i}"])[w]
                                  ** 2))) for i in (1, 2)]


def test_master_jacobi_tracks(jacobi):
    assert max(_tracking(jacobi)) < 0.01


def test_reference_loop_equals_master_jacobi_bitwise(built_fmus, jacobi):
    """A plain Jacobi loop with the initial exchange reproduces our master exactly: the
    semantics the hosts below are compared with."""
    ref = hosts.run_reference_jacobi(built_fmus, stop_time=T, step=H, initial_exchange=True)
    assert ref.complete, ref.error
    for k in hosts.RECORD:
        assert np.array_equal(ref.data[k], jacobi.data[k]), k


# ---------------------------------------------------------------- libcosim
@pytest.mark.parametrize("source", ["ssp", "api"])
def test_libcosim_equals_master_jacobi(source, archive, built_fmus, jacobi):
    _need("libcosimpy")
    if source == "ssp":
        res = hosts.run_libcosim(ssp=archive, stop_time=T, step=None)   # step from the SSD
    else:
        res = hosts.run_libcosim(fmus=built_fmus, stop_time=T, step=H)
    assert res.complete, res.error
    assert len(res.time) == round(T / H)            # t_1 .. t_N
    # libcosim's nanosecond clock gives doStep h_n = t_{n+1} - t_n, an ulp off h
    assert _diff(res, jacobi, hosts.RECORD, first=1) < TOL   # tau included: same Jacobi
    assert max(_tracking(res)) < 0.01


# ---------------------------------------------------------------- ecos
@pytest.mark.parametrize("source", ["ssp", "api"])
def test_ecos_equals_master_jacobi(source, archive, built_fmus, jacobi):
    _need("ecospy")
    if source == "ssp":
        res = hosts.run_ecos(ssp=archive, stop_time=T, step=H, parameter_set="paper")
    else:
        res = hosts.run_ecos(fmus=built_fmus, stop_time=T, step=H)
    assert res.complete, res.error
    assert len(res.time) == round(T / H) + 1        # t_0 .. t_N
    assert _diff(res, jacobi, NOT_TAU, first=0) < TOL
    # ecos re-reads the controller after setting the new inputs, so the tau it reports is
    # tau(u_n), not the tau(u_{n-1}) the plant integrates with (and our master records)
    assert _diff(res, jacobi, ["controller.tau1", "controller.tau2"], first=0) > 1e-3
    assert max(_tracking(res)) < 0.01


# ---------------------------------------------------------------- fmpy SSP runner
def test_fmpy_ssp_runner(archive, built_fmus, jacobi):
    res = hosts.run_fmpy_ssp(archive, stop_time=T, step=H)
    assert len(res.time) == round(T / H)
    assert max(_tracking(res)) < 0.01
    # fmpy starts every connector at 0.0: exactly a Jacobi loop without initial exchange
    zero = hosts.run_reference_jacobi(built_fmus, stop_time=T, step=H, initial_exchange=False)
    assert _diff(res, zero, hosts.RECORD, first=1) < TOL
    # ... which is the whole difference to our Jacobi master (a start transient)
    assert _diff(res, jacobi, ["plant.dtheta1"], first=1) > 1e-2


# ---------------------------------------------------------------- parameter sets
def test_parameter_sets_reach_every_tool(built_fmus, tmp_path):
    """A non-default parameter set (payload, tau_f off, another seed) is applied by each
    tool: every one matches our master run with the same parameters. 0.5 s is enough:
    each of the three parameters alone moves the loop by more than 0.3 (rad, rad/s) from
    the default run by then (2.0, 17 and 0.32; 8.1 together), 3e8 times the tolerance."""
    _need("libcosimpy")
    _need("ecospy")
    params = {"plant.m_payload": 5.0, "controller.enable_fast": "off", "controller.seed": 3}
    t_end = 0.5
    archive = ssp.export_ssp(tmp_path / "p.ssp", None, stop_time=t_end, fmus=built_fmus,
                             parameters=params)
    ref = Master(hosts.loop_slaves(built_fmus, params), algorithm="jacobi").run(
        t_end, output_interval=H, record=list(hosts.RECORD))
    default = Master(hosts.loop_slaves(built_fmus), algorithm="jacobi").run(
        t_end, output_interval=H, record=list(hosts.RECORD))
    assert _diff(default, ref, NOT_TAU, first=0) > 1e-2        # the parameters matter
    assert _diff(hosts.run_libcosim(ssp=archive, stop_time=t_end, step=H), ref, NOT_TAU, 1) < TOL
    assert _diff(hosts.run_libcosim(fmus=built_fmus, stop_time=t_end, step=H,
                                    parameters=params), ref, NOT_TAU, 1) < TOL
    assert _diff(hosts.run_ecos(ssp=archive, stop_time=t_end), ref, NOT_TAU, 0) < TOL
    assert _diff(hosts.run_ecos(fmus=built_fmus, stop_time=t_end, parameters=params), ref,
                 NOT_TAU, 0) < TOL
    # ecos applies a parameter set only when it is named
    assert _diff(hosts.run_ecos(ssp=archive, stop_time=t_end, parameter_set=None), default,
                 NOT_TAU, 0) < TOL
    zero = hosts.run_reference_jacobi(built_fmus, stop_time=t_end, initial_exchange=False,
                                      parameters=params)
    assert _diff(hosts.run_fmpy_ssp(archive, stop_time=t_end), zero, hosts.RECORD, 1) < TOL


# ---------------------------------------------------------------- C host
def test_env_lines():
    env = hosts.c_host_env()
    assert set(env) == {"LD_PRELOAD", "PYTHONHOME", "PYTHONPATH"}
    assert Path(env["LD_PRELOAD"]).is_file() and "libpython" in env["LD_PRELOAD"]
    assert (Path(env["PYTHONHOME"]) / "lib" /
            f"python{sys.version_info.major}.{sys.version_info.minor}").is_dir()
    assert any((Path(p) / "numpy" / "__init__.py").is_file()
               for p in env["PYTHONPATH"].split(os.pathsep))
    lines = hosts.env_lines(env)
    assert [ln.split("=")[0] for ln in lines] == ["export LD_PRELOAD", "export PYTHONHOME",
                                                  "export PYTHONPATH"]


def test_env_command_output_works_in_a_shell(capsys):
    assert cli.main(["env"]) == 0
    out = capsys.readouterr().out
    script = out + '\nprintf "%s\\n%s\\n%s\\n" "$LD_PRELOAD" "$PYTHONHOME" "$PYTHONPATH"\n'
    got = subprocess.run(["bash", "-c", script], capture_output=True, text=True, check=True)
    env = hosts.c_host_env()
    assert got.stdout.splitlines() == [env["LD_PRELOAD"], env["PYTHONHOME"], env["PYTHONPATH"]]


@pytest.mark.parametrize("pinned", [False, True], ids=["no variables", "spacerobot env"])
def test_ecos_cli_c_host(archive, jacobi, tmp_path, pinned):
    """The ``ecos`` C++ binary from the ecospy wheel (copied and made executable in a
    temporary folder) runs the SSP with no variables set (``env -i PATH=/usr/bin:/bin``:
    the FMUs bring up their own Python), or with the overrides of ``spacerobot env``."""
    _need("ecospy")
    site = Path(importlib.util.find_spec("ecospy").origin).parent / "binaries" / "ecos"
    mode = site.stat().st_mode
    res = hosts.run_ecos_cli(archive, stop_time=T, step=H, workdir=tmp_path,
                             base_env={"PATH": "/usr/bin:/bin"},
                             env=hosts.c_host_env() if pinned else None)
    assert res.complete, res.error
    assert len(res.time) == round(T / H) + 1
    assert _diff(res, jacobi, NOT_TAU, first=0) < 1e-5         # CSV: 6 decimals
    assert max(_tracking(res)) < 0.01
    assert site.stat().st_mode == mode                          # site-packages untouched
    assert (tmp_path / "bin" / "ecos").stat().st_mode & 0o100


def test_ecos_cli_in_an_unusable_environment_fails_clearly(built_fmus, tmp_path):
    """No usable Python anywhere (FMUs whose build Python does not exist, a broken
    $SPACEROBOT_PYTHON, no python3 on PATH: only the unzip that ecos runs): a HostError
    with the FMU's list of what it tried, not ecos' silent all-zero CSV."""
    _need("ecospy")
    from c_host import fmu_without_build_python
    fmus = {k: fmu_without_build_python(f, tmp_path / f.name) for k, f in built_fmus.items()}
    unusable = ssp.export_ssp(tmp_path / "unusable.ssp", None, stop_time=0.01, step=H,
                              fmus=fmus)
    tools = tmp_path / "tools"
    tools.mkdir()
    (tools / "unzip").symlink_to(shutil.which("unzip"))
    with pytest.raises(hosts.HostError, match="(?s)an FMU failed in ecos.*fmi2Error this "
                                              "process has no Python.*SPACEROBOT_PYTHON "
                                              "/nonexistent/python3: refused.*python3 on "
                                              "PATH: none"):
        hosts.run_ecos_cli(unusable, stop_time=0.01, step=H, workdir=tmp_path / "work",
                           base_env={"PATH": str(tools),
                                     "SPACEROBOT_PYTHON": "/nonexistent/python3"})


# ---------------------------------------------------------------- CLI and bad input
def test_run_ssp_command(archive, tmp_path, capsys):
    _need("libcosimpy")
    rc = cli.main(["run-ssp", str(archive), "--tool", "libcosim", "--stop-time", "0.5",
                   "--out", str(tmp_path), "--name", "lc"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert (tmp_path / "lc.csv").is_file() and "libcosim: 500 samples" in out


def test_hosts_reject_bad_archives(tmp_path, capsys):
    junk = tmp_path / "junk.ssp"
    junk.write_bytes(b"PK\x03\x04 this is no zip")
    for fn in (lambda: hosts.run_fmpy_ssp(junk), lambda: hosts.run_ecos(ssp=junk),
               lambda: hosts.run_libcosim(ssp=junk, step=H)):
        with pytest.raises(ConfigurationError, match="not an SSP archive"):
            fn()
    with pytest.raises(ConfigurationError, match="not found"):
        hosts.run_fmpy_ssp(tmp_path / "missing.ssp")
    assert cli.main(["run-ssp", str(junk), "--tool", "fmpy"]) == 2
    assert "spacerobot run-ssp: error:" in capsys.readouterr().err

