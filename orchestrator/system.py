"""The closed loop as a system description: which FMUs, their steps, parameters, connections.

Only FMI-level facts live here (instance names, files, parameter names, step
multiples). The scenario switches map to controller parameters by name.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from orchestrator.master import ConfigurationError, Master, Slave

PLANT = "plant"
CONTROLLER = "controller"
PLANT_FILE = "SpaceRobotPlant.fmu"
CONTROLLER_FILE = "FlexJointController.fmu"

# |value| past these stops a run as diverged (rad, N m). Divergence is judged on the
# controller's tracking error e = qd - q (its outputs e1, e2), not on q itself: the paper's
# reference q1d grows without bound (about 50 rad after 300 s). A joint more than a full
# turn (2 pi rad) off its reference has lost the trajectory. Non-finite values stop a run
# as failed (orchestrator.master).
E_BOUND = 2 * math.pi
TAU_BOUND = 1e5
DEFAULT_BOUNDS = {"controller.e1": E_BOUND, "controller.e2": E_BOUND,
                  "controller.tau1": TAU_BOUND, "controller.tau2": TAU_BOUND}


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
        from orchestrator.checks import finite_time

        finite_time(self.base_step, "base step")
        if step is None:
            return 1
        finite_time(step, f"{who} step")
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


def run_scenario(scenario: Scenario, build_dir, record=None, wall_time_limit=None):
    master = build_master(scenario, build_dir)
    return master.run(scenario.stop_time, output_interval=scenario.output_interval,
                      record=record, bounds=scenario.bounds, wall_time_limit=wall_time_limit)
