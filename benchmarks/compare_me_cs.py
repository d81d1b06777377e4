"""The FMI 3.0 Model Exchange plant (CVode) against the Co-Simulation plant (RK4), closed loop.

Usage: python benchmarks/compare_me_cs.py [--build-dir DIR] [--stop-time 20] [--rtol 1e-8]
                                           [--tau-f on|off]

Both runs: the paper's tau_f-on case (unless --tau-f off), Gauss-Seidel, 1 ms steps, the
FMI 3.0 controller sampled every 1 ms. Co-Simulation: the plant's own RK4 (1 ms sub-step).
Model Exchange: fmpy's CVode between the samples, relative tolerance --rtol, restarted at
every sample (docs/design.md, section 12). Prints the largest |difference| of q0, q1, q2,
theta1, theta2 over every 1 ms sample, and the CPU time and right-hand sides of each run.
The test suite runs the same comparison over a short horizon (tests/test_fmi3_master.py);
this script is the full 20 s run (docs/fmi3.md).
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orchestrator.cosim.system import DEFAULT_BOUNDS, Scenario, build_master  # noqa: E402
from orchestrator.fmus import DEFAULT_BUILD, ensure_built  # noqa: E402

STATES = ("plant.q0", "plant.q1", "plant.q2", "plant.theta1", "plant.theta2")


def run(fmus, interface, stop_time, rtol, params):
    sc = Scenario(stop_time=stop_time, output_interval=1e-3, parameters=dict(params))
    m = build_master(sc, fmus=fmus, plant_interface=interface,
                     rtol=rtol if interface == "me" else None)
    t0 = time.process_time()
    res = m.run(sc.stop_time, output_interval=sc.output_interval,
                record=list(STATES) + list(DEFAULT_BOUNDS), bounds=sc.bounds)
    cpu = time.process_time() - t0
    return res, cpu, getattr(m.by_name["plant"], "rhs_calls", None)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build-dir", default=str(DEFAULT_BUILD))
    ap.add_argument("--stop-time", type=float, default=20.0)
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--tau-f", choices=("on", "off"), default="on")
    a = ap.parse_args(argv)
    fmus = ensure_built(Path(a.build_dir), fmi_version=3)
    params = {} if a.tau_f == "on" else {"controller.enable_fast": False}
    cs, cpu_cs, _ = run(fmus, "cs", a.stop_time, a.rtol, params)
    me, cpu_me, rhs = run(fmus, "me", a.stop_time, a.rtol, params)
    print(f"closed loop, tau_f {a.tau_f}, {a.stop_time:g} s, 1 ms samples; FMI 3.0 plant and "
          f"controller from {a.build_dir}")
    print(f"  co-simulation (RK4):        {cs.status:8s} {cpu_cs:7.1f} CPU-s")
    print(f"  model exchange (CVode, rtol {a.rtol:g}): {me.status:8s} {cpu_me:7.1f} CPU-s, "
          f"{rhs} right-hand sides ({rhs / max(1, len(me.time) - 1):.1f} per sample)")
    if not (cs.complete and me.complete):
        print(f"  INCOMPLETE: cs: {cs.error}; me: {me.error}")
        return 1
    for k in STATES:
        d = np.abs(me[k] - cs[k])
        print(f"  max |{k}_ME - {k}_CS| = {d.max():.3e} rad (at t = {me.time[d.argmax()]:.3f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
