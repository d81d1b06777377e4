"""The FMI-version specifics of the master, in one place (docs/design.md, section 12).

:class:`orchestrator.cosim.master.Slave` drives an FMI 2.0 or an FMI 3.0 co-simulation
FMU through fmpy (``FMU2Slave`` / ``FMU3Slave``); everything that differs between the two
versions is an :class:`FmiApi` here, chosen from the modelDescription's ``fmiVersion``
(:func:`api_for`). The rest of the orchestrator is version-agnostic:

* status values are the version's named constants (``api.OK`` ... ``api.FATAL``, fmpy's
  ``fmi2*`` / ``fmi3*`` values) and are named in messages as ``fmi2Error`` / ``fmi3Error``;
* variable types are compared as the canonical names of :data:`CANONICAL` ("Real" for
  FMI 2.0 Real and FMI 3.0 Float64, "Integer", "Enumeration", "Boolean", "String"), so an
  FMI 3.0 output can feed an FMI 2.0 input (mixed loops);
* the life cycle maps onto the version's calls: FMI 2.0 ``fmi2Instantiate`` +
  ``fmi2SetupExperiment`` then ``fmi2EnterInitializationMode``; FMI 3.0
  ``fmi3InstantiateCoSimulation`` (no event mode, no early return) then
  ``fmi3EnterInitializationMode(startTime, stopTime)``;
* the hot path (:meth:`FmiApi.hot_calls`) calls the raw ctypes functions
  (``fmi2SetReal``/``fmi2GetReal``/``fmi2DoStep`` or ``fmi3SetFloat64``/``fmi3GetFloat64``/
  ``fmi3DoStep``) with buffers bound once; each returns the FMI status.

FMI 3.0's ``fmi3DoStep`` also reports ``terminateSimulation``: a step that returns OK or
Warning with it set stops the run like a failed step (FMI 2.0 has no such flag on a
successful step). ``earlyReturn`` and ``eventHandlingNeeded`` cannot occur: the master
instantiates with ``earlyReturnAllowed`` and ``eventModeUsed`` false.
"""
from __future__ import annotations

import ctypes

from fmpy import fmi2, fmi3

from orchestrator.errors import ConfigurationError

# fmpy's type names of both versions -> the orchestrator's canonical names
CANONICAL = {
    "Real": "Real", "Float64": "Real",
    "Integer": "Integer", "Int8": "Integer", "UInt8": "Integer", "Int16": "Integer",
    "UInt16": "Integer", "Int32": "Integer", "UInt32": "Integer", "Int64": "Integer",
    "UInt64": "Integer",
    "Enumeration": "Enumeration", "Boolean": "Boolean", "String": "String",
}


def canonical_type(fmpy_type: str) -> str:
    """'Real' for FMI 2.0 Real and FMI 3.0 Float64, ... (:data:`CANONICAL`); other FMI 3.0
    types (Float32, Binary, Clock) keep their own name and cannot be connected."""
    return CANONICAL.get(fmpy_type, fmpy_type)


class FmiApi:
    """What one FMI version's co-simulation interface looks like through fmpy."""

    version = ""
    prefix = ""
    OK = WARNING = DISCARD = ERROR = FATAL = 0
    SET_REAL = GET_REAL = ""          # the call names used in messages
    SETTERS: dict = {}                # fmpy type name -> fmpy setter method

    def __deepcopy__(self, memo):     # a singleton: Slave clones share it (sweep workers)
        return self

    def status_name(self, status: int) -> str:
        names = {self.OK: "OK", self.WARNING: "Warning", self.DISCARD: "Discard",
                 self.ERROR: "Error", self.FATAL: "Fatal"}
        return f"{self.prefix}{names.get(status, status)}"

    def setter(self, fmpy_type: str) -> str | None:
        """The fmpy method that sets a parameter of this type (None: not supported)."""
        return self.SETTERS.get(fmpy_type)

    RAW = ("", "", "")                # the hot path's set, get and doStep function names
    RAW_VERSION = 0                   # the version code of orchestrator/cosim/_stepper.c

    def raw_functions(self, fmu) -> tuple[int, int, int, int]:
        """(version code, addresses of the set, get and doStep functions) of an instance,
        for the compiled stepping loop (:mod:`orchestrator.cosim.stepper`)."""
        f = fmu._functions
        return (self.RAW_VERSION,
                *(ctypes.cast(f[name], ctypes.c_void_p).value for name in self.RAW))


