"""Benchmark of the 20 s paper scenario (tau_f on, 1 ms): through the FMUs vs in-process.

Usage: python benchmarks/bench_master.py [--build-dir build] [--repeats 5] [--stop-time 20]

Runs alternately the fmpy master (Gauss-Seidel, both FMUs at 1 ms, recording every
output at 10 ms) with its compiled stepping loop and with its Python loop
(orchestrator/cosim/stepper.py), the compiled loop once more with the FMUs' calls through
pythonfmu's bridge instead of the status shim's direct calls (``SPACEROBOT_DIRECT_CALLS=0``,
docs/design.md, section 9), and the in-process runner of the same pure functions, and prints
medians and their ratios, all from one invocation. Wall time covers instantiation,
initialisation and the stepping loop (not the FMU build).
"""
import argparse
import os
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orchestrator.analysis.inprocess import run_inprocess  # noqa: E402
from orchestrator.cosim.system import Scenario, build_master  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build-dir", default=str(REPO / "build"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stop-time", type=float, default=20.0)
    a = ap.parse_args(argv)
    from orchestrator.fmus import ensure_built

    ensure_built(Path(a.build_dir))
    sc = Scenario(stop_time=a.stop_time)

    def through_fmus(compiled, direct=True):
        os.environ["SPACEROBOT_DIRECT_CALLS"] = "1" if direct else "0"   # read at instantiate
        try:
            m = build_master(sc, a.build_dir)
            m.compiled_loop = compiled
            r = m.run(sc.stop_time, output_interval=sc.output_interval, bounds=sc.bounds)
        finally:
            del os.environ["SPACEROBOT_DIRECT_CALLS"]
        assert r.complete and m.ran_compiled is compiled, (r.error, m.ran_compiled)
        return r.wall_time

    from orchestrator.cosim import stepper

    has_loop = stepper.library() is not None      # off with SPACEROBOT_PURE_PYTHON=1
    fmu, fmu_py, bridged, inp = [], [], [], []
    for _ in range(a.repeats):
        if has_loop:
            fmu.append(through_fmus(True))
        fmu_py.append(through_fmus(False))
        bridged.append(through_fmus(has_loop, direct=False))
        inp.append(run_inprocess(sc).wall_time)
    mp, mi, mb = statistics.median(fmu_py), statistics.median(inp), statistics.median(bridged)
    mf = statistics.median(fmu) if has_loop else mp
    from fmu_controller import rbf
    from fmu_plant import dynamics

    kernels = "on" if dynamics._KERNEL is not None and rbf._KERNEL is not None else "off"
    print(f"paper scenario, {a.stop_time:g} s at 1 ms, median of {a.repeats} "
          f"(compiled kernels {kernels}, in the FMUs and in-process alike; compiled "
          f"stepping loop {'on' if has_loop else 'off'}):")
    rows = [("through the FMUs, compiled loop", mf, fmu)] if has_loop else []
    rows += [("through the FMUs, Python loop  ", mp, fmu_py),
             ("the same via pythonfmu's bridge", mb, bridged),
             ("in-process pure functions      ", mi, inp)]
    for label, med, xs in rows:
        print(f"  {label} : {med:6.3f} s   ({', '.join(f'{x:.3f}' for x in xs)})")
    print(f"  ratio FMU / in-process         : {mf / mi:6.2f} (Python loop: {mp / mi:.2f})")
    print(f"  ratio direct calls / bridge    : {mf / mb:6.3f} (the {'compiled' if has_loop else 'Python'} "
          f"loop; pythonfmu's bridge / in-process: {mb / mi:.2f})")
    if has_loop:
        print(f"  ratio compiled / Python loop   : {mf / mp:6.3f}")
    print(f"  per 1 ms step: FMU {mf / a.stop_time * 1e3:.1f} us (Python loop "
          f"{mp / a.stop_time * 1e3:.1f} us), in-process {mi / a.stop_time * 1e3:.1f} us")


if __name__ == "__main__":
    main()
