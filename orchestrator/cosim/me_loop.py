"""An FMI 3.0 Model Exchange FMU in the master: integrated by fmpy's CVode between samples.

:class:`ModelExchangeSlave` looks like a :class:`orchestrator.cosim.master.Slave` to the
:class:`~orchestrator.cosim.master.Master`, so a Model Exchange plant runs in the same
loop, with the same recording, stopping rule, error messages and Ctrl-C semantics as a
co-simulation plant (docs/design.md, section 12). Semantics of one sample (the controller
is sampled every communication step h, its torques held over the step: zero-order hold):

* push (the master sets the plant's inputs at t_n, after the controller read the plant's
  outputs at t_n): ``fmi3EnterEventMode`` (unless already there), ``fmi3SetFloat64`` of the
  inputs, ``fmi3UpdateDiscreteStates`` until no new discrete states are needed,
  ``fmi3EnterContinuousTimeMode``, then the solver is restarted at t_n (``CVodeReInit``:
  the input is discontinuous there);
* step (t_n -> t_n + h): fmpy's ``CVodeSolver`` (BDF, dense Newton, relative tolerance
  ``rtol``, absolute tolerance ``rtol`` times the states' nominals, maximum step h), which
  calls ``fmi3SetTime``, ``fmi3SetContinuousStates`` and
  ``fmi3GetContinuousStateDerivatives`` for each right-hand side; then the FMU gets the
  solution and the time t_n + h, and ``fmi3CompletedIntegratorStep`` is called;
* the outputs are read at t_n + h from that solution, like a co-simulation plant's after
  its doStep.

Initialisation: ``fmi3EnterInitializationMode(t0, stop)``, the parameters, ``fmi3Exit
InitializationMode`` (the FMU is then in Event Mode), the event iteration above. An FMI
status above Warning, a failed right-hand side (its FMU message is kept) or a CVode
failure stops the run like a failed doStep. FMUs with event indicators or time events are
refused: the loop has no root finding (the project's plant has neither).
"""
from __future__ import annotations

from fmpy.sundials import CVodeSolver

from orchestrator.cosim.fmi import FMI3_ME
from orchestrator.cosim.master import Slave
from orchestrator.errors import ConfigurationError, SimulationFailure

DEFAULT_RTOL = 1e-8
_MAX_EVENT_ROUNDS = 100
_MAX_SOLVER_STEPS = 100_000          # CVode's internal steps per communication step

_EVENT, _CONTINUOUS = "event", "continuous-time"


def _model_exchange_api(md, what):
    if md.modelExchange is None:
        raise ConfigurationError(f"{what} has no Model Exchange interface")
    if md.fmiVersion != FMI3_ME.version:
        raise ConfigurationError(f"{what} is an FMI {md.fmiVersion} FMU; the Model Exchange "
                                 f"loop runs FMI 3.0 Model Exchange FMUs")
    if md.numberOfEventIndicators:
        raise ConfigurationError(f"{what} has {md.numberOfEventIndicators} event indicator(s); "
                                 f"the Model Exchange loop has no root finding")
    return FMI3_ME


class _NoInput:
    """fmpy's solver calls ``input.apply(t)`` in its root function (never: no indicators)."""

    def apply(self, t):
        pass


class _Solver(CVodeSolver):
    """fmpy's CVodeSolver whose right-hand side reports a failed FMI call to CVode
    (return -1: unrecoverable) instead of raising inside a ctypes callback."""

    failure = None

    def f(self, t, y, ydot, user_data):
        try:
            super().f(t, y, ydot, user_data)
        except Exception as exc:  # noqa: BLE001 - an FMICallException; kept for the message
            self.failure = exc
            return -1
        return 0


