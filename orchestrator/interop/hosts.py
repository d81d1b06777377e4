"""The closed loop in other FMI hosts: OSP libcosim, ecos, fmpy's SSP runner, C hosts,
fmu-manipulation-toolbox (``fmutool -check``, ``fmucontainer``).

FMI 3.0 (docs/design.md, section 12): ecos and fmu-manipulation-toolbox take the FMI 3.0
co-simulation FMUs; libcosimpy 0.0.6 imports FMI 1.0/2.0 only and crashes on an FMI 3.0
FMU, so :func:`run_libcosim` refuses one before loading it; the SSP archives stay FMI 2.0
(:data:`orchestrator.interop.ssp.SSP_FMI_VERSIONS`).

Every runner returns an :class:`orchestrator.cosim.result.Result` with the master's
column names ('plant.q1', 'controller.tau1', ...), so :mod:`orchestrator.analysis.metrics`
and :mod:`orchestrator.output.results` work on it unchanged.

Semantics of the hosts, compared with ``Master(algorithm="jacobi")``
(measured in ``tests/test_interop_hosts.py``; sources: libcosim
``fixed_step_algorithm.cpp``, ecos ``simulation.cpp``/``fixed_step_algorithm.cpp``,
fmpy ``ssp/simulation.py``):

* libcosim (fixed-step algorithm): initialisation sets start values and
  parameters in the instantiated state, then runs N = number of simulators
  "iterations" in initialisation mode (set inputs, get outputs, transfer), exits
  initialisation mode and transfers once more: the inputs at t0 are consistent,
  exactly like our master's initial exchange. Each step: set inputs, doStep all
  (in parallel worker threads), get outputs, transfer. So every connection has a
  one-step delay -- our Jacobi. Time is integer nanoseconds; doStep gets
  ``t_n = n*h_ns/1e9`` and ``h_n = t_{n+1} - t_n`` as doubles, which differ from
  ``n*h`` / ``h`` by an ulp: results agree with ours to ~1e-13, not bitwise.
* ecos: the same consistent initial exchange (N iterations in initialisation
  mode, then exit, transfer, set, get), and per step: for each instance set
  inputs, doStep, get outputs; then transfer, then set inputs and get outputs
  once more. The plant therefore sees exactly our Jacobi inputs. Time is
  accumulated (``t += h``) where our master passes ``t_n = n*h``; the controller
  sets its clock to ``t + h`` after each doStep, so the desired trajectory is
  evaluated an ulp apart and states agree to ~1e-14, not bitwise. What ecos *reports* for the
  controller's feedthrough outputs (tau, e, s) is the value re-read after the new
  inputs were set, i.e. tau(u_n) at t_n, while our Jacobi master records (and the
  plant uses) tau(u_{n-1}) -- compare states, qd and w_norm, not tau.
* fmpy's SSP runner: Jacobi too, but every connector starts at 0.0 (no initial
  exchange: the first step runs the controller with q = dq = dtheta = 0 and the
  plant with tau = 0); time is accumulated and the loop runs ``while time <
  stop_time``, so a stop time that is a multiple of the step can give one step
  more than expected; the row labelled t_n holds the values *after* the step,
  i.e. at t_{n+1}; parameter sets from the SSD are not applied (only one passed
  by the caller, names 'component.variable'), and Boolean parameters are set as
  ``value != 0.0`` -- the string "false" becomes true. :func:`run_fmpy_ssp`
  works around all but the missing initial exchange, which is a difference in
  the result (see :func:`run_reference_jacobi`).
"""
from __future__ import annotations

import math
import os
import shlex
import shutil
import signal
import stat
import subprocess
import sys
import sysconfig
import tempfile
import time as _time
import zipfile
from pathlib import Path

import numpy as np

from orchestrator import values
from orchestrator.cosim.master import (
    INTERRUPT,
    Master,
    Result,
    Slave,
    check_record_size,
    default_connections,
    judge,
)
from orchestrator.cosim.system import CONTROLLER, DEFAULT_BOUNDS, PLANT, route_parameters, variable_catalogue
from orchestrator.errors import ConfigurationError
from orchestrator.interop import TOOLS

RECORD = ("plant.q1", "plant.q2", "plant.dq1", "plant.dq2", "plant.theta1", "plant.theta2",
          "plant.dtheta1", "plant.dtheta2", "plant.q0", "controller.tau1", "controller.tau2",
          "controller.qd1", "controller.qd2", "controller.w_norm")


# what `spacerobot run-ssp` records: RECORD plus the signals the divergence check needs
JUDGED = tuple(RECORD) + tuple(b for b in DEFAULT_BOUNDS if b not in RECORD)


class HostError(RuntimeError):
    """A host tool failed or is not usable here (missing package, library, binary)."""


# ====================================================================== helpers
def _steps(stop_time: float, step: float) -> int:
    values.finite_time(step, "step")
    values.finite_time(stop_time, "stop time")
    n = stop_time / step
    N = int(round(n))
    if N < 1 or abs(N - n) > 1e-9 * max(1.0, n):
        raise ConfigurationError(f"stop time {stop_time} s is not a positive multiple of the "
                                 f"step {step} s")
    check_record_size(N + 1, len(JUDGED), hint="a host records every step: a shorter stop "
                                               "time or a larger step")
    return N


def _result(times, rows, record, tool, meta=None, error=None) -> Result:
    a = np.array(rows, dtype=float).reshape(len(rows), len(record))
    return Result(time=np.asarray(times, dtype=float), data={r: a[:, j].copy()
                                                             for j, r in enumerate(record)},
                  units={}, complete=error is None, error=error,
                  meta=dict(tool=tool, **(meta or {})))


def _check_file(path, what="SSP archive"):
    p = Path(path)
    if not p.is_file():
        raise ConfigurationError(f"{what} not found: {p}")
    if not zipfile.is_zipfile(p):
        raise ConfigurationError(f"{p} is not an {what} (not a zip archive)")
    from orchestrator.checks import check_archive

    return check_archive(p, what)       # sizes, members, names: before any tool extracts


def _split(name: str) -> tuple[str, str]:
    fmu, _, var = name.partition(".")
    if not var:
        raise ConfigurationError(f"record names are 'fmu.variable', got {name!r}")
    return fmu, var


