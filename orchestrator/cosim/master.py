"""fmpy-based co-simulation master for FMI 2.0 and FMI 3.0 co-simulation FMUs, mixed freely
(the version is read from each modelDescription: cosim/fmi.py; the FMI 3.0 Model Exchange
plant steps through cosim/me_loop.py, docs/design.md, section 12).

Knows FMI and connections, not physics. Semantics (docs/design.md, section 5):

* Time grid ``t_n = t0 + n * h`` (never accumulated); each FMU has a
  communication step ``m_i * h`` (an integer multiple of the base step h) and
  is stepped at the base steps n with ``n % m_i == 0``, its inputs held over
  its step (zero-order hold).
* Initialisation: parameters are applied, then outputs are read after
  exitInitializationMode and propagated once along the connections, in order,
  so every FMU starts from consistent initial inputs.
* Gauss-Seidel (default): at each communication point the FMUs that are due
  get their inputs in ``order`` (default: FMUs with direct feedthrough first),
  and an FMU with direct feedthrough is read again after its inputs are set.
  For the plant/controller loop this gives plant -> controller -> plant with
  no one-step delay. Then all due FMUs step.
* Jacobi: all inputs are set from the outputs read after the previous step,
  then all due FMUs step: a one-step delay on every connection, like
  libcosim's fixed-step algorithm and fmpy's SSP runner.
* A failure (an FMI status >= fmi2Error, an exception inside the FMU, a
  non-finite output, or an output past a divergence bound) stops the run:
  the result up to that point is kept and marked incomplete, with the FMU,
  the simulated time and the call named.
* Ctrl-C (SIGINT) and a wall-time limit stop the run between two steps, never
  inside an FMU call (the FMUs run Python in this interpreter: a KeyboardInterrupt
  raised inside one becomes fmi2Fatal). While a run or a command is inside
  :data:`INTERRUPT` (a context manager), SIGINT only sets a flag; the run keeps
  what it computed and is marked ``interrupted`` (or ``timeout``).
* The recording buffer is allocated up front; a run whose buffer would exceed
  ``max_record_bytes`` is refused before anything runs.
* A slave with ``keep_instance`` (the sweep workers' cached slaves) keeps its FMU
  instance after a run that completed: fmi2Terminate only, and the next run starts with
  fmi2Reset (all variables back to their start values) instead of a new instance. Any
  other ending frees the instance; the next run instantiates afresh.
"""
from __future__ import annotations

import atexit
import ctypes
import hashlib
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
import time as _time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from orchestrator import values
from orchestrator.cosim import stepper
from orchestrator.cosim.fmi import api_for, canonical_type
from orchestrator.cosim.result import Result  # here for the master's callers, too
from orchestrator.errors import (
    ConfigurationError,
    Divergence,
    Interrupted,
    SimulationFailure,
    Stopped,
    TimedOut,
    did_you_mean,
    signal_name,
)


class _InterruptFlag:
    """SIGINT, SIGTERM and SIGHUP as a flag, checked between steps (re-entrant context
    manager).

    Inside ``with INTERRUPT:`` (main thread only; elsewhere it is a no-op) the first of
    these signals sets :attr:`requested`, remembers which one it was (:attr:`signum`) and
    prints one line; work stops at the next check. SIGTERM (what batch systems, systemd
    and Kubernetes send to stop a job) and SIGHUP (the terminal went away) are handled
    exactly like the first Ctrl-C. A third signal raises KeyboardInterrupt wherever Python
    is (a forced stop, which may hit an FMU call). The count is reset when the outermost
    block is entered; :attr:`signum` and :attr:`count` keep their values after it is left,
    so a command can still tell that a signal came while it was finishing its output.
    """

    FORCE_AFTER = 3
    SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                    if hasattr(signal, n))

    def __init__(self):
        # the count lives in a C int: the compiled loop reads it between steps
        # (cosim/stepper.py), Python through :attr:`count`
        self.c_count = ctypes.c_int(0)
        self._depth = 0
        self._prev = {}
        self.signum = None

    @property
    def count(self) -> int:
        """The signals received inside the outermost ``with INTERRUPT:`` so far."""
        return self.c_count.value

    @count.setter
    def count(self, value: int):
        self.c_count.value = value

    @property
    def requested(self) -> bool:
        return self.count > 0

    @property
    def name(self) -> str:
        """The first signal's name ('SIGINT' when none came: the default wording)."""
        return signal_name(self.signum or signal.SIGINT)

    def reason(self) -> str:
        """Why a run stopped, for its error text: 'SIGINT (Ctrl-C)', 'SIGTERM', ..."""
        return "SIGINT (Ctrl-C)" if self.name == "SIGINT" else self.name

    def exit_code(self) -> int:
        """128 + the first signal's number (130 for SIGINT, 143 SIGTERM, 129 SIGHUP)."""
        return 128 + int(self.signum or signal.SIGINT)

    def request(self, signum: int = signal.SIGINT):
        """What a signal does inside the block (also for tests and callers that stop a
        run from Python)."""
        if self.signum is None or not self.count:
            self.signum = int(signum)
        self.count += 1
        if self.count == 1:
            what = ("Ctrl-C twice more to force" if signum == signal.SIGINT else
                    f"{signal_name(signum)} twice more to force")
            try:
                os.write(2, f"\ninterrupted ({signal_name(signum)}): stopping after the "
                            f"current step ({what})\n".encode())
            except OSError:          # stderr closed (SIGHUP: the terminal went away)
                pass
        elif self.count >= self.FORCE_AFTER:
            raise KeyboardInterrupt

    def _handler(self, signum, frame):
        self.request(signum)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            if self._depth == 0:
                self.count = 0
                self.signum = None
                self._prev = {s: signal.signal(s, self._handler) for s in self.SIGNALS}
            self._depth += 1
        return self

    def __exit__(self, *exc):
        if threading.current_thread() is threading.main_thread() and self._depth:
            self._depth -= 1
            if self._depth == 0:
                for s, prev in self._prev.items():
                    if prev is None:
                        prev = signal.default_int_handler if s == signal.SIGINT else \
                            signal.SIG_DFL
                    signal.signal(s, prev)
                self._prev = {}
        return False


