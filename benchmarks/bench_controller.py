"""Benchmark of one FlexJointController communication step (a script, not a test).

One step = set the 6 measurements, read tau1 and tau2 (outputs computed from
the new inputs: direct feedthrough) and doStep (adaptation of W, c, sigma),
with 35 hidden nodes, 8 network inputs and all adaptation switched on. Measured

* ``laws``       -- the pure functions alone (laws.evaluate + laws.adapt);
* ``in-process`` -- the pythonfmu slave class called directly from Python
  (set_real, get_real, do_step), no FMI binary involved;
* ``fmpy``       -- the built FMU through ``fmpy.fmi2.FMU2Slave`` (setReal of 6
  inputs, getReal of tau1, tau2, doStep).

Each is repeated ``--repeats`` times over ``--steps`` steps; the medians (and
min/max) of microseconds per step are printed. Targets: <= 25 us in-process,
<= 40 us through fmpy.

    python benchmarks/bench_controller.py [--steps 5000] [--repeats 7] [--fmu PATH] [--json]

Without ``--fmu`` the controller FMU is built into a temporary directory.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from fmu_controller import (  # noqa: E402
    interface,
    laws,
    trajectory,  # noqa: E402
)

TARGETS_US = {"in-process": 25.0, "fmpy": 40.0}
INPUTS = [v["name"] for v in interface.INPUTS]


def measurement_sequence(n, h):
    """Smooth measurements near the paper trajectory, a new value at every step."""
    seq = []
    for k in range(n):
        t = k * h
        qd, dqd, _ = trajectory.paper(t)
        a = 0.2 * math.exp(-t)
        seq.append([qd[0] - a, qd[1] + a, dqd[0] + a, dqd[1] - a, dqd[0] + 0.5 * a, dqd[1]])
    return seq


def _build_module():
    try:
        from spacerobot_build import build_fmus
        return build_fmus
    except ImportError:
        spec = importlib.util.spec_from_file_location("_build_fmus", REPO / "build" / "build_fmus.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod


def bench_laws(steps, h):
    p = laws.ControllerParams().validate()
    net = laws.initial_network(p)
    seq = measurement_sequence(steps, h)
    t0 = time.perf_counter()
    for k in range(steps):
        out, sample = laws.evaluate(k * h, seq[k], net, p)
        net = laws.adapt(net, sample, p, h)
    return (time.perf_counter() - t0) / steps * 1e6


def bench_in_process(steps, h):
    from fmu_controller.FlexJointController import FlexJointController
    from fmu_controller.slave_core import TABLE
    slave = FlexJointController(instance_name="bench")
    vr = TABLE.vr    # the slaves register their variables only for to_xml (docs/design.md, 6)
    ins = [vr[n] for n in INPUTS]
    outs = [vr["tau1"], vr["tau2"]]
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    seq = measurement_sequence(steps, h)
    t0 = time.perf_counter()
    for k in range(steps):
        slave.set_real(ins, seq[k])
        slave.get_real(outs)
        slave.do_step(k * h, h)
    dt = (time.perf_counter() - t0) / steps * 1e6
    if slave.log_queue:
        raise RuntimeError(f"slave logged: {[m.msg for m in slave.log_queue][:3]}")
    return dt


def bench_fmpy(fmu_path, unzip_dir, steps, h):
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ins = [vr[n] for n in INPUTS]
    outs = [vr["tau1"], vr["tau2"]]
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    seq = measurement_sequence(steps, h)
    t0 = time.perf_counter()
    for k in range(steps):
        fmu.setReal(ins, seq[k])
        fmu.getReal(outs)
        fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
    dt = (time.perf_counter() - t0) / steps * 1e6
    fmu.terminate()
    fmu.freeInstance()
    return dt


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5000, help="steps per repeat (default 5000)")
    ap.add_argument("--repeats", type=int, default=7, help="repeats (default 7)")
    ap.add_argument("--fmu", type=Path, help="FlexJointController.fmu to use (default: build one)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    h = 1e-3
    from fmpy import extract
    with tempfile.TemporaryDirectory(prefix="bench_ctrl_") as tmp:
        fmu_path = args.fmu or _build_module().build_fmu("fmu_controller", tmp)
        unzip_dir = extract(str(fmu_path), str(Path(tmp) / "unzip"))
        runs = {"laws": lambda: bench_laws(args.steps, h),
                "in-process": lambda: bench_in_process(args.steps, h),
                "fmpy": lambda: bench_fmpy(fmu_path, unzip_dir, args.steps, h)}
        for fn in runs.values():                     # warm-up
            fn()
        samples = {name: [] for name in runs}
        for _ in range(args.repeats):                # interleaved, so drifts hit all alike
            for name, fn in runs.items():
                samples[name].append(fn())
    result = {name: {"median_us": statistics.median(v), "min_us": min(v), "max_us": max(v),
                     "target_us": TARGETS_US.get(name),
                     "ok": None if name not in TARGETS_US else statistics.median(v) <= TARGETS_US[name]}
              for name, v in samples.items()}
    if args.json:
        print(json.dumps({"steps": args.steps, "repeats": args.repeats, "n_hidden": 35,
                          "n_inputs": 8, "results": result}, indent=2))
    else:
        print(f"FlexJointController step (35 nodes, 8 inputs, all adaptation on), "
              f"{args.repeats} repeats x {args.steps} steps, us/step:")
        for name, r in result.items():
            target = "" if r["target_us"] is None else \
                f"  target <= {r['target_us']:.0f}  {'OK' if r['ok'] else 'MISSED'}"
            print(f"  {name:11s} median {r['median_us']:7.2f}  (min {r['min_us']:.2f}, "
                  f"max {r['max_us']:.2f}){target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