class _Fmi2(FmiApi):
    version = "2.0"
    prefix = "fmi2"
    OK, WARNING, DISCARD, ERROR, FATAL = (fmi2.fmi2OK, fmi2.fmi2Warning, fmi2.fmi2Discard,
                                          fmi2.fmi2Error, fmi2.fmi2Fatal)
    PENDING = fmi2.fmi2Pending
    SET_REAL, GET_REAL = "setReal", "getReal"
    RAW, RAW_VERSION = ("fmi2SetReal", "fmi2GetReal", "fmi2DoStep"), 2
    SETTERS = {"Real": "setReal", "Integer": "setInteger", "Enumeration": "setInteger",
               "Boolean": "setBoolean"}

    def status_name(self, status):
        return "fmi2Pending" if status == self.PENDING else super().status_name(status)

    def open(self, md, folder, name):
        return fmi2.FMU2Slave(guid=md.guid, unzipDirectory=folder,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)

    def instantiate(self, slave, logging_on):
        """Instantiate (calloc/free and a logger into ``slave.messages``)."""
        def _log(env, instance, status, category, message):
            slave.log(status, message)

        cb = fmi2.fmi2CallbackFunctions()
        cb.logger = fmi2.fmi2CallbackLoggerTYPE(_log)
        cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(_calloc)
        cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(_free)
        slave.keep_alive = cb
        # loggingOn always: pythonfmu 0.7.0 forwards no message with it off, not even an
        # error it logged while returning fmi2OK (without the project's status shim), and such
        # an error must fail the call (Slave.check_log). The master keeps what is logged.
        slave.call("instantiate", slave.fmu.instantiate, callbacks=cb, loggingOn=True)

    def setup_experiment(self, slave, start_time, stop_time):
        """fmi2SetupExperiment (after instantiate, and again after a reset)."""
        slave.call("setupExperiment", slave.fmu.setupExperiment, startTime=start_time,
                   stopTime=stop_time)

    def enter_initialization(self, slave, t, stop_time):
        slave.call("enterInitializationMode", slave.fmu.enterInitializationMode, t=t)

    def hot_calls(self, fmu, in_vr, n_in, in_buf, out_vr, n_conn, out_buf, ex_vr, n_ex, ex_buf):
        """(push, pull, pull_extra, step(t, h)): raw calls returning the FMI status."""
        f, c = fmu._functions, fmu.component
        set_real, get_real, do_step = f["fmi2SetReal"], f["fmi2GetReal"], f["fmi2DoStep"]
        return (lambda: set_real(c, in_vr, n_in, in_buf),
                lambda: get_real(c, out_vr, n_conn, out_buf),
                lambda: get_real(c, ex_vr, n_ex, ex_buf),
                lambda t, h: do_step(c, t, h, 1))