def loop_slaves(fmus: dict, parameters: dict | None = None, suffix: str = "") -> list[Slave]:
    """Plant and controller Slaves named 'plant'+suffix, 'controller'+suffix, with
    parameters {'plant.NAME' | 'controller.NAME' | NAME: value}, routed and typed as
    for every other run (:func:`orchestrator.cosim.system.route_parameters`)."""
    slaves = [Slave(PLANT + suffix, fmus[PLANT]), Slave(CONTROLLER + suffix, fmus[CONTROLLER])]
    catalogue = dict(zip((PLANT, CONTROLLER), variable_catalogue(slaves).values()))
    routed = route_parameters(parameters or {}, catalogue)
    for role, s in zip((PLANT, CONTROLLER), slaves):
        s.parameters.update(routed[role])
    return slaves


def loop_connections(slaves: list[Slave]):
    return default_connections(slaves)


def ssd_base_step(ssp) -> float:
    """The osp:FixedStepAlgorithm baseStepSize of an SSP archive's SystemStructure.ssd."""
    from lxml import etree

    from orchestrator.interop.ssp import NS, OSP_ANNOTATION

    with zipfile.ZipFile(_check_file(ssp)) as z:
        root = etree.fromstring(z.read("SystemStructure.ssd"))
    for a in root.iterfind("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == OSP_ANNOTATION:
            e = a.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
            if e is not None and e.get("baseStepSize"):
                return float(e.get("baseStepSize"))
    raise ConfigurationError(f"{ssp}: no osp:FixedStepAlgorithm baseStepSize; give the step")


# ====================================================================== libcosim
def _libcosim():
    try:
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy.CosimSlave import CosimLocalSlave
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise HostError(f"libcosimpy is not installed ({exc}); pip install libcosimpy") from None
    log_output_level(CosimLogLevel.WARNING)   # libcosim logs every FMI call at debug level
    return CosimExecution, CosimObserver, CosimLocalSlave


def run_libcosim(ssp=None, fmus: dict | None = None, stop_time: float = 3.0,
                 step: float = 1e-3, parameters: dict | None = None,
                 record=RECORD, instances: list[tuple] | None = None, sink=None) -> Result:
    """Run in OSP libcosim: from an SSP archive (``ssp``; parameters from its bound
    parameter sets; ``step=None`` takes the SSD's osp:FixedStepAlgorithm) or built
    through the API from FMU files (``fmus``; connections by equal name).

    ``instances`` (API only): [(suffix, parameters), ...] runs several closed loops in
    one execution, instance names 'plant'+suffix / 'controller'+suffix.
    Rows are t_1 .. t_N (libcosim initialises in the first step, so there is no t0
    sample): values read with a last-value observer after each step. ``sink(t, row)`` is
    called with each row as it is read. SIGINT (inside :data:`INTERRUPT`) stops between
    steps: the result is marked 'interrupted'.
    """
    _refuse_in_libcosim(ssp, fmus)
    CosimExecution, CosimObserver, CosimLocalSlave = _libcosim()
    keep = []                                   # CosimLocalSlave objects must outlive ex
    all_slaves = []
    if ssp is not None:
        p = _check_file(ssp)
        if p.suffix != ".ssp":
            raise ConfigurationError(f"{p}: libcosim reads an SSP archive only if its name "
                                     f"ends in .ssp")
        try:
            if step is None:
                step = ssd_base_step(p)
                ex = CosimExecution.from_ssp_file(str(p))
            else:
                ex = CosimExecution.from_ssp_file(str(p), step_size=int(round(step * 1e9)))
        except AssertionError:                  # libcosimpy asserts a non-null execution
            from libcosimpy._internal import get_last_error_message

            raise HostError(f"libcosim cannot load {p}: {get_last_error_message()}") from None
        N = _steps(stop_time, step)
    else:
        if fmus is None or step is None:
            raise ConfigurationError("run_libcosim: give an SSP archive, or FMU files and a step")
        N = _steps(stop_time, step)
        ex = CosimExecution.from_step_size(step_size=int(round(step * 1e9)))
        for suffix, params in instances or [("", parameters or {})]:
            slaves = loop_slaves(fmus, params, suffix)
            for s in slaves:
                local = CosimLocalSlave(fmu_path=str(Path(s.path).resolve()), instance_name=s.name)
                keep.append(local)
                if ex.add_local_slave(local_slave=local) < 0:
                    raise HostError(f"libcosim: cannot add {s.name} ({s.path})")
            all_slaves.append(slaves)
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    refs = {n: {v.name.decode(): (v.reference, v.type) for v in ex.slave_variables(i)}
            for n, i in idx.items()}
    if ssp is None:
        for slaves in all_slaves:
            for c in loop_connections(slaves):
                if ex.connect_real_variables(idx[c.src], refs[c.src][c.src_var][0], idx[c.dst],
                                             refs[c.dst][c.dst_var][0]) < 0:
                    raise HostError(f"libcosim: cannot connect {c}")
            for s in slaves:
                for var, value in s.parameters.items():
                    _libcosim_initial(ex, idx[s.name], s, var, value, refs[s.name])
    obs = CosimObserver.create_last_value()
    ex.add_observer(observer=obs)
    cols = []
    for r in record:
        fmu, var = _split(r)
        if fmu not in idx or var not in refs[fmu]:
            raise ConfigurationError(f"libcosim: cannot record {r}: no such variable")
        cols.append((idx[fmu], refs[fmu][var][0]))
    by_slave = {}
    for j, (si, vr) in enumerate(cols):
        by_slave.setdefault(si, []).append((j, vr))
    rows, times, error, stop_reason = [], [], None, None
    t_wall = _time.perf_counter()
    for n in range(1, N + 1):
        if INTERRUPT.requested:
            error, stop_reason = f"interrupted at t = {(n - 1) * step:.6g} s: {INTERRUPT.name}", \
                "interrupted"
            break
        if not ex.step():
            from libcosimpy._internal import get_last_error_message

            error = f"libcosim: step {n} (t = {(n - 1) * step:.6g} s) failed: " \
                    f"{get_last_error_message()}"
            break
        row = [0.0] * len(cols)
        for si, items in by_slave.items():
            vals = obs.last_real_values(slave_index=si, variable_references=[vr for _, vr in items])
            for (j, _), v in zip(items, vals):
                row[j] = v
        rows.append(row)
        times.append(n * step)
        if sink is not None:
            sink(n * step, row)
    wall = _time.perf_counter() - t_wall
    del ex, obs                                 # the execution first, then its slaves
    del keep
    res = _result(times, rows, list(record), "libcosim",
                  dict(source="ssp" if ssp is not None else "api", step=step), error)
    res.wall_time = wall
    res.stop_reason = stop_reason
    return res


def run_libcosim_isolated(ssp, stop_time: float = 3.0, step: float = 1e-3,
                          record=RECORD, timeout: float | None = None,
                          progress=None) -> Result:
    """:func:`run_libcosim` from an SSP archive in a child Python process.

    libcosim aborts its process (SIGABRT, exit 134) on some FMU failures, e.g. an FMU
    that fails in initialisation; in a child that cannot take this process with it. The
    child streams each row to a file as it is read, so whatever was computed before an
    abort is kept; the result is then incomplete and says how the child ended. A SIGINT
    here is passed on to the child, which stops between steps. ``progress(t)`` is called
    with the time of the last row in that file while the child runs."""
    import json

    p = _check_file(ssp).resolve()
    N = _steps(stop_time, step)
    work = Path(tempfile.mkdtemp(prefix="spacerobot_libcosim_"))
    rows_path, meta_path = work / "rows.f64", work / "meta.json"
    spec = dict(ssp=str(p), stop_time=stop_time, step=step, record=list(record),
                rows=str(rows_path), meta=str(meta_path))
    cmd = [sys.executable, "-m", "orchestrator.interop.hosts", "--libcosim-child", json.dumps(spec)]
    width = len(record) + 1

    def poll():
        rows = rows_path.stat().st_size // (8 * width) if rows_path.is_file() else 0
        if rows:
            progress(rows * step)       # rows t_1 .. t_rows

    t_wall = _time.perf_counter()
    try:
        done, _ = _run_interruptibly(cmd, None, None, timeout, raise_on_timeout=False,
                                     poll=None if progress is None else poll)
        rc, err = done.returncode, done.stderr
        flat = np.fromfile(rows_path, dtype=np.float64) if rows_path.is_file() else np.zeros(0)
        flat = flat[: flat.size // width * width].reshape(-1, width)
        res = _result(flat[:, 0], flat[:, 1:], list(record), "libcosim",
                      dict(source="ssp", step=step, isolated=True))
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else None
        if meta is not None and rc == 0:
            res.complete = meta["error"] is None
            res.error, res.stop_reason = meta["error"], meta.get("stop_reason")
        else:
            how = (f"killed by signal {signal.Signals(-rc).name}" if rc < 0 else
                   f"exit {rc}" + (" (SIGABRT: libcosim aborted)" if rc == 134 else ""))
            tail = " | ".join(ln.strip() for ln in (err or "").strip().splitlines()[-3:])
            res.complete = False
            res.error = (f"libcosim's process ended ({how}) after {len(res.time)} of {N} "
                         f"steps" + (f": {tail}" if tail else ""))
            if INTERRUPT.requested:
                res.stop_reason = "interrupted"
        res.wall_time = _time.perf_counter() - t_wall
        return res
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _libcosim_child(spec_json: str) -> int:
    """Entry of the child process of :func:`run_libcosim_isolated`."""
    import json

    spec = json.loads(spec_json)
    f = open(spec["rows"], "wb")

    def sink(t, row):
        np.asarray([t] + list(row), dtype=np.float64).tofile(f)
        f.flush()

    with INTERRUPT:
        try:
            res = run_libcosim(ssp=spec["ssp"], stop_time=spec["stop_time"], step=spec["step"],
                               record=spec["record"], sink=sink)
            meta = dict(error=res.error, stop_reason=res.stop_reason)
        except (HostError, ConfigurationError) as exc:
            meta = dict(error=f"libcosim: {exc}", stop_reason=None)
        finally:
            f.close()
    Path(spec["meta"]).write_text(json.dumps(meta))
    return 0


# what libcosimpy 0.0.6 imports; add_local_slave of an FMI 3.0 FMU crashes the process
LIBCOSIM_FMI_VERSIONS = ("1.0", "2.0")


def _refuse_in_libcosim(ssp, fmus):
    """ConfigurationError, before libcosim sees them, for FMUs of an FMI version libcosim
    cannot import (an FMI 3.0 FMU would take this process down with SIGSEGV)."""
    from orchestrator.interop.ssp import component_fmi_versions

    if ssp is not None:
        versions = component_fmi_versions(_check_file(ssp))
    else:
        versions = {role: Slave(role, path).api.version for role, path in (fmus or {}).items()}
    bad = {k: v for k, v in versions.items() if v not in LIBCOSIM_FMI_VERSIONS}
    if bad:
        raise ConfigurationError(
            "libcosim (libcosimpy 0.0.6) imports FMI 1.0 and 2.0 FMUs only; "
            + ", ".join(f"{k} is FMI {v}" for k, v in bad.items())
            + ": run FMI 3.0 FMUs with 'spacerobot simulate --fmi 3' or in ecos")


def _libcosim_initial(ex, index, slave, var, value, refs):
    v = slave.vars.get(var)
    if v is None:
        raise ConfigurationError(f"{slave.name}: unknown parameter {var}")
    vr = refs[var][0]
    if v.type == "Real":
        ok = ex.real_initial_value(index, vr, float(value))
    elif v.type in ("Integer", "Enumeration"):
        ok = ex.integer_initial_value(index, vr, int(value))
    elif v.type == "Boolean":
        ok = ex.boolean_initial_value(index, vr, values.to_bool(value, f"{slave.name}.{var}"))
    else:
        raise ConfigurationError(f"{slave.name}.{var}: type {v.type} not supported")
    if not ok:
        raise HostError(f"libcosim: cannot set {slave.name}.{var} = {value!r}")


# ====================================================================== ecos
def _ecospy():
    try:
        import ecospy
        from ecospy import EcosLib, EcosSimulation, EcosSimulationStructure
    except OSError as exc:  # libecosc.so needs libtbb.so.12 (Debian: libtbb12)
        raise HostError(f"ecospy cannot load its library ({exc}); on Debian: apt-get install "
                        f"libtbb12") from None
    except ImportError as exc:  # pragma: no cover
        raise HostError(f"ecospy is not installed ({exc}); pip install ecospy") from None
    EcosLib.set_log_level("warn")
    return ecospy, EcosSimulation, EcosSimulationStructure


def run_ecos(ssp=None, fmus: dict | None = None, stop_time: float = 3.0, step: float = 1e-3,
             parameters: dict | None = None, parameter_set: str | None = "paper",
             record=RECORD, progress=None) -> Result:
    """Run in ecos (ecospy): from an SSP archive (parameter set ``parameter_set``: ecos
    applies a set only when named) or built through the API from FMU files
    (connections by equal name, ``parameters`` as a parameter set). Rows t_0 .. t_N;
    ``progress(t)`` is called after each."""
    _, EcosSimulation, EcosSimulationStructure = _ecospy()
    N = _steps(stop_time, step)
    structure = None
    if ssp is not None:
        p = _check_file(ssp)
        try:
            sim = EcosSimulation(ssp_path=str(p), step_size=step)
        except Exception as exc:  # ecospy raises bare Exception with ecos' message
            raise HostError(f"ecos cannot load {p}: {exc}") from None
        pset = parameter_set
    else:
        if fmus is None:
            raise ConfigurationError("run_ecos: give an SSP archive or FMU files")
        slaves = loop_slaves(fmus, parameters)
        structure = EcosSimulationStructure()
        for s in slaves:
            structure.add_model(s.name, str(Path(s.path).resolve()))
        for c in loop_connections(slaves):
            structure.make_real_connection(f"{c.src}::{c.src_var}", f"{c.dst}::{c.dst_var}")
        starts = {}
        for s in slaves:
            for var, value in s.parameters.items():
                starts[f"{s.name}::{var}"] = values.coerce(value, s.types[var],
                                                           f"{s.name}.{var}")
        pset = None
        if starts:
            pset = "api"
            structure.add_parameter_set(pset, starts)
        sim = EcosSimulation(structure=structure, step_size=step)
    ids = [f"{f}::{v}" for f, v in map(_split, record)]
    rows, times, error, stop_reason = [], [], None, None
    t_wall = _time.perf_counter()
    try:
        if sim.init(parameter_set=pset) is False:
            raise HostError(f"ecos: init failed: {_ecos_error()}")
        for n in range(N + 1):
            if n and INTERRUPT.requested:
                error, stop_reason = f"interrupted at t = {(n - 1) * step:.6g} s: {INTERRUPT.name}", \
                    "interrupted"
                break
            if n:
                sim.step()
            try:
                rows.append([sim.get_real(i) for i in ids])
            except Exception as exc:  # noqa: BLE001
                raise ConfigurationError(f"ecos: cannot read {exc}") from None
            times.append(n * step)
            if progress is not None:
                progress(n * step)
        sim.terminate()
    finally:
        sim.free()
        if structure is not None:
            structure.free()
    res = _result(times, rows, list(record), "ecos",
                  dict(source="ssp" if ssp is not None else "api", step=step), error)
    res.wall_time = _time.perf_counter() - t_wall
    res.stop_reason = stop_reason
    return res


def _ecos_error():
    from ecospy import EcosLib

    return EcosLib.get_last_error()


def ecos_binaries(dest) -> Path:
    """Copy the ``ecos`` command-line tool shipped in the ecospy wheel (installed
    without the execute bit) into ``dest`` and make it executable; returns its path.
    site-packages is never modified."""
    import importlib.util

    spec = importlib.util.find_spec("ecospy")   # no import: that would load libecosc.so
    if spec is None or spec.origin is None:
        raise HostError("ecospy is not installed; pip install ecospy")
    src = Path(spec.origin).parent / "binaries"
    exe = src / "ecos"
    if not exe.is_file():
        raise HostError(f"no ecos binary in {src}")
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("ecos", "proxyfmu"):
        if (src / name).is_file():
            shutil.copy2(src / name, dest / name)
    for name in ("ecos", "proxyfmu"):
        if (dest / name).is_file():
            (dest / name).chmod((dest / name).stat().st_mode | stat.S_IXUSR | stat.S_IXGRP |
                                stat.S_IXOTH)
    return dest / "ecos"


def run_ecos_cli(ssp, stop_time: float = 3.0, step: float = 1e-3, workdir=None,
                 parameter_set: str | None = "paper", env: dict | None = None,
                 record=RECORD, timeout: float = 600.0, progress=None) -> Result:
    """Run the SSP with the ``ecos`` command-line tool (a C++ host: needs the
    environment of :func:`c_host_env`). ecos writes '<ssp stem>.csv' into its working
    folder with 6 decimals, so values agree with other hosts to ~1e-6 only; rows
    t_0 .. t_N. ecos reports FMU messages only at debug log level, and after a failed
    instantiation it still exits 0, with a CSV that is empty or all zeros: ecos is run
    with ``-l debug`` and any fmi2Fatal/fmi2Error message is raised as HostError.
    The CSV holds the ``record`` variables only (:func:`_ecos_csv_config`).
    ``progress(t)`` is called with the time of the last whole row of that CSV while ecos
    runs."""
    p = _check_file(ssp).resolve()
    N = _steps(stop_time, step)
    own = workdir is None
    work = Path(tempfile.mkdtemp(prefix="spacerobot_ecos_")) if own else Path(workdir)
    try:
        exe = ecos_binaries(work / "bin")
        run_dir = work / "run"
        run_dir.mkdir(exist_ok=True)
        # ecos accumulates t += h and writes a row before each step while t < stop: with
        # the stop half a step past t_N it writes exactly t_0 .. t_N whatever the rounding
        cmd = [str(exe), "simulate", "--path", str(p), "--stopTime", repr((N + 0.5) * step),
               "--stepSize", repr(float(step)), "--noParallel", "-l", "debug",
               "--csvConfig", str(_ecos_csv_config(run_dir / "csv_config.xml", record))]
        if parameter_set:
            cmd += ["--parameterSet", parameter_set]
        full_env = dict(os.environ)
        full_env.update(c_host_env() if env is None else env)
        csv = run_dir / f"{p.stem}.csv"
        lines = _LineCount(csv)

        def poll():
            if lines.update() >= 2:         # the header, then rows t_0 .. t_n
                progress((lines.n - 2) * step)

        t_wall = _time.perf_counter()
        try:
            # ecos runs on to the stop time after a SIGINT (measured with these FMUs);
            # SIGTERM ends it at once, and the rows it wrote stay in its CSV
            proc, interrupted = _run_interruptibly(cmd, run_dir, full_env, timeout,
                                                   poll=None if progress is None else poll,
                                                   stop_signal=signal.SIGTERM)
        finally:
            lines.close()
        wall = _time.perf_counter() - t_wall
        log = (proc.stdout + proc.stderr).strip()
        if interrupted:
            times, cols = (_read_ecos_csv(csv, record) if csv.is_file()
                           else (np.array([]), {r: np.array([]) for r in record}))
            rows = np.column_stack([cols[r] for r in record]) if len(times) else []
            res = _result(times, rows, list(record), "ecos-cli",
                          dict(source="ssp", step=step, command=cmd),
                          error=f"interrupted ({INTERRUPT.name}) after {len(times)} rows")
            res.stop_reason, res.wall_time = "interrupted", wall
            return res
        if proc.returncode != 0:
            raise HostError(f"ecos exited with {proc.returncode}: {log[-2000:]}")
        # FMU messages reach ecos' log only at debug level, and a failed instantiation
        # does not stop it: look for them
        fmu_errors = [ln.strip() for ln in log.splitlines()
                      if "fmi2Fatal" in ln or "fmi2Error" in ln]
        if fmu_errors:
            raise HostError("an FMU failed in ecos (a C host needs LD_PRELOAD, PYTHONHOME and "
                            "PYTHONPATH, see 'spacerobot env'): " + " | ".join(fmu_errors[:4]))
        if not csv.is_file():
            raise HostError(f"ecos wrote no {csv.name}: {log[-2000:]}")
        times, cols = _read_ecos_csv(csv, record)
        if len(times) == 0:
            raise HostError("ecos ran but recorded no step (an FMU failed to instantiate: "
                            "check LD_PRELOAD/PYTHONHOME/PYTHONPATH, see 'spacerobot env'); "
                            f"log: {log[-2000:] or '(empty)'}")
        rows = np.column_stack([cols[r] for r in record])
        res = _result(times, rows, list(record), "ecos-cli", dict(source="ssp", step=step,
                                                                  command=cmd))
        res.wall_time = wall
        if len(times) != N + 1:                 # t_0 .. t_N
            res.complete = False
            res.error = f"ecos recorded {len(times)} rows, expected {N + 1}"
        return res
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)


def _ecos_csv_config(path: Path, record) -> Path:
    """Write an ecos CSV configuration that logs the ``record`` variables ('fmu.var')
    only. Without one ecos writes all 103 variables of the loop with 6 decimals each
    step: about a third of its run time (measured: 3 s of the loop, 3.0 CPU-s with every
    variable, 2.1 with the 14 of :data:`RECORD`); the values are the same."""
    from xml.sax.saxutils import quoteattr

    by_fmu = {}
    for r in record:
        fmu, var = _split(r)
        by_fmu.setdefault(fmu, []).append(var)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<ecos:CsvConfig xmlns:ecos="https://github.com/Ecos-platform/ecos">',
             "  <ecos:components>"]
    for fmu, names in by_fmu.items():
        lines.append(f"    <ecos:component name={quoteattr(fmu)}>")
        lines += [f"      <ecos:variable name={quoteattr(v)}/>" for v in names]
        lines.append("    </ecos:component>")
    lines += ["  </ecos:components>", "</ecos:CsvConfig>", ""]
    path.write_text("\n".join(lines))
    return path


