"""Benchmark of the plant: us per 1 ms step in-process and through fmpy's FMU2Slave.

Usage: python benchmarks/bench_plant.py [--fmu build/SpaceRobotPlant.fmu] [--repeats 7]

In-process: one RK4 step (``dynamics.rk4_step``) of the pure functions.
Through fmpy: setReal(tau1, tau2, d1, d2) + doStep(1 ms) + getReal(all 22 outputs) with
fmpy.fmi2.FMU2Slave's Python wrappers. Medians of several repeats, one run.
"""
import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmu_plant import dynamics as dyn  # noqa: E402
from fmu_plant import interface as itf  # noqa: E402


def bench_inprocess(n):
    mdl = dyn.make_model(dyn.PlantParams())
    y = dyn.initial_state()
    t0 = time.perf_counter()
    for _ in range(n):
        y = dyn.rk4_step(y, 1e-3, 1.0, -0.5, 0.0, 0.0, mdl)
    return (time.perf_counter() - t0) / n * 1e6


def bench_fmu(path, n):
    md = read_model_description(str(path))
    d = extract(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="bench")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    ins = [vr[v["name"]] for v in itf.INPUTS]
    outs = [vr[v["name"]] for v in itf.OUTPUTS]
    u = [1.0, -0.5, 0.0, 0.0]
    t0 = time.perf_counter()
    for k in range(n):
        fmu.setReal(ins, u)
        fmu.doStep(k * 1e-3, 1e-3)
        fmu.getReal(outs)
    dt = (time.perf_counter() - t0) / n * 1e6
    fmu.terminate()
    fmu.freeInstance()
    shutil.rmtree(d, ignore_errors=True)
    return dt


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu", default=None, help="plant FMU (default: build a fresh one)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=20000)
    a = ap.parse_args(argv)
    tmp = None
    path = a.fmu
    if path is None:
        from spacerobot_build.build_fmus import build_fmu

        tmp = tempfile.mkdtemp()
        path = build_fmu("fmu_plant", tmp)
    ip = [bench_inprocess(a.steps) for _ in range(a.repeats)]
    fm = [bench_fmu(path, a.steps) for _ in range(a.repeats)]
    mi, mf = statistics.median(ip), statistics.median(fm)
    print(f"plant, {a.steps} steps of 1 ms, median of {a.repeats}:")
    print(f"  in-process RK4 step      : {mi:7.2f} us   (all: {', '.join(f'{x:.2f}' for x in ip)})")
    print(f"  fmpy set+doStep+get(22)  : {mf:7.2f} us   (all: {', '.join(f'{x:.2f}' for x in fm)})")
    print(f"  ratio fmpy / in-process  : {mf / mi:7.2f}")
    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