class ModelExchangeSlave(Slave):
    """One FMI 3.0 Model Exchange instance, stepped by CVode between the master's
    communication points (semantics: module docstring)."""

    INTERFACE = "model exchange"
    _api_for = staticmethod(_model_exchange_api)

    def __init__(self, *args, rtol: float = DEFAULT_RTOL, **kw):
        super().__init__(*args, **kw)
        if not (isinstance(rtol, float) and 0.0 < rtol < 1.0):
            raise ConfigurationError(f"FMU '{self.name}': relative tolerance must be a float in "
                                     f"(0, 1), got {rtol!r}")
        self.rtol = rtol
        self.nx = self.md.numberOfContinuousStates
        self.solver = None
        self.mode = None
        self.restart = True
        self.rhs_calls = 0                # right-hand sides evaluated (cost measurements)

    def info(self) -> dict:
        return dict(super().info(), solver="CVode (fmpy.sundials, BDF)", rtol=self.rtol)

    # ------------------------------------------------------------ lifecycle
    def instantiate(self, start_time: float, stop_time: float, logging_on: bool = False):
        self.solver, self.mode, self.restart, self.rhs_calls = None, None, True, 0
        super().instantiate(start_time, stop_time, logging_on)   # FMU3Model through FMI3_ME

    def initialize(self, t: float):
        super().initialize(t)             # enter (t0, stop), parameters, exit -> Event Mode
        self.mode = _EVENT
        self._to_continuous_time(t)

    def terminate(self, keep: bool = False):
        self.solver = None                # CVodeFree before the instance goes
        super().terminate(keep=False)     # never kept: a new run needs a new solver anyway

    # ------------------------------------------------------------ modes
    def _to_continuous_time(self, t):
        """Event iteration (fmi3UpdateDiscreteStates until settled), then Continuous-Time
        Mode; the solver restarts at t before the next step."""
        for _ in range(_MAX_EVENT_ROUNDS):
            new, terminate, _, _, defined, next_time = self.call(
                "updateDiscreteStates", self.fmu.updateDiscreteStates, t=t)
            if terminate:
                raise SimulationFailure(self.name, t, "updateDiscreteStates",
                                        self._detail("the FMU asks to terminate the simulation"))
            if not new:
                break
        else:
            raise SimulationFailure(self.name, t, "updateDiscreteStates", self._detail(
                f"the event iteration did not settle in {_MAX_EVENT_ROUNDS} rounds"))
        if defined:
            raise SimulationFailure(self.name, t, "updateDiscreteStates", self._detail(
                f"the FMU announces a time event at {next_time}; the Model Exchange loop has "
                f"no time events"))
        self.call("enterContinuousTimeMode", self.fmu.enterContinuousTimeMode, t=t)
        self.mode = _CONTINUOUS
        self.restart = True

    def _start_solver(self, t, h):
        """CVode from the FMU's states at t: created at the first step (maximum step h),
        re-initialised (CVodeReInit) after every event."""
        if self.solver is None:
            m = self.fmu
            get_dx = m.getContinuousStateDerivatives

            def rhs(dx, nx):
                self.rhs_calls += 1
                return get_dx(dx, nx)

            self.solver = _Solver(
                nx=self.nx, nz=0, get_x=m.getContinuousStates, set_x=m.setContinuousStates,
                get_dx=rhs, get_z=m.getEventIndicators,
                get_nominals=m.getNominalsOfContinuousStates, set_time=m.setTime,
                input=_NoInput(), startTime=t, maxStep=h, relativeTolerance=self.rtol,
                maxNumSteps=_MAX_SOLVER_STEPS)
        else:
            self.solver.reset(t)
        self.restart = False

    # ------------------------------------------------------------ hot path
    def _hot_calls(self):
        """Set and get as for co-simulation; the step is :meth:`step` (CVode)."""
        f, c = self.fmu._functions, self.fmu.component
        set_f, get_f = f["fmi3SetFloat64"], f["fmi3GetFloat64"]
        in_vr, n_in, in_buf = self.in_vr, self.n_in, self.in_buf
        out_vr, n_conn, out_buf = self.out_vr, self.n_conn, self.out_buf
        ex_vr, n_ex, ex_buf = self._extra[0], self.n_out - self.n_conn, self._extra[1]
        return (lambda: set_f(c, in_vr, n_in, in_buf, n_in),
                lambda: get_f(c, out_vr, n_conn, out_buf, n_conn),
                lambda: get_f(c, ex_vr, n_ex, ex_buf, n_ex),
                None)

    def push(self, t):
        """New inputs at a sample: Event Mode, set them, event iteration, solver restart."""
        if self.mode != _EVENT:
            self.call("enterEventMode", self.fmu.enterEventMode, t=t)
            self.mode = _EVENT
        if self.n_in:
            self.check(self._push(), self.api.SET_REAL, t)
        self._to_continuous_time(t)

    def step(self, t, h):
        """Integrate from t to t + h with CVode, the inputs held."""
        if self.mode != _CONTINUOUS:
            self._to_continuous_time(t)
        if self.restart:
            self._start_solver(t, h)
        s = self.solver
        try:
            _, _, t_end = s.step(t, t + h)
        except RuntimeError as exc:
            why = s.failure if s.failure is not None else exc
            s.failure = None
            if getattr(why, "status", self.api.OK) >= self.api.FATAL:
                self.fatal = True
            raise SimulationFailure(self.name, t, "CVode step", self._detail(
                f"{why} (integrating {t:.9g} .. {t + h:.9g} s)")) from None
        self.check_log("CVode step", t)     # a right-hand side that logged an error
        self.call("setTime", self.fmu.setTime, t_end, t=t)
        _, terminate = self.call("completedIntegratorStep", self.fmu.completedIntegratorStep,
                                 t=t)
        if terminate:
            raise SimulationFailure(self.name, t, "completedIntegratorStep",
                                    self._detail("the FMU asks to terminate the simulation"))