def _run_interruptibly(cmd, cwd, env, timeout, raise_on_timeout=True, poll=None,
                       stop_signal=None):
    """subprocess.run that a SIGINT (inside :data:`INTERRUPT`) stops: the child gets
    ``stop_signal`` (default SIGINT), and is killed if it has not ended 5 s after that.
    Past ``timeout`` [s] the child is killed: HostError, or (``raise_on_timeout=False``)
    the killed process's result. ``poll()`` is called every 0.2 s while the child runs.
    Returns (CompletedProcess, interrupted)."""
    with INTERRUPT:
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        t0 = _time.perf_counter()
        sent = None                     # when the stop signal was sent
        try:
            while True:
                try:
                    out, err = proc.communicate(timeout=0.2)
                    break
                except subprocess.TimeoutExpired:
                    pass
                if poll is not None:
                    poll()
                now = _time.perf_counter()
                if INTERRUPT.requested and sent is None:
                    proc.send_signal(signal.SIGINT if stop_signal is None else stop_signal)
                    sent = now
                elif (sent is not None and now - sent > 5) or (
                        timeout is not None and now - t0 > timeout):
                    proc.kill()
                    if sent is None and raise_on_timeout:
                        out, err = proc.communicate()
                        raise HostError(f"{Path(cmd[0]).name} did not finish within "
                                        f"{timeout:g} s")
        finally:
            # a forced stop (KeyboardInterrupt) or any other exception here: the child is in
            # its own session, so nothing else would stop it
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err), sent is not None


