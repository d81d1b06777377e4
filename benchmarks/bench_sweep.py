"""Benchmark of ``spacerobot sweep``: the same Monte Carlo sweep on 1 and on 2 local workers.

Usage: python benchmarks/bench_sweep.py [--cases 200] [--stop-time 2] [--workers 1,2]
                                        [--build-dir build] [--serial]

Design: payload uniform in [0, 20] kg and plant.K1 log-uniform in [50, 1000] N m/rad,
seed 1, each case a closed-loop co-simulation through both FMUs for --stop-time seconds
(1 ms steps; shorter than the paper's 20 s to keep the benchmark a few minutes).
For each worker count: a LocalCluster of that many processes with one thread each
(the FMUs run Python in the worker's interpreter: one GIL per process), a warm-up sweep
of 2 cases per worker (imports, FMU install), then the timed sweep, from submission to the
last row on disk in a fresh table. Speed-up = time(1 worker) / time(N workers); with
``--repeats R`` the worker counts alternate R times and the best time of each is used
(other load on the machine only ever slows a run down).
``--serial`` also times the cases in this process without Dask (the overhead baseline).
"""
import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orchestrator.cosim.system import fmu_paths  # noqa: E402
from orchestrator.sweep.design import Design, Dist, Settings  # noqa: E402
from orchestrator.sweep.run import local_cluster, run_sweep  # noqa: E402


def design(cases, stop, seed=1):
    return Design(random=[Dist("m_payload", "uniform", (0, 20)),
                          Dist("plant.K1", "loguniform", (50, 1000))],
                  samples=cases, seed=seed, settings=Settings(stop_time=stop))


def timed(fmus, cases, stop, out, **kw):
    t0 = time.perf_counter()
    res = run_sweep(design(cases, stop), fmus, out, progress=False, plots=[], log=None, **kw)
    dt = time.perf_counter() - t0
    assert res.ran == cases, res
    return dt, res


def one_config(fmus, n, args, tmp):
    from distributed import Client

    t0 = time.perf_counter()
    cluster = local_cluster(n)             # what `spacerobot sweep --workers N` starts
    client = Client(cluster)
    try:
        start = time.perf_counter() - t0
        # warm-up: a different seed, so the timed cases are all new
        run_sweep(design(2 * n, args.stop_time, seed=999), fmus, tmp / f"warm{n}",
                  client=client, progress=False, plots=[], log=None)
        dt, res = timed(fmus, args.cases, args.stop_time, tmp / f"w{n}", client=client)
    finally:
        client.close()
        cluster.close()
    return dt, start, res


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--stop-time", type=float, default=2.0)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--build-dir", default=str(REPO / "build"))
    ap.add_argument("--serial", action="store_true", help="also run in-process without Dask")
    ap.add_argument("--repeats", type=int, default=1,
                    help="alternate the worker counts this many times; best time each")
    args = ap.parse_args()

    src = fmu_paths(args.build_dir)
    for p in src.values():
        if not p.exists():
            sys.exit(f"{p} missing: run 'spacerobot build' first")
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    (tmp / "fmus").mkdir()
    fmus = {r: Path(shutil.copy(p, tmp / "fmus")) for r, p in src.items()}   # a fixed snapshot
    print(f"{args.cases} cases, stop time {args.stop_time} s, step 1 ms, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}")
    times = {}
    try:
        if args.serial:
            dt, res = timed(fmus, args.cases, args.stop_time, tmp / "serial", workers=0)
            times[0] = dt
            print(f"  in-process, no Dask : {dt:7.2f} s  ({dt / args.cases * 1e3:6.1f} ms/case)")
        counts = [int(x) for x in args.workers.split(",")]
        for rep in range(args.repeats):
            for n in counts:
                dt, start, res = one_config(fmus, n, args, tmp / f"r{rep}")
                times[n] = min(times.get(n, float("inf")), dt)
                print(f"  {n} worker(s)         : {dt:7.2f} s  ({dt / args.cases * 1e3:6.1f} "
                      f"ms/case, {args.cases / dt:5.1f} cases/s; cluster start {start:.1f} s), "
                      f"{res.counts['ok']} ok, load average {os.getloadavg()[0]:.2f}")
        ns = sorted(n for n in times if n > 0)
        if 1 in times:
            for n in ns:
                if n > 1:
                    print(f"speed-up {n} vs 1 worker: {times[1] / times[n]:.2f} "
                          f"(best of {args.repeats}: {times[1]:.2f} s / {times[n]:.2f} s)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