INTERRUPT = _InterruptFlag()

# the FMU warnings already shown on stderr (once per process, see Slave.log)
_WARNED: set = set()


def stop_text() -> str:
    """Why a run stopped at a signal: 'SIGINT (Ctrl-C); the samples up to here are kept'."""
    return f"{INTERRUPT.reason()}; the samples up to here are kept"


# the recording buffer of one run is refused above this size (Master.run max_record_bytes)
MAX_RECORD_BYTES = 2 ** 30


def check_record_size(n_rows: int, n_cols: int, limit: int = MAX_RECORD_BYTES, hint: str = ""):
    """ConfigurationError when n_rows x n_cols doubles (+ the time column) exceed limit."""
    need = (n_rows * (n_cols + 1)) * 8
    if need > limit:
        raise ConfigurationError(
            f"recording {n_rows:,} samples of {n_cols} signals needs {need / 2 ** 30:.3g} GiB, "
            f"more than the limit of {limit / 2 ** 30:.3g} GiB"
            + (f"; {hint}" if hint else ""))


@dataclass(frozen=True)
class Connection:
    """One signal: output ``src.src_var`` feeds input ``dst.dst_var``."""

    src: str
    src_var: str
    dst: str
    dst_var: str

    def __str__(self):
        return f"{self.src}.{self.src_var} -> {self.dst}.{self.dst_var}"


_EXTRACTED: dict = {}     # sha256 -> folder: one extraction per FMU content and process
_EXTRACT_LOCK = threading.Lock()


def extract_once(path, digest: str) -> str:
    """Extract an FMU once per process and content.

    The FMU's shared libraries are never really unloaded (pythonfmu's library has
    GNU_UNIQUE symbols, so dlclose is a no-op): instantiating from a new folder each
    run would map yet another copy of them (about 12 memory maps per run, until the
    process hits the kernel's map limit). All instances of the same FMU content
    share the folder and the loaded library. The folders go at process exit.
    """
    with _EXTRACT_LOCK:
        folder = _EXTRACTED.get(digest)
        if folder is None or not Path(folder).is_dir():
            from orchestrator.checks import safe_extract

            folder = tempfile.mkdtemp(prefix="spacerobot_fmu_")
            try:
                safe_extract(path, folder)
            except BaseException:
                shutil.rmtree(folder, ignore_errors=True)
                raise
            _EXTRACTED[digest] = folder
        return folder


@atexit.register
def _remove_extracted():
    for folder in _EXTRACTED.values():
        shutil.rmtree(folder, ignore_errors=True)


def sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class Slave:
    """One FMU instance, FMI 2.0 or FMI 3.0 co-simulation, driven through fmpy's FMU2Slave or
    FMU3Slave (raw ctypes on the hot path). The version's specifics are ``self.api``
    (:mod:`orchestrator.cosim.fmi`); ``self.types`` holds each variable's canonical type."""

    def __init__(self, name: str, path, parameters: dict | None = None, step_multiple: int = 1,
                 unzip_dir=None):
        """``unzip_dir``: an already extracted copy of the FMU to instantiate from (kept);
        default: one extraction per FMU content (sha256) and process, see extract_once."""
        self.name = name
        self.path = Path(path)
        self.parameters = dict(parameters or {})
        if not isinstance(step_multiple, int) or step_multiple < 1:
            raise ConfigurationError(f"FMU '{name}': step multiple must be an integer >= 1, "
                                     f"got {step_multiple!r}")
        self.step_multiple = step_multiple
        from orchestrator.checks import model_description, require_fmu

        # refuse an archive with missing or cut parts before anything loads it (a missing
        # binary, resources/ or a truncated library would crash the process when loaded)
        require_fmu(self.path, f"FMU '{name}':", interface=self.INTERFACE)
        try:
            self.md = model_description(self.path)
        except Exception as exc:  # fmpy raises various types for broken archives
            raise ConfigurationError(f"FMU '{name}': cannot read modelDescription.xml of "
                                     f"{self.path}: {exc}") from None
        self.api = self._api_for(self.md, f"FMU '{name}': {self.path}")
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.types = {n: canonical_type(v.type) for n, v in self.vars.items()}
        self.sha256 = sha256(self.path)
        self.unzip_dir = None if unzip_dir is None else str(unzip_dir)
        # direct feedthrough: an output depends on an input at the same communication point.
        # Dependencies may also name states and locals (FMI 3.0 lists the plant's states);
        # an output without a dependencies attribute depends on every input (both versions)
        has_inputs = any(v.causality == "input" for v in self.md.modelVariables)
        self.feedthrough = any(
            has_inputs if u.dependencies is None else
            any(d.causality == "input" for d in u.dependencies) for u in self.md.outputs)
        self.messages: deque = deque(maxlen=200)
        # messages the FMU logged with status Error or Fatal: each makes the call during
        # which it came a failure, whatever status that call returned (pythonfmu without the
        # project's status shim logs an error and returns OK). A C int: the compiled loop
        # reads it after each call (cosim/stepper.py)
        self.logged_errors = ctypes.c_int(0)
        self.fmu = None
        self.fatal = False
        self.keep_instance = False     # True: reuse the instance with fmi2Reset (see above)

    INTERFACE = "co-simulation"
    _api_for = staticmethod(api_for)

    def info(self) -> dict:
        """What the run's metadata records about this FMU's FMI side."""
        return dict(fmi=self.api.version, interface=self.INTERFACE)

    # ------------------------------------------------------------ lifecycle
    def instantiate(self, start_time: float, stop_time: float, logging_on: bool = False):
        self.stop_time = stop_time
        if self.fmu is not None and self._logging_on == logging_on:
            # an instance kept from a completed run (keep_instance): back to its start values
            self.messages.clear()
            self.logged_errors.value = 0
            try:
                self.call("reset", self.fmu.reset)
            except SimulationFailure:       # not expected; a new instance then
                self._release(terminate=False)
        else:
            self._release()
        if self.fmu is None:
            self._instantiate(logging_on)
        self.api.setup_experiment(self, start_time, stop_time)

    def _instantiate(self, logging_on: bool):
        folder = self.unzip_dir or extract_once(self.path, self.sha256)
        self.fmu = self.api.open(self.md, folder, self.name)
        self._logging_on, self.fatal = logging_on, False
        self.logged_errors.value = 0
        self.api.instantiate(self, logging_on)

    def log(self, status, message):
        """The FMU's logger callback: keep (status, text); count the errors."""
        text = message.decode("utf-8", "replace") if message else ""
        self.messages.append((int(status), text))
        if int(status) >= self.api.ERROR:
            self.logged_errors.value += 1
        elif int(status) == self.api.WARNING and text not in _WARNED:
            # a warning (e.g. a compiled kernel refused, the FMU runs its Python code) is
            # shown once per process; the run goes on
            _WARNED.add(text)
            sys.stderr.write(f"spacerobot: warning: {self.name}: {text}\n")

    def initialize(self, t: float):
        self.api.enter_initialization(self, t, self.stop_time)
        self.apply_parameters(t)
        self.call("exitInitializationMode", self.fmu.exitInitializationMode, t=t)

    def apply_parameters(self, t: float = 0.0):
        bad = [n for n in self.parameters if n not in self.vars]
        if bad:
            tunables = sorted(n for n, v in self.vars.items() if v.causality == "parameter")
            raise ConfigurationError(f"FMU '{self.name}': unknown parameter(s) {', '.join(bad)}; "
                                     f"parameters are: {', '.join(tunables)}")
        for n, value in self.parameters.items():
            v = self.vars[n]
            if v.causality not in ("parameter", "input"):
                raise ConfigurationError(f"FMU '{self.name}': {n} is an {v.causality}, not a "
                                         f"parameter")
            setter = self.api.setter(v.type)
            if setter is None:
                raise ConfigurationError(f"FMU '{self.name}': parameter {n} of type {v.type} "
                                         f"is not supported")
            kind = self.types[n]
            try:
                value = values.coerce(value, "Integer" if kind == "Enumeration" else kind, n)
            except ConfigurationError as exc:
                raise ConfigurationError(f"FMU '{self.name}': {exc}") from None
            args = (setter, getattr(self.fmu, setter), [v.valueReference], [value])
            self.call(f"{args[0]}({n})", *args[1:], t=t)

    def terminate(self, keep: bool = False):
        """fmi2Terminate and fmi2FreeInstance; with ``keep`` (a run that completed) and
        :attr:`keep_instance`, fmi2Terminate only: the next run resets the instance."""
        if self.fmu is None:
            return
        if keep and self.keep_instance and not self.fatal:
            try:
                if self.fmu.terminate() <= self.api.WARNING:
                    return
            except Exception:
                pass
            self._release(terminate=False)
            return
        self._release()

    def _release(self, terminate: bool = True):
        if self.fmu is None:
            return
        if self.fatal:
            # After a Fatal status only FreeInstance is allowed, and pythonfmu 0.7.0 /
            # pythonfmu3 have already released the Python object: freeing it again corrupts
            # the heap. The instance (and its library) are deliberately leaked instead.
            self.fmu = None
            return
        if terminate:
            try:
                self.fmu.terminate()
            except Exception:
                pass
        try:
            self.fmu.freeInstance()
        except Exception:
            pass
        self.fmu = None

    # ------------------------------------------------------------ calls
    def call(self, what, fn, *args, t: float = float("nan"), **kw):
        """Call an fmpy wrapper; turn any failure into SimulationFailure naming this FMU
        (a message logged with status Error or Fatal during the call is one too)."""
        try:
            out = fn(*args, **kw)
        except Exception as exc:
            if getattr(exc, "status", self.api.OK) >= self.api.FATAL:
                self.fatal = True
            self.logged_errors.value = 0
            raise SimulationFailure(self.name, t, what, self._detail(str(exc))) from None
        self.check_log(what, t)
        return out

    def check_log(self, what: str, t: float, status: int | None = None):
        """SimulationFailure when the FMU logged an Error or Fatal message during the call
        ``what`` (which returned ``status``, or raised nothing)."""
        if self.logged_errors.value:
            self.logged_errors.value = 0
            said = "" if status is None else f"returned {self.api.status_name(status)} but "
            raise SimulationFailure(self.name, t, what, self._detail(
                f"{said}logged a message with status Error (a failed call, whatever it "
                f"returned)"))

    def _detail(self, base: str) -> str:
        errs = ([m for s, m in self.messages if s >= self.api.ERROR]
                or [m for _, m in self.messages])
        return base + (f" | FMU log: {errs[-1].strip()}" if errs else "")

    def check(self, status: int, what: str, t: float):
        if status > self.api.WARNING:
            if status >= self.api.FATAL:
                self.fatal = True
            self.logged_errors.value = 0
            raise SimulationFailure(self.name, t, what, self._detail(
                f"returned {self.api.status_name(status)}"))
        self.check_log(what, t, status)

    # ------------------------------------------------------------ hot path
    def raw_ok(self) -> bool:
        """True when the compiled stepping loop may drive this slave with the raw FMI
        calls of :meth:`_hot_calls` (a plain co-simulation FMU; see cosim/stepper.py)."""
        return type(self)._hot_calls is Slave._hot_calls and type(self).step is Slave.step

    def bind(self, inputs: list[str], outputs: list[str], n_connected: int | None = None):
        """Prepare ctypes buffers for the given inputs and outputs (Real / Float64 only).

        The first ``n_connected`` outputs (default: all) are read at every step
        (:meth:`pull`); the others only when recording (:meth:`pull_extra`).
        """
        for n in inputs + outputs:
            if self.types[n] != "Real":
                raise ConfigurationError(f"FMU '{self.name}': {n} is {self.vars[n].type}; only "
                                         f"Real (Float64) signals can be connected or recorded")
        self.in_names, self.out_names = list(inputs), list(outputs)
        self.n_in, self.n_out = len(inputs), len(outputs)
        self.n_conn = self.n_out if n_connected is None else n_connected
        self.in_vr = (ctypes.c_uint * max(1, self.n_in))(
            *[self.vars[n].valueReference for n in inputs])
        self.out_vr = (ctypes.c_uint * max(1, self.n_out))(
            *[self.vars[n].valueReference for n in outputs])
        self.in_buf = (ctypes.c_double * max(1, self.n_in))()
        self.out_buf = (ctypes.c_double * max(1, self.n_out))()
        # pointers into the same arrays, past the connected outputs (arrays stay referenced)
        self._extra = (
            ctypes.cast(ctypes.addressof(self.out_vr) + self.n_conn * ctypes.sizeof(ctypes.c_uint),
                        ctypes.POINTER(ctypes.c_uint)),
            ctypes.cast(ctypes.addressof(self.out_buf)
                        + self.n_conn * ctypes.sizeof(ctypes.c_double),
                        ctypes.POINTER(ctypes.c_double)))
        self._push, self._pull, self._pull_extra, self._do_step = self._hot_calls()

    def _hot_calls(self):
        """(push, pull, pull_extra, step(t, h)) over the bound buffers, each returning the
        FMI status (:meth:`orchestrator.cosim.fmi.FmiApi.hot_calls`)."""
        return self.api.hot_calls(self.fmu, self.in_vr, self.n_in, self.in_buf, self.out_vr,
                                  self.n_conn, self.out_buf, self._extra[0],
                                  self.n_out - self.n_conn, self._extra[1])

    def push(self, t):
        if self.n_in:
            self.check(self._push(), self.api.SET_REAL, t)

    def pull(self, t):
        """Read the connected outputs."""
        if self.n_conn:
            self.check(self._pull(), self.api.GET_REAL, t)

    def pull_extra(self, t):
        """Read the outputs that are only recorded."""
        if self.n_out - self.n_conn:
            self.check(self._pull_extra(), self.api.GET_REAL, t)

    def step(self, t, h):
        try:
            status = self._do_step(t, h)
        except Exception as exc:
            self.logged_errors.value = 0
            raise SimulationFailure(self.name, t, "doStep", self._detail(str(exc))) from None
        self.check(status, "doStep", t)