class _LineCount:
    """The number of whole lines (``n``) of a file another process is writing, read
    incrementally by :meth:`update` (0 while the file does not exist)."""

    def __init__(self, path):
        self.path, self.n, self._f = Path(path), 0, None

    def update(self) -> int:
        if self._f is None:
            if not self.path.is_file():
                return 0
            self._f = open(self.path, "rb")
        while chunk := self._f.read(1 << 20):
            self.n += chunk.count(b"\n")
        return self.n

    def close(self):
        if self._f is not None:
            self._f.close()


def _read_ecos_csv(path, record):
    with open(path) as f:
        header = [h.strip() for h in f.readline().split(",")]
        lines = [ln for ln in f.read().splitlines() if ln.strip()]
    width = len(header)
    rows = []
    for ln in lines:                 # a row cut by an interrupted ecos is left out
        vals = ln.split(",")
        if len(vals) != width:
            break
        try:
            rows.append([float(v) for v in vals])
        except ValueError:
            break
    data = np.array(rows, dtype=float).reshape(-1, width)
    where = {}
    for j, h in enumerate(header):
        where[h.split("[")[0].strip()] = j
    cols = {}
    for r in record:
        fmu, var = _split(r)
        key = f"{fmu}::{var}"
        if key not in where:
            raise HostError(f"ecos CSV has no column {key}")
        cols[r] = data[:, where[key]] if data.size else np.array([])
    times = data[:, where["time"]] if data.size else np.array([])
    return times, cols


