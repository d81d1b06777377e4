"""The master's stepping loop in C, optional, with the Python loop as its fallback
(docs/design.md, section 13).

Between two recording points the master (:meth:`orchestrator.cosim.master.Master._loop`)
makes six FMI calls per step of the paper's loop; through ctypes from Python they cost more
than the controller's network. :func:`plan` hands the same calls, over the same ctypes
buffers, to ``sr_advance`` in ``_stepper.c``, called once per chunk of steps. It is
compiled on first use into the kernel cache (``fmu_plant.native``: the same folder, the
same compile flags, named by the SHA-256 of source, command, compiler and Python).

The GIL: when every FMU of the run is a PythonFMU one (its modelDescription's
``generationTool``), the loop is called through :class:`ctypes.PyDLL` and keeps the GIL, so
the FMUs' Python runs without taking it over at each call; their Python hands it to other
threads at the interpreter's switch interval, as it does inside any FMU call. With any other
FMU (compiled code that may run long without Python) it is called through
:class:`ctypes.CDLL`, which releases the GIL for the chunk, as fmpy's calls do in the Python
loop: other threads of the process (a Dask worker's event loop) keep running.

The Python loop runs instead whenever the C loop cannot: no C compiler, a failed compile or
load, ``SPACEROBOT_PURE_PYTHON=1``, or an FMU that is not a plain co-simulation slave (the
Model Exchange plant's own integrator). Both make the same calls with the same arguments in
the same order, so they give the same results (``tests/test_master.py`` compares them).
"""
from __future__ import annotations

import ctypes
import sys
from pathlib import Path

from fmu_runtime import native

SOURCE = Path(__file__).with_name("_stepper.c")

# the codes of sr_advance
OK, SET, GET, STEP, TERMINATE, STOP, ROW, FULL = range(8)


class SlaveC(ctypes.Structure):
    """``sr_slave`` of _stepper.c (same fields, same order)."""
    _fields_ = [("version", ctypes.c_int), ("multiple", ctypes.c_int),
                ("refresh_pull", ctypes.c_int), ("pull_after_step", ctypes.c_int),
                ("instance", ctypes.c_void_p), ("set_real", ctypes.c_void_p),
                ("get_real", ctypes.c_void_p), ("do_step", ctypes.c_void_p),
                ("in_vr", ctypes.c_void_p), ("n_in", ctypes.c_size_t),
                ("in_buf", ctypes.c_void_p), ("out_vr", ctypes.c_void_p),
                ("n_conn", ctypes.c_size_t), ("out_buf", ctypes.c_void_p),
                ("feed", ctypes.c_void_p), ("warning", ctypes.c_int),
                ("ex_vr", ctypes.c_void_p), ("n_ex", ctypes.c_size_t),
                ("ex_buf", ctypes.c_void_p), ("logged", ctypes.c_void_p)]


class RecordC(ctypes.Structure):
    """``sr_record`` of _stepper.c."""
    _fields_ = [("every", ctypes.c_long), ("n_rows", ctypes.c_long), ("k", ctypes.c_long),
                ("n_cols", ctypes.c_int), ("cols", ctypes.c_void_p), ("rows", ctypes.c_void_p),
                ("n_extra", ctypes.c_int), ("extra", ctypes.c_void_p),
                ("n_bounds", ctypes.c_int), ("bound_col", ctypes.c_void_p),
                ("bound_lim", ctypes.c_void_p)]


class FailC(ctypes.Structure):
    """``sr_fail`` of _stepper.c."""
    _fields_ = [("code", ctypes.c_int), ("slave", ctypes.c_int), ("status", ctypes.c_int),
                ("t", ctypes.c_double)]


_LIB: list = []          # [the loaded library or None], once per process

_ARGTYPES = [ctypes.POINTER(SlaveC), ctypes.c_int, ctypes.c_double, ctypes.c_double,
             ctypes.c_long, ctypes.c_long, ctypes.POINTER(ctypes.c_int), ctypes.c_void_p,
             ctypes.POINTER(FailC)]


class Library:
    """``sr_advance`` twice: ``holding_gil`` (through PyDLL) and ``releasing_gil`` (CDLL)."""

    def __init__(self, path: str):
        self.holding_gil = ctypes.PyDLL(path).sr_advance
        self.releasing_gil = ctypes.CDLL(path).sr_advance
        for f in (self.holding_gil, self.releasing_gil):
            f.restype, f.argtypes = ctypes.c_int, _ARGTYPES


#: The cache's name of the compiled loop (``native.build_cached``).
CACHE_NAME = "orchestrator_stepper"


def library() -> Library | None:
    """The compiled loop, or None for the Python loop. Never raises: any problem means
    None, with one warning line on stderr saying why (once per process), as does a
    damaged cache entry that was compiled again (``native.build_cached`` verifies the
    entry's SHA-256 and the library before it is opened)."""
    if _LIB:
        return _LIB[0]
    lib = None
    if not native.disabled():
        problem = None
        try:
            built, _ = native.build_cached(SOURCE, CACHE_NAME, ("sr_advance",))
            problem = native.PROBLEMS.get(CACHE_NAME)
            if built is not None:
                lib = Library(str(built))
        except Exception as exc:  # noqa: BLE001 - an unusable loop is the fallback, never an error
            lib, problem = None, f"{type(exc).__name__}: {exc}"
        if problem is not None:
            fallback = " (the master steps in Python, same results)" if lib is None else ""
            print(f"spacerobot: warning: the compiled stepping loop: {problem}{fallback}",
                  file=sys.stderr, flush=True)
    _LIB.append(lib)
    return lib


