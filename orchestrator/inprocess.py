"""Monolithic in-process run of the same pure functions (no FMI), for comparison.

It composes :mod:`fmu_plant.dynamics` and :mod:`fmu_controller.laws` exactly as
the two FMU slaves do under the Gauss-Seidel master with equal steps:

* at t_n the controller reads the plant outputs at t_n and computes tau (no delay);
* the controller adapts W, c, sigma by one Euler step with that sample;
* the plant integrates [t_n, t_n + h] with tau held (``dynamics.advance``).

The controller's clock is the one the controller FMU keeps: t_0, then
``t_n + h`` after each step (one rounding of the master's grid t_0 + n h, never
accumulated), so the two runs agree bit for bit. It returns a
:class:`orchestrator.master.Result` with the master's column names.
"""
from __future__ import annotations

import time as _time
from dataclasses import fields

import numpy as np

from fmu_controller import interface as ctrl_itf
from fmu_controller import laws
from fmu_plant import dynamics as dyn
from fmu_plant import interface as plant_itf
from orchestrator.master import ConfigurationError, Result

_PLANT_FIELDS = {f.name for f in fields(dyn.PlantParams) if not f.name.startswith("_")}
_CTRL_FIELDS = {f.name for f in fields(laws.ControllerParams)}


def _split(parameters: dict):
    plant = {v["name"]: v["start"] for v in plant_itf.PARAMETERS}
    ctrl = {}
    for key, value in parameters.items():
        fmu, _, name = key.partition(".")
        if fmu == "plant" and name in plant:
            plant[name] = float(value)
        elif fmu == "controller" and name in _CTRL_FIELDS:
            ctrl[name] = value
        else:
            raise ConfigurationError(f"in-process run: unknown parameter '{key}'")
    return plant, ctrl


def _ctrl_params(values: dict) -> laws.ControllerParams:
    kinds = {v["name"]: v["type"] for v in ctrl_itf.PARAMETERS}
    conv = {}
    for k, v in values.items():
        if kinds.get(k) == "Boolean":
            conv[k] = v if isinstance(v, bool) else (str(v).lower() in ("1", "1.0", "true", "on"))
        elif kinds.get(k) == "Integer":
            conv[k] = int(float(v))
        else:
            conv[k] = float(v)
    return laws.ControllerParams(**conv).validate()


def run_inprocess(scenario) -> Result:
    """Run a :class:`orchestrator.system.Scenario` (equal steps) with the pure functions."""
    if scenario.multiple(scenario.plant_step, "plant") != 1 or \
            scenario.multiple(scenario.controller_step, "controller") != 1:
        raise ConfigurationError("the in-process runner supports equal plant/controller steps only")
    pv, cv = _split(scenario.parameters)
    mdl = dyn.make_model(dyn.PlantParams(**{k: pv[k] for k in _PLANT_FIELDS}))
    cp = _ctrl_params(cv)
    h = scenario.base_step
    N = int(round(scenario.stop_time / h))
    every = int(round(scenario.output_interval / h))
    y = dyn.initial_state(q=(pv["q1_0"], pv["q2_0"]), theta=(pv["theta1_0"], pv["theta2_0"]),
                          q0=pv["q0_0"])
    rc = dyn.centre_of_mass(y, (pv["x0_0"], pv["y0_0"]), mdl)
    net = laws.initial_network(cp)
    max_sub = pv["max_substep"]
    names = [f"plant.{n}" for n in dyn.OUTPUT_NAMES] + \
            [f"controller.{n}" for n in laws.OUTPUT_NAMES]
    buf = np.empty((N // every + 1, len(names)))
    t_wall = _time.perf_counter()
    t_ctrl = 0.0
    k = 0
    for n in range(N + 1):
        t = n * h
        # plant outputs at t_n are functions of the state only; the measurements are a subset
        meas = (y[1], y[2], y[4], y[5], y[8], y[9])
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
