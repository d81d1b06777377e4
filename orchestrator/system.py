"""The closed loop as a system description: which FMUs, their steps, parameters, connections.

Only FMI-level facts live here (instance names, files, parameter names, step
multiples). The scenario switches map to controller parameters by name.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from orchestrator.master import ConfigurationError, Master, Slave

PLANT = "plant"
CONTROLLER = "controller"
PLANT_FILE = "SpaceRobotPlant.fmu"
CONTROLLER_FILE = "FlexJointController.fmu"

# |value| past these stops a run as diverged (rad, N m)
DEFAULT_BOUNDS = {"plant.q1": 50.0, "plant.q2": 50.0, "controller.tau1": 1e5,
                  "controller.tau2": 1e5}


@dataclass
class Scenario:
    """One closed-loop run: steps, algorithm, switches and parameter overrides.

    ``parameters`` maps 'plant.NAME' / 'controller.NAME' to values.
    ``plant_step`` and ``controller_step`` must be integer multiples of ``base_step``
    (default: both equal to it).
    """

    name: str = "run"
    stop_time: float = 20.0
    base_step: float = 1e-3
    plant_step: float | None = None
    controller_step: float | None = None
    algorithm: str = "gauss-seidel"
    output_interval: float = 1e-2
    parameters: dict = field(default_factory=dict)
    bounds: dict = field(default_factory=lambda: dict(DEFAULT_BOUNDS))

    def multiple(self, step: float | None, who: str) -> int:
        if step is None:
            return 1
        m = step / self.base_step
        if round(m) < 1 or abs(round(m) - m) > 1e-9:
            raise ConfigurationError(f"{who} step {step} s must be an integer multiple of the "
                                     f"base step {self.base_step} s")
        return int(round(m))


def fmu_paths(build_dir) -> dict:
    d = Path(build_dir)
    return {PLANT: d / PLANT_FILE, CONTROLLER: d / CONTROLLER_FILE}


def resolve_parameter(name: str, slaves: list[Slave]) -> tuple[str, str]:
    """'fmu.NAME' or a NAME that is a parameter of exactly one FMU -> (fmu, NAME)."""
    if "." in name:
        fmu, _, var = name.partition(".")
        return fmu, var
    owners = [s.name for s in slaves if name in s.vars and s.vars[name].causality == "parameter"]
    if len(owners) == 1:
        return owners[0], name
    if not owners:
        raise ConfigurationError(f"unknown parameter '{name}': not a parameter of "
                                 f"{', '.join(s.name for s in slaves)}")
    raise ConfigurationError(f"parameter '{name}' is ambiguous: write "
                             + " or ".join(f"{o}.{name}" for o in owners))


def build_master(scenario: Scenario, build_dir) -> Master:
    """Slaves + default (equal-name) connections for the plant/controller loop."""
    paths = fmu_paths(build_dir)
    plant = Slave(PLANT, paths[PLANT], step_multiple=scenario.multiple(scenario.plant_step,
                                                                          "plant"))
    ctrl = Slave(CONTROLLER, paths[CONTROLLER],
                 step_multiple=scenario.multiple(scenario.controller_step, "controller"))
    slaves = [plant, ctrl]
    for key, value in scenario.parameters.items():
        fmu, var = resolve_parameter(key, slaves)
        target = {s.name: s for s in slaves}.get(fmu)
        if target is None:
            raise ConfigurationError(f"parameter '{key}': no FMU named '{fmu}' "
                                     f"(use {PLANT}. or {CONTROLLER}.)")
        target.parameters[var] = value
    return Master(slaves, algorithm=scenario.algorithm, base_step=scenario.base_step)


def run_scenario(scenario: Scenario, build_dir, record=None):
    master = build_master(scenario, build_dir)
    return master.run(scenario.stop_time, output_interval=scenario.output_interval,
                      record=record, bounds=scenario.bounds)