def runs_python(slave) -> bool:
    """True for an FMU made with PythonFMU or PythonFMU3 (its calls run Python)."""
    return "pythonfmu" in (getattr(slave.md, "generationTool", None) or "").lower()


class Plan:
    """The C loop bound to one run's slaves (in stepping order) and buffers."""

    def __init__(self, lib: Library, order, start_time: float, h: float, gs: bool,
                 feeds: dict, pull_after_step: dict, stop_flag):
        self.holds_gil = all(runs_python(s) for s in order)
        self._advance = lib.holding_gil if self.holds_gil else lib.releasing_gil
        self._keep = []                 # the arrays the C structs point into
        self.slaves = (SlaveC * len(order))()
        for c, s in zip(self.slaves, order):
            raw = s.api.raw_functions(s.fmu)
            sources = feeds[s.name]
            feed = (ctypes.c_void_p * max(1, len(sources)))(
                *[ctypes.addressof(buf) + j * ctypes.sizeof(ctypes.c_double)
                  for buf, j in sources])
            self._keep.append(feed)
            c.version, c.set_real, c.get_real, c.do_step = raw
            c.multiple = s.step_multiple
            c.refresh_pull = int(gs and s.feedthrough)
            c.pull_after_step = int(pull_after_step[s.name])
            c.instance = s.fmu.component
            c.in_vr, c.n_in, c.in_buf = (ctypes.addressof(s.in_vr), len(sources),
                                         ctypes.addressof(s.in_buf))
            c.out_vr, c.n_conn, c.out_buf = (ctypes.addressof(s.out_vr), s.n_conn,
                                             ctypes.addressof(s.out_buf))
            c.feed = ctypes.addressof(feed)
            c.warning = s.api.WARNING
            c.ex_vr, c.n_ex = ctypes.cast(s._extra[0], ctypes.c_void_p), s.n_out - s.n_conn
            c.ex_buf = ctypes.cast(s._extra[1], ctypes.c_void_p)
            c.logged = ctypes.addressof(s.logged_errors)
        self.order = list(order)
        self.n_slaves = len(order)
        self.start_time, self.h = start_time, h
        self.stop = ctypes.byref(stop_flag)
        self.fail = FailC()
        self._fail_ref = ctypes.byref(self.fail)

    def recorder(self, buf, rec_cols, bound_cols, every: int, extra) -> RecordC:
        """The compiled loop's recorder: samples every ``every`` base steps into ``buf``
        (the master's C-contiguous float64 buffer), column j from ``rec_cols[j]``
        ((ctypes buffer, index)), checked against ``bound_cols`` ((column, limit, name));
        before each sample the recorded-only outputs of the ``extra`` slaves are read."""
        assert buf.flags.c_contiguous and buf.dtype == "float64"
        r = RecordC()
        cols = (ctypes.c_void_p * max(1, len(rec_cols)))(
            *[ctypes.addressof(src) + j * ctypes.sizeof(ctypes.c_double)
              for src, j in rec_cols])
        n_extra = len(extra)
        extra = (ctypes.c_int * max(1, n_extra))(*[self.order.index(s) for s in extra])
        bcol = (ctypes.c_int * max(1, len(bound_cols)))(*[j for j, _, _ in bound_cols])
        blim = (ctypes.c_double * max(1, len(bound_cols)))(*[lim for _, lim, _ in bound_cols])
        self._keep += [cols, extra, bcol, blim, buf]
        r.every, r.n_rows, r.k = every, buf.shape[0], 0
        r.n_cols, r.cols, r.rows = len(rec_cols), ctypes.addressof(cols), buf.ctypes.data
        r.n_extra, r.extra = n_extra, ctypes.addressof(extra)
        r.n_bounds, r.bound_col, r.bound_lim = (len(bound_cols), ctypes.addressof(bcol),
                                                ctypes.addressof(blim))
        return r

    def advance(self, n: int, n_stop: int, recorder: RecordC | None = None):
        """Steps n .. n_stop-1 (and the samples among them, with a recorder): None, or the
        :class:`FailC` of the first failure."""
        code = self._advance(self.slaves, self.n_slaves, self.start_time, self.h, n, n_stop,
                             self.stop, None if recorder is None else ctypes.byref(recorder),
                             self._fail_ref)
        return None if code == OK else self.fail


def plan(order, start_time, h, gs, feeds, pull_after_step, stop_flag) -> Plan | None:
    """A :class:`Plan` for these slaves, or None when the Python loop must run (no compiled
    loop, or a slave that is not a plain co-simulation FMU, see
    :meth:`orchestrator.cosim.master.Slave.raw_ok`)."""
    if not all(s.raw_ok() for s in order):
        return None
    lib = library()
    if lib is None:
        return None
    return Plan(lib, order, start_time, h, gs, feeds, pull_after_step, stop_flag)
