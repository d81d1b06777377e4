"""The closed loop as a system description: which FMUs, their steps, parameters, connections.

Only FMI-level facts live here (instance names, files, parameter names, step
multiples). The scenario switches map to controller parameters by name.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING

from fmu_runtime import experiment
from orchestrator import values
from orchestrator.errors import ConfigurationError

if TYPE_CHECKING:  # the master (numpy, fmpy) loads when a master is built, not with the
    # settings types: the command line parses its arguments without it
    from orchestrator.cosim.master import Master, Slave

PLANT = "plant"
CONTROLLER = "controller"
PLANT_FILE = "SpaceRobotPlant.fmu"
CONTROLLER_FILE = "FlexJointController.fmu"

# |value| past these stops a run as diverged (rad, N m). Divergence is judged on the
# controller's tracking error e = qd - q (its outputs e1, e2), not on q itself: the paper's
# reference q1d grows without bound (about 50 rad after 300 s). A joint more than a full
# turn (2 pi rad) off its reference has lost the trajectory. Non-finite values stop a run
# as failed (orchestrator.cosim.master).
E_BOUND = 2 * math.pi
TAU_BOUND = 1e5
DEFAULT_BOUNDS = {"controller.e1": E_BOUND, "controller.e2": E_BOUND,
                  "controller.tau1": TAU_BOUND, "controller.tau2": TAU_BOUND}


# the inputs of each role that the loop drives from the other FMU (equal names): the other
# role must have them as outputs
DRIVEN_INPUTS = {"plant": ("tau1", "tau2"),
                 "controller": ("q1", "q2", "dq1", "dq2", "dtheta1", "dtheta2")}


def role_outputs() -> dict[str, list[str]]:
    """{role: [output, ...]}: what an FMU must output to play ``role`` in the closed loop:
    what the metrics and the divergence check read of it
    (:data:`orchestrator.analysis.metrics.REQUIRED`, :data:`DEFAULT_BOUNDS`) and what
    drives the other role's inputs (:data:`DRIVEN_INPUTS`)."""
    from orchestrator.analysis.metrics import REQUIRED

    out = {}
    for role in DRIVEN_INPUTS:
        other = next(r for r in DRIVEN_INPUTS if r != role)
        names = [n.split(".", 1)[1] for n in (*REQUIRED, *DEFAULT_BOUNDS)
                 if n.startswith(role + ".")] + list(DRIVEN_INPUTS[other])
        out[role] = list(dict.fromkeys(names))
    return out


def check_roles(slaves) -> None:
    """ConfigurationError naming the FMU, its file and the outputs it lacks when an FMU does
    not have the outputs of its role (instance name 'plant' or 'controller',
    :func:`role_outputs`), e.g. the controller FMU given as the plant: checked before
    anything runs."""
    problems = []
    need = role_outputs()
    for s in slaves:
        if s.name not in need:
            continue
        gone = [n for n in need[s.name] if n not in s.vars or s.vars[n].causality != "output"]
        if gone:
            model = getattr(s.md, "modelName", "") or "?"
            problems.append(f"{s.path} (model {model}) cannot be the {s.name} FMU: it has no "
                            f"output(s) {', '.join(gone)}")
    if problems:
        raise ConfigurationError("; ".join(problems) + " (is the plant given as the "
                                 "controller or the other way round?)")


@dataclass
class RunSettings:
    """How a closed-loop run is stepped and recorded: the one settings type of a run.

    ``simulate`` and ``paper`` use it through :class:`Scenario`; a sweep holds one for
    all its cases (:class:`orchestrator.sweep.design.Settings` adds the metrics window).
    Times in s. ``plant_step`` and ``controller_step`` must be integer multiples of
    ``base_step`` (default: both equal to it).
    """

    stop_time: float = experiment.STOP_TIME
    base_step: float = experiment.STEP_SIZE
    plant_step: float | None = None
    controller_step: float | None = None
    algorithm: str = "gauss-seidel"
    output_interval: float = 1e-2

    def multiple(self, step: float | None, who: str) -> int:
        """``step`` as an integer multiple of the base step (1 for None)."""
        return values.step_multiple(step, self.base_step, f"{who} step")

    def run_settings(self) -> dict:
        """The fields of :class:`RunSettings` only (what a sweep sends to its workers)."""
        return {f.name: getattr(self, f.name) for f in fields(RunSettings)}


@dataclass
class Scenario(RunSettings):
    """One closed-loop run: its settings, a name, parameter overrides and divergence bounds.

    ``parameters`` maps 'plant.NAME' / 'controller.NAME' (or a NAME only one FMU has)
    to values; ``bounds`` maps recorded names to the |value| that stops the run as diverged.
    """

    name: str = "run"
    parameters: dict = field(default_factory=dict)
    bounds: dict = field(default_factory=lambda: dict(DEFAULT_BOUNDS))


def fmu_paths(build_dir) -> dict:
    d = Path(build_dir)
    return {PLANT: d / PLANT_FILE, CONTROLLER: d / CONTROLLER_FILE}


def variable_catalogue(slaves: list[Slave]) -> dict[str, dict[str, tuple[str, str]]]:
    """{FMU instance: {variable: (causality, FMI type)}} from the FMUs' modelDescriptions."""
    return {s.name: {n: (v.causality, s.types[n]) for n, v in s.vars.items()} for s in slaves}