# ====================================================================== fmpy SSP
def fmpy_parameter_set(ssp):
    """The SSP's component parameter sets as one fmpy ParameterSet, the form
    ``fmpy.ssp.simulation.simulate_ssp(parameter_set=...)`` applies: names
    'component.variable', Booleans as 1.0/0.0 (fmpy sets ``value != 0.0``)."""
    from fmpy.ssp.ssd import ParameterSet, read_ssv
    from lxml import etree

    from orchestrator.interop.ssp import NS

    p = _check_file(ssp)
    out = ParameterSet(name="all")
    with zipfile.ZipFile(p) as z:
        root = etree.fromstring(z.read("SystemStructure.ssd"))
    for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
        for b in comp.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            if not b.get("source"):
                continue
            ps = read_ssv(str(p), resource=b.get("source"))
            for par in ps.parameters:
                par.name = f"{comp.get('name')}.{par.name}"
                if par.type == "Boolean":
                    par.value = float(values.to_bool(par.value, par.name))
                out.parameters.append(par)
    return out


def run_fmpy_ssp(ssp, stop_time: float = 3.0, step: float = 1e-3, apply_parameters=True,
                 record=RECORD, progress=None) -> Result:
    """Run with fmpy's SSP runner (``simulate_ssp``), working around its quirks:
    exactly N steps (stop passed as (N - 1/2) h), rows relabelled with the time the
    values belong to (t_1 .. t_N), the SSP's parameter sets applied
    (:func:`fmpy_parameter_set`). Not worked around: connectors start at 0.0.
    ``progress(t)`` is called after each step with the time its values belong to."""
    import fmpy.ssp.simulation as fsim

    p = _check_file(ssp)
    N = _steps(stop_time, step)
    ps = fmpy_parameter_set(p) if apply_parameters else None
    t_wall = _time.perf_counter()
    watch = _FmpyWatch(fsim.do_step, list(record), progress)
    fsim.do_step = watch          # between two FMU calls: the only place fmpy can stop
    try:
        r = fsim.simulate_ssp(str(p), start_time=0.0, stop_time=(N - 0.5) * step,
                              step_size=step, parameter_set=ps)
    except _FmpyStopped:
        res = _result(watch.times, watch.rows, list(record), "fmpy-ssp",
                      dict(source="ssp", step=step),
                      error=f"interrupted at t = {watch.t:.6g} s: {INTERRUPT.name}")
        res.stop_reason, res.wall_time = "interrupted", _time.perf_counter() - t_wall
        return res
    finally:
        fsim.do_step = watch.real
    wall = _time.perf_counter() - t_wall
    if len(r) != N:
        raise HostError(f"fmpy ran {len(r)} steps, expected {N}")
    missing = [x for x in record if x not in r.dtype.names]
    if missing:
        raise ConfigurationError(f"fmpy result has no connector {', '.join(missing)}")
    rows = np.column_stack([r[x] for x in record])
    res = _result(step * np.arange(1, N + 1), rows, list(record), "fmpy-ssp",
                  dict(source="ssp", step=step))
    res.wall_time = wall
    return res