def bound_columns(record: list[str], bounds: dict) -> list[tuple[int, float, str]]:
    """(column index, limit, name) of each bound over the recorded names."""
    return [(record.index(b), float(lim), b) for b, lim in bounds.items()]


def row_failure(row, t: float, record: list[str], bound_cols) -> SimulationFailure | None:
    """The rule that stops a run at a recorded sample (the master's, and judge()'s for
    other tools): a non-finite value is a failure of the FMU that produced it, a value
    past its bound is a divergence. None: the sample is fine."""
    if not np.all(np.isfinite(row)):
        bad = [record[j] for j in np.flatnonzero(~np.isfinite(row))]
        return SimulationFailure(bad[0].split(".")[0], t, "getReal",
                                 f"non-finite value of {', '.join(bad)}")
    for j, lim, name in bound_cols:
        if abs(row[j]) > lim:
            exc = Divergence(name.split(".")[0], t, "divergence check",
                             f"|{name}| = {abs(row[j]):.4g} exceeds the bound {lim:g}")
            exc.diverged = dict(time=t, variable=name, value=float(row[j]), bound=lim)
            return exc
    return None


def judge(result: Result, bounds: dict, expected_rows: int | None = None) -> Result:
    """Apply the master's stopping rule (:func:`row_failure`) to a result another tool
    recorded, whatever the tool said: the first bad sample ends the result (kept, like the
    master keeps the sample it stopped at), which becomes incomplete, failed or diverged.
    ``expected_rows``: fewer rows than that (and no other reason) is incomplete too.
    Modifies and returns ``result``."""
    names = list(result.data)
    missing = [b for b in bounds if b not in result.data]
    if missing:
        raise ConfigurationError(f"cannot judge the result: bound(s) on {', '.join(missing)} "
                                 f"which are not recorded")
    bcols = bound_columns(names, bounds)
    n = len(result.time)
    arr = (np.column_stack([np.asarray(result.data[k], dtype=float) for k in names])
           if names and n else np.zeros((n, len(names))))
    bad = ~np.all(np.isfinite(arr), axis=1) if n else np.zeros(0, bool)
    for j, lim, _ in bcols:
        with np.errstate(invalid="ignore"):
            bad |= np.abs(arr[:, j]) > lim
    hits = np.flatnonzero(bad)
    if hits.size:
        k = int(hits[0])
        exc = row_failure(arr[k], float(result.time[k]), names, bcols)
        tool_said = result.error
        result.time = result.time[:k + 1]
        result.data = {c: np.asarray(v)[:k + 1] for c, v in result.data.items()}
        result.complete = False
        result.stop_reason = None
        result.diverged = getattr(exc, "diverged", None)
        result.error = str(exc) + (f" (the tool itself reported: {tool_said})"
                                   if tool_said else "")
    elif expected_rows is not None and n < expected_rows and result.complete:
        result.complete = False
        result.error = (f"the tool recorded {n} samples, expected {expected_rows}"
                        + (f" (last at t = {result.time[-1]:.6g} s)" if n else ""))
    return result


