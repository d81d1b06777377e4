"""Benchmark of ``spacerobot sweep``: the same Monte Carlo sweep on 1 and on 2 local workers.

Usage: python benchmarks/bench_sweep.py [--cases 200] [--stop-time 2] [--workers 1,2]
                                        [--build-dir build] [--serial] [--probe 20]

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

Per-case overhead (issue 13: at most 10 % of the stepping time of a 2 s case): after each
timed sweep, ``--probe`` of its cases run once more as single tasks on that cluster, and
each reports (orchestrator.sweep.worker.run_case's ``timing``) the wall and CPU seconds of
the whole case in the worker and of its stepping loop alone (the master's communication
steps after initialisation, :attr:`orchestrator.cosim.result.Result.timing`). Overhead in
the worker = case - stepping (instantiate or reset, initialisation, metrics, ...), as a
share of the stepping (medians over the probes; CPU: of the worker thread, so other load
on the machine does not count). Around the worker (Dask, the table, the client): time per
case per worker of the timed sweep - the mean of its rows' ``wall_time`` (the same cases'
time in the worker), as a share of that. The whole overhead share of a case in a sweep is
(1 + worker share) x (1 + Dask share) - 1.
"""
import argparse
import os
import shutil
import statistics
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


def mean_case_wall(res) -> float:
    """Mean ``wall_time`` of the rows of a finished sweep (each case's time in its worker)."""
    from orchestrator.sweep.table import read

    _, rows = read(res.table)
    return statistics.fmean(float(r["wall_time"]) for r in rows)


def probe(client, fmus, args):
    """(median stepping wall, median stepping CPU, overhead wall share, overhead CPU share)
    of ``args.probe`` cases run as single tasks: see the module docstring."""
    from orchestrator.sweep.run import metrics_window, prepare
    from orchestrator.sweep.worker import run_case

    rd, cs, _, shas = prepare(design(args.cases, args.stop_time), fmus)
    settings = dict(rd.settings.run_settings(), t_from=metrics_window(rd.settings)[0])
    futures = [client.submit(run_case, c.parameters, settings, shas, pure=False)
               for c in cs[:args.probe]]
    got = [f.result()["timing"] for f in futures]
    med = {k: statistics.median(g[k] for g in got)
           for k in ("case", "case_cpu", "stepping", "stepping_cpu")}
    share = statistics.median((g["case"] - g["stepping"]) / g["stepping"] for g in got)
    share_cpu = statistics.median((g["case_cpu"] - g["stepping_cpu"]) / g["stepping_cpu"]
                                  for g in got)
    return med, share, share_cpu


def one_config(fmus, n, args, tmp):
    from distributed import Client

    t0 = time.perf_counter()
    # what `spacerobot sweep --workers N` starts
    with local_cluster(n) as cluster, Client(cluster) as client:
        start = time.perf_counter() - t0
        # warm-up: a different seed, so the timed cases are all new
        run_sweep(design(2 * n, args.stop_time, seed=999), fmus, tmp / f"warm{n}",
                  client=client, progress=False, plots=[], log=None)
        dt, res = timed(fmus, args.cases, args.stop_time, tmp / f"w{n}", client=client)
        pr = probe(client, fmus, args) if args.probe else None
    return dt, start, res, pr


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--stop-time", type=float, default=2.0)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--build-dir", default=str(REPO / "build"))
    ap.add_argument("--serial", action="store_true", help="also run in-process without Dask")
    ap.add_argument("--probe", type=int, default=20,
                    help="cases rerun as single tasks for the overhead share (0: none)")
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
                dt, start, res, pr = one_config(fmus, n, args, tmp / f"r{rep}")
                times[n] = min(times.get(n, float("inf")), dt)
                print(f"  {n} worker(s)         : {dt:7.2f} s  ({dt / args.cases * 1e3:6.1f} "
                      f"ms/case, {args.cases / dt:5.2f} cases/s, {args.cases / dt / n:5.2f} "
                      f"cases/s per worker; cluster start {start:.1f} s), "
                      f"{res.counts['ok']} ok, load average {os.getloadavg()[0]:.2f}")
                per_case, in_worker = dt * n / args.cases, mean_case_wall(res)
                dask = (per_case - in_worker) / in_worker
                print(f"    around the worker (Dask, table): {per_case * 1e3:.1f} ms per case "
                      f"per worker vs {in_worker * 1e3:.1f} ms in the worker: {dask:+.1%}")
                if pr:
                    med, share, share_cpu = pr
                    print(f"    in the worker (median of {args.probe} single tasks): case "
                          f"{med['case'] * 1e3:.1f} ms wall / {med['case_cpu'] * 1e3:.1f} ms "
                          f"CPU, its stepping {med['stepping'] * 1e3:.1f} ms wall / "
                          f"{med['stepping_cpu'] * 1e3:.1f} ms CPU: overhead {share:+.1%} "
                          f"wall, {share_cpu:+.1%} CPU")
                    print(f"    overhead share of a case in the sweep: "
                          f"{(1 + share) * (1 + dask) - 1:+.1%} (wall), "
                          f"{(1 + share_cpu) * (1 + dask) - 1:+.1%} (worker CPU, Dask wall)")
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