class _FmpyStopped(Exception):
    pass


class _FmpyWatch:
    """Wraps fmpy.ssp.simulation.do_step: keeps the rows (fmpy returns none when stopped)
    and stops fmpy's loop on SIGINT before a step starts (never inside an FMU call).

    When the first component is stepped at time t, every connector holds the row fmpy
    recorded for the step that ended at t."""

    def __init__(self, real, record, progress=None):
        self.real, self.record, self.progress = real, record, progress
        self.first = None
        self.seen = {}
        self.where = None
        self.rows, self.times, self.t = [], [], 0.0

    def __call__(self, component, time, step_size):
        if self.first is None:
            self.first = component
        if component is self.first and self.seen:
            if self.where is None:
                self.where = []
                for r in self.record:
                    fmu, _, var = r.partition(".")
                    comp = self.seen.get(fmu)
                    con = next((c for c in getattr(comp, "connectors", []) if c.name == var),
                               None)
                    self.where.append(con)
            self.rows.append([math.nan if c is None else float(c.value) for c in self.where])
            self.times.append(time)
            if self.progress is not None:
                self.progress(time)
        if component is self.first:
            self.t = time
            if INTERRUPT.requested:
                raise _FmpyStopped
        self.seen[component.name] = component
        self.real(component, time, step_size)


def run_reference_jacobi(fmus: dict, stop_time: float = 3.0, step: float = 1e-3,
                         initial_exchange: bool = True, parameters: dict | None = None,
                         record=RECORD) -> Result:
    """A plain Jacobi loop over fmpy's FMU2Slave calls, to pin down host semantics.

    Per step: set every connected input from the outputs read after the previous
    step, doStep all FMUs, read all outputs. ``initial_exchange=True`` first passes
    the outputs after initialisation along the connections once in feedthrough
    order (plant -> controller -> plant: our master, libcosim, ecos);
    ``False`` starts every connected input at 0.0 (fmpy's SSP runner). Rows t_0 .. t_N
    as read after each step. Independent of :class:`orchestrator.cosim.master.Master`'s
    internals; uses only :class:`Slave` for instantiation and parameters."""
    N = _steps(stop_time, step)
    slaves = loop_slaves(fmus, parameters)
    cons = loop_connections(slaves)
    vr = {(s.name, v): s.vars[v].valueReference for s in slaves for v in s.vars}
    outs = {s.name: [c.src_var for c in cons if c.src == s.name] for s in slaves}
    for r in record:
        f, v = _split(r)
        if v not in outs[f]:
            outs[f].append(v)
    last = {}

    def read(s, t):
        vals = s.call("getReal", s.fmu.getReal, [vr[(s.name, v)] for v in outs[s.name]], t=t)
        last.update({(s.name, v): x for v, x in zip(outs[s.name], vals)})

    def feed(s, t, zero=False):
        mine = [c for c in cons if c.dst == s.name]
        if mine:
            s.call("setReal", s.fmu.setReal, [vr[(s.name, c.dst_var)] for c in mine],
                   [0.0 if zero else last[(c.src, c.src_var)] for c in mine], t=t)

    rows, times, error = [], [], None
    t_wall = _time.perf_counter()
    try:
        for s in slaves:
            s.instantiate(0.0, stop_time)
        for s in slaves:
            s.initialize(0.0)
        for s in slaves:
            read(s, 0.0)
        order = [s for s in slaves if s.feedthrough] + [s for s in slaves if not s.feedthrough]
        for s in order:
            feed(s, 0.0, zero=not initial_exchange)
            if initial_exchange and s.feedthrough:
                read(s, 0.0)
        rows.append([last[_split(r)] for r in record])
        times.append(0.0)
        for n in range(N):
            t = n * step
            if n:
                for s in slaves:
                    feed(s, t)
            for s in slaves:
                s.call("doStep", s.fmu.doStep, t, step, t=t)
            for s in slaves:
                read(s, t + step)
            rows.append([last[_split(r)] for r in record])
            times.append((n + 1) * step)
    except Exception as exc:  # noqa: BLE001 - SimulationFailure or fmpy errors
        error = str(exc)
    finally:
        for s in slaves:
            s.terminate()
    res = _result(times, rows, list(record), "reference-jacobi",
                  dict(initial_exchange=initial_exchange, step=step), error)
    res.wall_time = _time.perf_counter() - t_wall
    return res


