"""Monolithic in-process run of the same pure functions (no FMI), for comparison.

It composes :mod:`fmu_plant.dynamics` and :mod:`fmu_controller.laws` exactly as
the two FMU slaves do under the Gauss-Seidel master with equal steps:

* at t_n the controller reads the plant outputs at t_n and computes tau (no delay);
* the controller adapts W, c, sigma by one Euler step with that sample;
* the plant integrates [t_n, t_n + h] with tau held (``dynamics.advance``).

The controller's clock is the one the controller FMU keeps: t_0, then
``t_n + h`` after each step (one rounding of the master's grid t_0 + n h, never
accumulated), so the two runs agree bit for bit. It returns a
:class:`orchestrator.cosim.result.Result` with the master's column names.
"""
from __future__ import annotations

import time as _time

import numpy as np

from fmu_controller import interface as ctrl_itf
from fmu_controller import laws
from fmu_plant import dynamics as dyn
from fmu_plant import interface as plant_itf
from orchestrator import values
from orchestrator.cosim.result import Result
from orchestrator.cosim.system import CONTROLLER, PLANT, route_parameters
from orchestrator.errors import ConfigurationError

# the same parameter names and FMI types the FMUs declare: their one table each
CATALOGUE = {PLANT: {v["name"]: (v["causality"], v["type"]) for v in plant_itf.VARIABLES},
             CONTROLLER: {v["name"]: (v["causality"], v["type"]) for v in ctrl_itf.VARIABLES}}
# the controller's measurements, in its input order, as indices into the plant state
MEASURED = tuple(dyn.STATE_NAMES.index(v["name"]) for v in ctrl_itf.INPUTS)


def parameters_of(parameters: dict) -> tuple[dyn.PlantParams, laws.ControllerParams]:
    """PlantParams and ControllerParams of a scenario's parameter overrides.

    Routed and typed as for the FMUs (:func:`orchestrator.cosim.system.route_parameters`);
    an invalid value is a ConfigurationError naming the parameter.
    """
    routed = route_parameters(parameters, CATALOGUE)
    try:
        return (dyn.PlantParams(**routed[PLANT]).validate(),
                laws.ControllerParams(**routed[CONTROLLER]).validate())
    except ValueError as exc:
        raise ConfigurationError(f"in-process run: {exc}") from None


def run_inprocess(scenario) -> Result:
    """Run a :class:`orchestrator.cosim.system.Scenario` (equal steps) with the pure functions."""
    if scenario.multiple(scenario.plant_step, "plant") != 1 or \
            scenario.multiple(scenario.controller_step, "controller") != 1:
        raise ConfigurationError("the in-process runner supports equal plant/controller steps only")
    pp, cp = parameters_of(scenario.parameters)
    mdl = dyn.make_model(pp)
    h = scenario.base_step
    N = values.step_multiple(scenario.stop_time, h, "stop time")
    every = values.step_multiple(scenario.output_interval, h, "output interval")
    y = dyn.initial_state(q=(pp.q1_0, pp.q2_0), theta=(pp.theta1_0, pp.theta2_0), q0=pp.q0_0)
    rc = dyn.centre_of_mass(y, (pp.x0_0, pp.y0_0), mdl)
    net = laws.initial_network(cp)
    max_sub = pp.max_substep
    names = [f"plant.{n}" for n in dyn.OUTPUT_NAMES] + \
            [f"controller.{n}" for n in laws.OUTPUT_NAMES]
    buf = np.empty((N // every + 1, len(names)))
    t_wall = _time.perf_counter()
    t_ctrl = 0.0
    k = 0
    for n in range(N + 1):
        t = n * h
        # plant outputs at t_n are functions of the state only; the measurements are a subset
        meas = tuple(y[i] for i in MEASURED)
        out, sample = laws.evaluate(t_ctrl, meas, net, cp)
        if n % every == 0:
            buf[k, : len(dyn.OUTPUT_NAMES)] = dyn.output_values(y, rc, mdl)
            buf[k, len(dyn.OUTPUT_NAMES):] = laws.flatten(out)
            k += 1
        if n == N:
            break
        net = laws.adapt(net, sample, cp, h)
        t_ctrl = t + h
        y = dyn.advance(y, h, max_sub, out.tau[0], out.tau[1], 0.0, 0.0, mdl)
    wall = _time.perf_counter() - t_wall
    units = {f"plant.{v['name']}": v["unit"] for v in plant_itf.OUTPUTS}
    units.update({f"controller.{v['name']}": v["unit"] for v in ctrl_itf.OUTPUTS})
    return Result(time=h * every * np.arange(k), data={n: buf[:k, j].copy()
                                                        for j, n in enumerate(names)},
                  units=units, complete=True, wall_time=wall,
                  meta=dict(runner="in-process", base_step=h, stop_time=scenario.stop_time))