def resolve_parameter(name: str, catalogue: dict) -> tuple[str, str]:
    """'fmu.NAME', or a NAME that is a parameter of exactly one FMU -> (fmu, NAME).

    ``catalogue`` is ``{FMU instance: {variable: (causality, FMI type)}}`` (see
    :func:`variable_catalogue`). Raises ConfigurationError naming the parameter
    if the FMU or the parameter is unknown, the variable is not a parameter, or
    the bare name is ambiguous.
    """
    fmu, dot, var = name.partition(".")
    if not dot:
        owners = [f for f, names in catalogue.items() if names.get(name, ("",))[0] == "parameter"]
        if len(owners) > 1:
            raise ConfigurationError(f"parameter '{name}' is ambiguous: write "
                                     + " or ".join(f"{o}.{name}" for o in owners))
        if not owners:
            raise ConfigurationError(f"unknown parameter '{name}': not a parameter of "
                                     f"{', '.join(catalogue)}")
        fmu, var = owners[0], name
    elif fmu not in catalogue:
        raise ConfigurationError(f"parameter '{name}': no FMU named '{fmu}' "
                                 f"(use {' or '.join(f'{f}.' for f in catalogue)})")
    causality = catalogue[fmu].get(var, (None,))[0]
    if causality != "parameter":
        params = sorted(n for n, (c, _) in catalogue[fmu].items() if c == "parameter")
        what = "no such variable" if causality is None else f"{var} is an {causality}"
        raise ConfigurationError(f"unknown parameter '{name}': {fmu} has no parameter {var} "
                                 f"({what}); its parameters are: {', '.join(params)}")
    return fmu, var


def route_parameters(parameters: dict, catalogue: dict) -> dict[str, dict]:
    """Send each parameter to its FMU, typed: {'plant.K1': '250', 'enable_fast': 'off'}
    -> {'plant': {'K1': 250.0}, 'controller': {'enable_fast': False}}.

    The one routing function of the project: the master, the in-process runner,
    the sweeps, the SSP export and the other tools' runners all use it, so a
    name and a value mean the same everywhere (values coerced by
    :func:`orchestrator.values.coerce`). ``catalogue``: see :func:`resolve_parameter`.
    """
    routed: dict[str, dict] = {fmu: {} for fmu in catalogue}
    for key, value in parameters.items():
        fmu, var = resolve_parameter(key, catalogue)
        routed[fmu][var] = values.coerce(value, catalogue[fmu][var][1], f"{fmu}.{var}")
    return routed


# how the plant FMU is run: as a co-simulation FMU, or as an FMI 3.0 Model Exchange FMU
# integrated by CVode between the controller's samples (orchestrator/cosim/me_loop.py)
PLANT_INTERFACES = ("cs", "me")


def build_master(scenario: Scenario, build_dir=None, fmus: dict | None = None,
                 plant_interface: str = "cs", rtol: float | None = None) -> Master:
    """Slaves + default (equal-name) connections for the plant/controller loop.

    ``fmus``: {'plant': path, 'controller': path} (default: the FMI 2.0 FMUs of
    ``build_dir``); each may be FMI 2.0 or FMI 3.0 (docs/design.md, section 12).
    ``plant_interface`` 'me' runs the plant as FMI 3.0 Model Exchange FMU with CVode at
    relative tolerance ``rtol`` (default :data:`orchestrator.cosim.me_loop.DEFAULT_RTOL`)."""
    from orchestrator.cosim.master import Master, Slave

    paths = dict(fmus) if fmus is not None else fmu_paths(build_dir)
    plant_multiple = scenario.multiple(scenario.plant_step, "plant")
    if plant_interface == "me":
        from orchestrator.cosim.me_loop import DEFAULT_RTOL, ModelExchangeSlave

        plant = ModelExchangeSlave(PLANT, paths[PLANT], step_multiple=plant_multiple,
                                   rtol=DEFAULT_RTOL if rtol is None else rtol)
    elif plant_interface == "cs":
        if rtol is not None:
            raise ConfigurationError("a relative tolerance applies to the Model Exchange plant "
                                     "only (plant interface 'me')")
        plant = Slave(PLANT, paths[PLANT], step_multiple=plant_multiple)
    else:
        raise ConfigurationError(f"plant interface must be one of {PLANT_INTERFACES}, got "
                                 f"{plant_interface!r}")
    ctrl = Slave(CONTROLLER, paths[CONTROLLER],
                 step_multiple=scenario.multiple(scenario.controller_step, "controller"))
    slaves = [plant, ctrl]
    check_roles(slaves)
    routed = route_parameters(scenario.parameters, variable_catalogue(slaves))
    for s in slaves:
        s.parameters.update(routed[s.name])
    return Master(slaves, algorithm=scenario.algorithm, base_step=scenario.base_step)


def run_scenario(scenario: Scenario, build_dir=None, record=None, wall_time_limit=None,
                 fmus: dict | None = None, plant_interface: str = "cs",
                 rtol: float | None = None, progress=None):
    """Run one scenario (:func:`build_master`'s arguments) and return its Result
    (``progress``: see :meth:`orchestrator.cosim.master.Master.run`)."""
    master = build_master(scenario, build_dir, fmus, plant_interface, rtol)
    return master.run(scenario.stop_time, output_interval=scenario.output_interval,
                      record=record, bounds=scenario.bounds, wall_time_limit=wall_time_limit,
                      progress=progress)