# ====================================================================== fmu-manipulation-toolbox
def _toolbox_exe(name: str) -> str:
    """The path of one of fmu-manipulation-toolbox's commands (fmutool, fmucontainer)."""
    import importlib.util

    if importlib.util.find_spec("fmu_manipulation_toolbox") is None:
        raise HostError("fmu-manipulation-toolbox is not installed; pip install "
                        "fmu-manipulation-toolbox==2.0")
    exe = Path(sys.executable).parent / name
    found = str(exe) if exe.is_file() else shutil.which(name)
    if not found:
        raise HostError(f"fmu-manipulation-toolbox's {name} command is not on PATH")
    return found


def fmutool_check(fmu, timeout: float = 120.0) -> str:
    """``fmutool -input FMU -summary -check`` (in a child process); returns its report.
    HostError if it fails or does not call the FMU compliant with its FMI version."""
    p = Path(fmu).resolve()
    done, _ = _run_interruptibly([_toolbox_exe("fmutool"), "-input", str(p), "-summary",
                                  "-check"], None, None, timeout)
    text = done.stdout + done.stderr
    if done.returncode != 0 or "seems to be compliant with FMI-" not in text \
            or "No semantic error" not in text:
        raise HostError(f"fmutool -check of {p.name} (exit {done.returncode}): "
                        + " | ".join(ln.strip() for ln in text.strip().splitlines()[-6:]))
    return text


# the container's outputs: RECORD with '.' -> '_' (port names of the container)
def _port(name: str) -> str:
    return name.replace(".", "_")


def build_container(fmus: dict, out, step: float = 1e-3, fmi: int = 3,
                    record=RECORD, timeout: float = 300.0) -> Path:
    """The closed loop as one FMU made by fmu-manipulation-toolbox's ``fmucontainer``
    (FMI ``fmi`` 2 or 3 interface; its embedded FMUs may be FMI 2.0 or 3.0 co-simulation):
    plant and controller embedded, connected by equal names, the ``record`` signals as
    its outputs (``plant.q1`` -> port ``plant_q1``). ``out``: the container's path
    (``.fmu``). The container steps its FMUs in parallel (one step of delay on each
    link): its result equals ``Master(algorithm="jacobi")`` bit for bit
    (tests/test_fmi3_interop.py)."""
    out = Path(out)
    if out.suffix != ".fmu":
        raise ConfigurationError(f"the container's name must end in .fmu, got {out}")
    slaves = loop_slaves(fmus)
    work = Path(tempfile.mkdtemp(prefix="spacerobot_container_"))
    try:
        files = {}
        for s in slaves:
            files[s.name] = f"{s.name}.fmu"
            shutil.copyfile(s.path, work / files[s.name])
        rows = ["rule;from_fmu;from_port;to_fmu;to_port"]
        rows += [f"FMU;{files[s.name]};;;" for s in slaves]
        rows += [f"LINK;{files[c.src]};{c.src_var};{files[c.dst]};{c.dst_var}"
                 for c in loop_connections(slaves)]
        for r in record:
            fmu, var = _split(r)
            rows.append(f"OUTPUT;{files[fmu]};{var};;{_port(r)}")
        spec = work / f"{out.stem}.csv"
        spec.write_text("\n".join(rows) + "\n")
        done, _ = _run_interruptibly(
            [_toolbox_exe("fmucontainer"), "-container", f"{spec.name}:{step!r}",
             "-fmu-directory", str(work), "-fmi", str(int(fmi)), "-no-auto-input",
             "-no-auto-output"], work, None, timeout)
        built = work / f"{out.stem}.fmu"
        if done.returncode != 0 or not built.is_file():
            raise HostError(f"fmucontainer failed (exit {done.returncode}): "
                            + " | ".join((done.stdout + done.stderr).strip().splitlines()[-6:]))
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(built), out)
        return out
    finally:
        shutil.rmtree(work, ignore_errors=True)


def run_container(container, stop_time: float = 1.0, step: float = 1e-3, record=RECORD,
                  timeout: float = 600.0) -> Result:
    """Run a :func:`build_container` FMU with fmpy's ``simulate_fmu`` in a child Python
    process (the container is C++ that loads the embedded FMUs' libraries: a crash stays
    in the child). Rows t_0 .. t_N, columns named as in ``record``."""
    import json

    p = Path(container).resolve()
    N = _steps(stop_time, step)
    work = Path(tempfile.mkdtemp(prefix="spacerobot_container_run_"))
    try:
        spec = dict(fmu=str(p), stop_time=stop_time, step=step,
                    outputs=[_port(r) for r in record], out=str(work / "rows.npy"))
        t_wall = _time.perf_counter()
        done, _ = _run_interruptibly([sys.executable, "-m", "orchestrator.interop.hosts",
                                      "--container-child", json.dumps(spec)], None, None, timeout)
        if done.returncode != 0 or not (work / "rows.npy").is_file():
            raise HostError(f"fmpy could not run the container {p.name} (exit "
                            f"{done.returncode}): " + " | ".join(
                                (done.stdout + done.stderr).strip().splitlines()[-4:]))
        a = np.load(work / "rows.npy")
        res = _result(a[:, 0], a[:, 1:], list(record), "fmucontainer",
                      dict(source="container", step=step))
        res.wall_time = _time.perf_counter() - t_wall
        if len(res.time) != N + 1:
            res.complete = False
            res.error = f"the container recorded {len(res.time)} rows, expected {N + 1}"
        return res
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _container_child(spec_json: str) -> int:
    """Entry of the child process of :func:`run_container`."""
    import json

    from fmpy import simulate_fmu

    spec = json.loads(spec_json)
    r = simulate_fmu(spec["fmu"], stop_time=spec["stop_time"], step_size=spec["step"],
                     output_interval=spec["step"], output=spec["outputs"])
    np.save(spec["out"], np.column_stack([r["time"]] + [r[o] for o in spec["outputs"]]))
    return 0