class _Fmi3(FmiApi):
    version = "3.0"
    prefix = "fmi3"
    OK, WARNING, DISCARD, ERROR, FATAL = (fmi3.fmi3OK, fmi3.fmi3Warning, fmi3.fmi3Discard,
                                          fmi3.fmi3Error, fmi3.fmi3Fatal)
    SET_REAL, GET_REAL = "setFloat64", "getFloat64"
    RAW, RAW_VERSION = ("fmi3SetFloat64", "fmi3GetFloat64", "fmi3DoStep"), 3
    SETTERS = {"Float64": "setFloat64", "Float32": "setFloat32", "Int8": "setInt8",
               "UInt8": "setUInt8", "Int16": "setInt16", "UInt16": "setUInt16",
               "Int32": "setInt32", "UInt32": "setUInt32", "Int64": "setInt64",
               "UInt64": "setUInt64", "Enumeration": "setInt64", "Boolean": "setBoolean"}

    def open(self, md, folder, name):
        return fmi3.FMU3Slave(guid=md.guid, unzipDirectory=folder,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)

    def instantiate(self, slave, logging_on):
        """fmi3InstantiateCoSimulation with a logger into ``slave.messages`` (no event mode,
        no early return, no intermediate update)."""
        def _log(env, status, category, message):
            slave.log(status, message)

        slave.call("instantiate", slave.fmu.instantiate, loggingOn=logging_on, logMessage=_log)

    def setup_experiment(self, slave, start_time, stop_time):
        """FMI 3.0 has no setupExperiment: the start and stop time go to
        enterInitializationMode (:meth:`enter_initialization`)."""

    def enter_initialization(self, slave, t, stop_time):
        slave.call("enterInitializationMode", slave.fmu.enterInitializationMode, startTime=t,
                   stopTime=stop_time, t=t)

    def hot_calls(self, fmu, in_vr, n_in, in_buf, out_vr, n_conn, out_buf, ex_vr, n_ex, ex_buf):
        f, c = fmu._functions, fmu.component
        set_f, get_f, do_step = f["fmi3SetFloat64"], f["fmi3GetFloat64"], f["fmi3DoStep"]
        flags = [fmi3.fmi3Boolean() for _ in range(3)]
        event, term, early = (ctypes.byref(x) for x in flags)
        last = fmi3.fmi3Float64()
        last_ref = ctypes.byref(last)
        terminate = flags[1]
        warning = self.WARNING

        def step(t, h):
            status = do_step(c, t, h, True, event, term, early, last_ref)
            if terminate.value and status <= warning:
                raise RuntimeError(self.terminate_message(status))
            return status

        return (lambda: set_f(c, in_vr, n_in, in_buf, n_in),
                lambda: get_f(c, out_vr, n_conn, out_buf, n_conn),
                lambda: get_f(c, ex_vr, n_ex, ex_buf, n_ex),
                step)

    def terminate_message(self, status: int) -> str:
        """Why a step that returned ``status`` with terminateSimulation set stops the run."""
        return (f"fmi3DoStep returned {self.status_name(status)} with terminateSimulation = "
                f"true (the FMU asks to stop)")


class _Fmi3ModelExchange(_Fmi3):
    """FMI 3.0 through fmpy's FMU3Model (the Model Exchange interface; the loop that drives it
    is :mod:`orchestrator.cosim.me_loop`)."""

    def open(self, md, folder, name):
        return fmi3.FMU3Model(guid=md.guid, unzipDirectory=folder,
                              modelIdentifier=md.modelExchange.modelIdentifier, instanceName=name)


FMI2, FMI3, FMI3_ME = _Fmi2(), _Fmi3(), _Fmi3ModelExchange()
APIS = {FMI2.version: FMI2, FMI3.version: FMI3}


def api_for(md, what: str) -> FmiApi:
    """The :class:`FmiApi` of a co-simulation FMU's modelDescription, or ConfigurationError
    (``what`` names the FMU) for another FMI version or an FMU without co-simulation."""
    api = APIS.get(md.fmiVersion)
    if api is None:
        raise ConfigurationError(f"{what} is an FMI {md.fmiVersion} FMU; the master runs FMI "
                                 f"2.0 and FMI 3.0 co-simulation FMUs")
    if md.coSimulation is None:
        kinds = " and ".join(k for k, x in (("Model Exchange", md.modelExchange),
                                            ("Scheduled Execution",
                                             getattr(md, "scheduledExecution", None))) if x)
        raise ConfigurationError(f"{what} is an FMI {md.fmiVersion} {kinds or 'FMU'} without "
                                 f"co-simulation; the master runs co-simulation FMUs"
                                 + (" (a Model Exchange plant runs with --plant-interface me)"
                                    if md.modelExchange is not None else ""))
    return api


def binary_folder(md) -> str:
    """The archive folder of this platform's binaries: ``binaries/linux64`` (FMI 2.0) or
    ``binaries/x86_64-linux`` (FMI 3.0's platform tuple)."""
    from fmpy import platform, platform_tuple

    return f"binaries/{platform_tuple if md.fmiVersion.startswith('3') else platform}"


_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


def _calloc(n, size):
    return _libc.calloc(n, size)


def _free(ptr):
    _libc.free(ptr)