class _Done(Exception):
    """Internal: the loop ended early (carries rows recorded, time and the reason)."""

    def __init__(self, k_rec, t, exc):
        self.k_rec, self.t, self.exc = k_rec, t, exc


def default_connections(slaves: list[Slave]) -> list[Connection]:
    """Connect every output to every input of equal name in another FMU."""
    cons = []
    for a in slaves:
        outs = {n for n, v in a.vars.items() if v.causality == "output"}
        for b in slaves:
            if b is a:
                continue
            for n, v in b.vars.items():
                if v.causality == "input" and n in outs:
                    cons.append(Connection(a.name, n, b.name, n))
    return cons


def check_connections(slaves: list[Slave], connections: list[Connection]):
    """Raise ConfigurationError listing every bad connection (unknown, causality, type)."""
    by_name = {s.name: s for s in slaves}
    problems = []
    seen_dst = {}
    for c in connections:
        errs = []
        for role, fmu, var, want in (("source", c.src, c.src_var, "output"),
                                     ("destination", c.dst, c.dst_var, "input")):
            s = by_name.get(fmu)
            if s is None:
                errs.append(f"unknown {role} FMU '{fmu}'")
                continue
            v = s.vars.get(var)
            if v is None:
                errs.append(f"{role} variable '{var}' does not exist in FMU '{fmu}'")
            elif v.causality != want:
                errs.append(f"{role} {fmu}.{var} has causality {v.causality}, expected {want}")
        if not errs:
            src, dst = by_name[c.src], by_name[c.dst]
            ts, td = src.types[c.src_var], dst.types[c.dst_var]
            if ts != td:
                errs.append(f"type mismatch {src.vars[c.src_var].type} -> "
                            f"{dst.vars[c.dst_var].type}")
            elif ts != "Real":
                errs.append(f"only Real (Float64) connections are supported, got "
                            f"{src.vars[c.src_var].type}")
        key = (c.dst, c.dst_var)
        if key in seen_dst:
            errs.append(f"input already driven by {seen_dst[key]}")
        seen_dst[key] = str(c)
        if errs:
            problems.append(f"  {c}: " + "; ".join(errs))
    if problems:
        raise ConfigurationError("invalid connection(s):\n" + "\n".join(problems))