# ====================================================================== C hosts
def c_host_env() -> dict:
    """What a non-Python FMI importer needs to run our (pythonfmu) FMUs:

    * ``LD_PRELOAD``: the shared libpython (pythonfmu's library leaves the Python
      C-API symbols undefined and does not link libpython);
    * ``PYTHONHOME``: the prefix of that Python (its standard library);
    * ``PYTHONPATH``: a site-packages with numpy (the FMUs bundle only their own code).
    Raises HostError for a Python built without a shared libpython."""
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY") or ""
    lib = Path(libdir) / soname
    if not sysconfig.get_config_var("Py_ENABLE_SHARED") or not lib.is_file():
        raise HostError(f"this Python ({sys.executable}) has no shared libpython ({lib} not "
                        f"found); C hosts need a Python built with --enable-shared")
    site = sysconfig.get_paths()["purelib"]
    paths = [site]
    plat = sysconfig.get_paths()["platlib"]
    if plat != site:
        paths.append(plat)
    import numpy

    np_site = str(Path(numpy.__file__).resolve().parent.parent)
    if np_site not in paths:
        paths.append(np_site)
    return {"LD_PRELOAD": str(lib), "PYTHONHOME": sys.base_prefix,
            "PYTHONPATH": os.pathsep.join(paths)}


def env_lines(env: dict | None = None) -> list[str]:
    env = c_host_env() if env is None else env
    return [f"export {k}={shlex.quote(v)}" for k, v in env.items()]


# ====================================================================== CLI
def _run(tool: str, ssp, stop_time: float, step: float, record, progress) -> Result:
    if tool == "libcosim":          # in a child process: libcosim can abort its process
        return run_libcosim_isolated(ssp, stop_time=stop_time, step=step, record=record,
                                     progress=progress)
    if tool == "ecos":
        return run_ecos(ssp=ssp, stop_time=stop_time, step=step, record=record,
                        progress=progress)
    if tool == "ecos-cli":
        return run_ecos_cli(ssp, stop_time=stop_time, step=step, record=record,
                            progress=progress)
    if tool == "fmpy":
        return run_fmpy_ssp(ssp, stop_time=stop_time, step=step, record=record,
                            progress=progress)
    raise ConfigurationError(f"unknown tool {tool!r}; tools: {', '.join(TOOLS)}")


# rows each tool records for N steps (libcosim and fmpy have no t0 sample)
_ROWS = {"libcosim": lambda N: N, "ecos": lambda N: N + 1, "ecos-cli": lambda N: N + 1,
         "fmpy": lambda N: N}


def preflight(ssp, step: float) -> Result | None:
    """Initialise the archive's FMUs with its parameter sets in our master and take one
    step. Tools do not all report an FMU that rejects a parameter (ecos runs on with a
    plant that never left initialisation; libcosim aborts): this finds it first, with
    the FMU's own message. Returns the failed Result, or None when the start is fine."""
    from lxml import etree

    from orchestrator.interop.ssp import NS

    p = _check_file(ssp)
    ps = fmpy_parameter_set(p)
    values = {par.name: par.value for par in ps.parameters}
    work = Path(tempfile.mkdtemp(prefix="spacerobot_preflight_"))
    try:
        with zipfile.ZipFile(p) as z:
            root = etree.fromstring(z.read("SystemStructure.ssd"))
            slaves = []
            for comp in root.iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
                name, src = comp.get("name"), comp.get("source")
                dest = work / name / Path(src).name
                dest.parent.mkdir(parents=True)
                dest.write_bytes(z.read(src))
                params = {k.split(".", 1)[1]: v for k, v in values.items()
                          if k.startswith(name + ".")}
                slaves.append(Slave(name, dest, parameters=params))
        res = Master(slaves, algorithm="jacobi", base_step=step).run(step)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return None if res.complete or res.stop_reason else res


def run_tool(tool: str, ssp, stop_time: float, step: float, record=JUDGED,
             bounds=None, progress=None) -> Result:
    """Run an SSP archive in ``tool`` and judge the result the way our master judges its
    own (:func:`orchestrator.cosim.master.judge`: non-finite values, the divergence bounds,
    missing samples), whatever the tool's exit status. The archive is checked first
    (:func:`orchestrator.interop.ssp.validate_ssp`: ConfigurationError) and its start run once in
    our master (:func:`preflight`): an FMU that rejects its parameters gives a failed
    Result with no samples and the FMU's message, and the tool is not run. ``progress(t)``
    follows the tool's recorded samples (see each runner)."""
    from orchestrator.interop.ssp import validate_ssp

    bounds = dict(DEFAULT_BOUNDS if bounds is None else bounds)
    p = _check_file(ssp)
    N = _steps(stop_time, step)
    problems = validate_ssp(p)
    if problems:
        raise ConfigurationError(f"{p} is not a valid SSP archive: " + "; ".join(problems[:5])
                                 + (f" (and {len(problems) - 5} more)" if len(problems) > 5
                                    else ""))
    with INTERRUPT:
        failed = preflight(p, step)
        if failed is not None:
            res = _result([], [], list(record), tool, dict(source="ssp", step=step),
                          error=f"{failed.error} (found by running the archive's start in "
                                f"spacerobot's master; {tool} was not run)")
            return res
        res = _run(tool, p, stop_time, step, record, progress)
    if res.stop_reason:             # interrupted: what was computed, judged; no row count
        return judge(res, bounds)
    return judge(res, bounds, expected_rows=_ROWS[tool](N))


if __name__ == "__main__":          # the child of run_libcosim_isolated / run_container
    if len(sys.argv) == 3 and sys.argv[1] == "--libcosim-child":
        sys.exit(_libcosim_child(sys.argv[2]))
    if len(sys.argv) == 3 and sys.argv[1] == "--container-child":
        sys.exit(_container_child(sys.argv[2]))
    sys.exit("usage: python -m orchestrator.interop.hosts --libcosim-child|--container-child "
             "SPEC_JSON")