class Master:
    """Fixed-step co-simulation of several FMUs.

    ``compiled_loop`` (default True): make the steps between two recording points in the
    compiled loop of :mod:`orchestrator.cosim.stepper` when it is available (same calls,
    same results); False always runs the Python loop. After a run, ``ran_compiled`` says
    which one ran.
    """

    ALGORITHMS = ("gauss-seidel", "jacobi")
    compiled_loop = True
    ran_compiled = False

    def __init__(self, slaves: list[Slave], connections: list[Connection] | None = None,
                 algorithm: str = "gauss-seidel", base_step: float = 1e-3,
                 order: list[str] | None = None):
        if algorithm not in self.ALGORITHMS:
            raise ConfigurationError(f"algorithm must be one of {self.ALGORITHMS}, got "
                                     f"{algorithm!r}")
        if not (base_step > 0 and np.isfinite(base_step)):
            raise ConfigurationError(f"base step must be > 0 s, got {base_step!r}")
        names = [s.name for s in slaves]
        if len(set(names)) != len(names):
            raise ConfigurationError(f"FMU instance names must be unique, got {names}")
        self.slaves = slaves
        self.by_name = {s.name: s for s in slaves}
        self.connections = default_connections(slaves) if connections is None else list(connections)
        check_connections(slaves, self.connections)
        self.algorithm = algorithm
        self.h = float(base_step)
        if order is None:
            order = [s.name for s in slaves if s.feedthrough] + \
                    [s.name for s in slaves if not s.feedthrough]
        if sorted(order) != sorted(names):
            raise ConfigurationError(f"order must list each FMU once, got {order} for {names}")
        self.order = [self.by_name[n] for n in order]

    def run(self, stop_time: float, start_time: float = 0.0, output_interval: float | None = None,
            record: list[str] | None = None, bounds: dict | None = None,
            logging_on: bool = False, wall_time_limit: float | None = None,
            max_record_bytes: int = MAX_RECORD_BYTES, progress=None) -> Result:
        """Run from start_time to stop_time; never raises for failures inside FMUs.

        ``record``: 'fmu.var' names of Real outputs/inputs to record (default: every output of
        every FMU). ``bounds``: {'fmu.var': limit}; |value| > limit at a recorded point stops
        the run as diverged. ``wall_time_limit`` [s]: stop (status 'timeout') at the first
        step boundary after that much wall time. SIGINT stops the run between steps
        (status 'interrupted', see :data:`INTERRUPT`). ``progress(t)``, if given, is called
        with the time of each recorded sample. ConfigurationError (nothing run) for
        bad times or a recording buffer above ``max_record_bytes``.
        """
        values.finite_time(stop_time, "stop time")
        values.finite_time(start_time, "start time", minimum=None)
        if output_interval is not None:
            values.finite_time(output_interval, "output interval", positive=True)
        if wall_time_limit is not None:
            values.finite_time(wall_time_limit, "wall-time limit", positive=True)
        h = self.h
        n_total = (stop_time - start_time) / h
        N = int(round(n_total))
        if N < 1 or abs(N - n_total) > 1e-9 * max(1.0, n_total):
            raise ConfigurationError(f"stop time - start time = {stop_time - start_time} s is not "
                                     f"a positive multiple of the base step {h} s")
        for s in self.slaves:
            if N % s.step_multiple:
                raise ConfigurationError(f"FMU '{s.name}': {N} base steps is not a multiple of its "
                                         f"step multiple {s.step_multiple}")
        every = 1 if output_interval is None else output_interval / h
        if output_interval is not None and (round(every) < 1 or abs(round(every) - every) > 1e-9):
            raise ConfigurationError(f"output interval {output_interval} s must be a multiple of "
                                     f"the base step {h} s")
        every = int(round(every))

        if record is None:
            record = [f"{s.name}.{n}" for s in self.slaves for n, v in s.vars.items()
                      if v.causality == "output" and s.types[n] == "Real"]
        rec = []
        for r in record:
            fmu, _, var = r.partition(".")
            s = self.by_name.get(fmu)
            if s is None or var not in s.vars:
                known = [f"{x.name}.{n}" for x in self.slaves for n in x.vars]
                raise ConfigurationError(f"cannot record '{r}': no such FMU variable"
                                         f"{did_you_mean(r, known)}")
            rec.append((s, var))
        bounds = dict(bounds or {})
        for b in bounds:
            if b not in record:
                raise ConfigurationError(f"bound on '{b}' which is not recorded")

        n_rec = N // every + 1
        check_record_size(n_rec, len(rec), max_record_bytes,
                          "record less often (output interval) or fewer signals")
        t_wall = _time.perf_counter()
        deadline = None if wall_time_limit is None else t_wall + wall_time_limit
        buf = np.full((n_rec, len(rec)), np.nan)
        times = start_time + h * every * np.arange(n_rec)
        k_rec = 0
        error = None
        diverged = None
        stop_reason = None
        flag = INTERRUPT
        completed = False
        self._stepping_from = None
        self.ran_compiled = False
        with INTERRUPT:
            try:
                k_rec, _ = self._loop(N, h, start_time, stop_time, every, rec, record, bounds,
                                      buf, logging_on, flag, deadline, progress)
                completed = True
            except _Done as done:
                k_rec, exc = done.k_rec, done.exc
                error = str(exc)
                diverged = getattr(exc, "diverged", None)
                if isinstance(exc, Stopped):
                    stop_reason = exc.reason
            finally:
                t_end = (_time.perf_counter(), _time.thread_time())
                for s in self.slaves:
                    s.terminate(keep=completed)
        wall = _time.perf_counter() - t_wall
        t0 = self._stepping_from or t_end
        timing = {"stepping": t_end[0] - t0[0], "stepping_cpu": t_end[1] - t0[1]}
        data = {r: buf[:k_rec, j].copy() for j, r in enumerate(record)}
        units = {r: (s.vars[v].unit or "") for r, (s, v) in zip(record, rec)}
        return Result(time=times[:k_rec], data=data, units=units, complete=error is None,
                      error=error, diverged=diverged, wall_time=wall, stop_reason=stop_reason,
                      timing=timing,
                      meta=self.describe(stop_time=stop_time, start_time=start_time,
                                         output_interval=h * every,
                                         stepping_loop="compiled" if self.ran_compiled
                                         else "python"))

    def _loop(self, N, h, start_time, stop_time, every, rec, record, bounds, buf, logging_on,
              flag, deadline, progress=None):
        """The stepping loop; returns (rows recorded, last time) or raises _Done."""
        k_rec = 0
        t = start_time
        try:
            if flag.requested:
                raise Interrupted(t, f"{INTERRUPT.name} before the run started")
            for s in self.slaves:
                s.instantiate(start_time, stop_time, logging_on)
            for s in self.slaves:
                s.initialize(start_time)
            rec_cols, bound_cols = self._bind(rec, record, bounds)
            gs = self.algorithm == "gauss-seidel"
            # after a step, a feedthrough FMU with inputs is read again after its next feed (GS)
            pull_after_step = {s.name: not (gs and s.feedthrough and self._feeds[s.name])
                               for s in self.slaves}
            for s in self.slaves:
                s.pull(t)
                s.pull_extra(t)
            # the compiled loop makes the steps between two checks below (cosim/stepper.py)
            fast = None if not self.compiled_loop else stepper.plan(
                self.order, start_time, h, gs, self._feeds, pull_after_step, flag.c_count)
            self.ran_compiled = fast is not None
            # without a progress callback (called at each sample) it records the samples too
            crec = None if fast is None or progress is not None else fast.recorder(
                buf, rec_cols, bound_cols, every, self._extra)
            self._stepping_from = (_time.perf_counter(), _time.thread_time())
            n = 0
            while True:
                t = start_time + n * h
                due = [s for s in self.order if n % s.step_multiple == 0]
                if fast is None or n == 0:      # else the compiled loop has fed them
                    for s in due:
                        # initial exchange: always consistent; later: GS refreshes, Jacobi
                        # delays
                        self._feed(s, t, refresh=gs or n == 0)
                if n % every == 0 and (crec is None or n == 0):   # else recorded in C
                    # also at t0: after the initial exchange, like the connected outputs
                    # (before it, a feedthrough FMU's recorded-only outputs are stale)
                    for s in self._extra:
                        s.pull_extra(t)
                    row = buf[k_rec]
                    for j, (src, idx) in enumerate(rec_cols):
                        row[j] = src[idx]
                    k_rec += 1
                    exc = row_failure(row, t, record, bound_cols)
                    if exc is not None:
                        raise exc
                    if progress is not None:
                        progress(t)
                if n == N:
                    break
                # stop requests are honoured here, between steps, never inside an FMU call
                if flag.count:
                    raise Interrupted(t, stop_text())
                if deadline is not None and not n & 63 and _time.perf_counter() > deadline:
                    raise TimedOut(t, "the wall-time limit was reached; the samples up to "
                                      "here are kept")
                if fast is not None:
                    # up to the next deadline check or the end (without a recorder: the next
                    # recording point); the same calls as below, step by step, the feeds of
                    # n_stop and with a recorder the samples up to it
                    n_stop = min((n | 63) + 1, N)
                    if crec is None:
                        n_stop = min(n_stop, n - n % every + every)
                    else:
                        crec.k = k_rec
                    failed = fast.advance(n, n_stop, crec)
                    if crec is not None:
                        k_rec = crec.k
                    if failed is not None:
                        t = failed.t
                        if failed.code == stepper.ROW:      # the last sample fails
                            raise row_failure(buf[k_rec - 1], t, record, bound_cols)
                        self._compiled_failure(failed)
                    n = n_stop
                    continue
                for s in due:
                    s.step(t, s.step_multiple * h)
                for s in due:
                    if pull_after_step[s.name]:
                        s.pull(t + s.step_multiple * h)
                n += 1
        except SimulationFailure as exc:
            raise _Done(k_rec, t, exc) from None
        return k_rec, t

    def _compiled_failure(self, f):
        """Raise what the Python loop raises for the failure the compiled loop reports."""
        if f.code == stepper.STOP:
            raise Interrupted(f.t, stop_text())
        s = self.order[f.slave]
        if f.code == stepper.SET:
            try:
                s.check(f.status, s.api.SET_REAL, f.t)
            except SimulationFailure:
                self._blame_source(s, f.t)
                raise
        elif f.code == stepper.GET:
            s.check(f.status, s.api.GET_REAL, f.t)
        elif f.code == stepper.STEP:
            s.check(f.status, "doStep", f.t)
        elif f.code == stepper.TERMINATE:
            raise SimulationFailure(s.name, f.t, "doStep",
                                    s._detail(s.api.terminate_message(f.status)))
        raise AssertionError(f"compiled loop: code {f.code}, status {f.status} of {s.name} "
                             f"at t = {f.t} is not a failure")

    # ------------------------------------------------------------ internals
    def _bind(self, rec, record, bounds):
        ins = {s.name: [] for s in self.slaves}
        outs = {s.name: [] for s in self.slaves}
        for c in self.connections:
            ins[c.dst].append(c)
            if c.src_var not in outs[c.src]:
                outs[c.src].append(c.src_var)
        n_conn = {k: len(v) for k, v in outs.items()}
        for s, var in rec:
            if s.vars[var].causality == "output" and var not in outs[s.name]:
                outs[s.name].append(var)
        if self.algorithm == "jacobi":
            # one consistent instant per recorded row: a feedthrough FMU's outputs change
            # when its inputs are set, and Jacobi sets them before the sample is taken, so
            # its recorded-only outputs are read with the connected ones, after its step
            # (the values it sent), not after the next feed (docs/design.md, section 5)
            for s in self.slaves:
                if s.feedthrough:
                    n_conn[s.name] = len(outs[s.name])
        for s in self.slaves:
            s.bind([c.dst_var for c in ins[s.name]], outs[s.name], n_conn[s.name])
        # per destination: (source buffer, source index) per input, in input order
        self._feeds = {}
        self._sources = {}
        for s in self.slaves:
            self._feeds[s.name] = [(self.by_name[c.src].out_buf,
                                    self.by_name[c.src].out_names.index(c.src_var))
                                   for c in ins[s.name]]
            self._sources[s.name] = ins[s.name]
        self._extra = [s for s in self.slaves if s.n_out > s.n_conn]
        rec_cols = []
        for s, var in rec:
            if var in s.out_names:
                rec_cols.append((s.out_buf, s.out_names.index(var)))
            elif var in s.in_names:
                rec_cols.append((s.in_buf, s.in_names.index(var)))
            else:
                raise ConfigurationError(f"cannot record {s.name}.{var}: record outputs or "
                                         f"connected inputs")
        return rec_cols, bound_columns(record, bounds)

    def _feed(self, s: Slave, t: float, refresh: bool = True):
        groups = self._feeds[s.name]
        if not groups:
            return
        buf = s.in_buf
        for i, (src, j) in enumerate(groups):
            buf[i] = src[j]
        try:
            s.push(t)
        except SimulationFailure:
            self._blame_source(s, t)
            raise
        if refresh and s.feedthrough:
            s.pull(t)

    def _blame_source(self, s: Slave, t: float):
        """After setting s's inputs failed: name the FMU that produced a non-finite value
        rather than its victim (raises), if one did."""
        buf = s.in_buf
        for i, c in enumerate(self._sources[s.name]):
            if not math.isfinite(buf[i]):
                raise SimulationFailure(c.src, t, "getReal", f"non-finite value of "
                                        f"{c.src}.{c.src_var} ({buf[i]}), passed to "
                                        f"{c.dst}.{c.dst_var}") from None

    def describe(self, **extra) -> dict:
        return dict(
            algorithm=self.algorithm, base_step=self.h,
            fmus={s.name: dict(path=str(s.path), sha256=s.sha256,
                               step=s.step_multiple * self.h, parameters=s.parameters,
                               **s.info())
                  for s in self.slaves},
            connections=[str(c) for c in self.connections],
            order=[s.name for s in self.order], **extra)
