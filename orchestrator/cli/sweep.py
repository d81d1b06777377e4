"""``spacerobot sweep``: the arguments of a parameter study (the study itself: orchestrator.sweep).

Dask is imported only when a sweep runs (:func:`cmd_sweep`), not to build the parser.
"""
from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path

from orchestrator.cli.common import (
    EXIT_INCOMPLETE,
    assignment,
    integer,
    interrupted_exit,
    seconds,
    signal_requested,
)
from orchestrator.errors import ConfigurationError, WorkersLost
from orchestrator.sweep.design import (
    DEFAULT_MAX_CASES,
    DEFAULT_PLOTS,
    METHODS,
    Axis,
    Design,
    design_from_toml,
    grid_values,
    random_dist,
)


def _kv(text: str, what: str):
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"{what} expects NAME=SPEC, got {text!r}")
    return name.strip(), value.strip()


def _grid_arg(text):
    """NAME=SPEC of a grid axis; its values are made later (design_from_args), once the
    limit on the design's size (--max-cases) is known."""
    return _kv(text, "--grid")


def _random_arg(text):
    name, spec = _kv(text, "--random")
    try:
        return random_dist(name, spec)
    except ConfigurationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None




EPILOG = """\
parameter names: plant.NAME, controller.NAME, or a NAME that only one FMU has
(K1 is in both: plant.K1 is a joint stiffness, controller.K1 an adaptation gain).
grid specs:   NAME=v1,v2,...   NAME=lo:hi:n   NAME=lo:hi:n:log
random specs: NAME=lo:hi (uniform)   NAME=lo:hi:log   NAME=normal:mean:std   NAME=v1,v2 (choice)
tied parameters take the same value in each case: --grid plant.K1,plant.K2=50:1000:6:log
examples:
  spacerobot sweep --grid m_payload=0:20:5 --grid plant.K1=50:1000:6:log --stop-time 10
  spacerobot sweep --random m_payload=0:20 --random plant.K1=50:1000 --samples 500 --seed 1
  spacerobot sweep study.toml --scheduler tcp://10.0.0.5:8786
A rerun of the same command resumes: cases already in OUT/sweep.csv are not run again.
"""


def register(subparsers):
    p = subparsers.add_parser(
        "sweep", help="parameter study (grid / Monte Carlo) on Dask: one table of metrics",
        description=textwrap.fill(
            "Run a grid or seeded random design over plant and controller parameters, each "
            "case a co-simulation through the FMUs in Dask worker processes (a local cluster "
            "by default, --scheduler for an existing one). Writes OUT/sweep.csv (inputs, "
            "metrics, status, wall time; appended as cases finish, so an interrupted sweep "
            "resumes), OUT/sweep.json and OUT/plot_METRIC.png.", 79),
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", nargs="?", default=None,
                   help="TOML file with [sweep], [fixed], [grid], [random] tables; command "
                        "line options add to or override it")
    g = p.add_argument_group("design")
    g.add_argument("--grid", type=_grid_arg, action="append", default=[], metavar="NAME=SPEC",
                   help="a grid axis (the cases are the product of all axes)")
    g.add_argument("--random", type=_random_arg, action="append", default=[],
                   metavar="NAME=SPEC", help="a random parameter, drawn --samples times")
    g.add_argument("--samples", type=integer("--samples", 1), default=None,
                   help="number of random draws (per grid point when there are grid axes)")
    g.add_argument("--seed", type=integer("--seed", 0), default=None, help="seed of the draws (default 0)")
    g.add_argument("--method", choices=METHODS, default=None,
                   help="mc: independent draws (default); lhs: Latin hypercube")
    g.add_argument("--set", type=assignment("--set"), action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter held fixed for every case")
    g.add_argument("--max-cases", type=integer("--max-cases", 1), default=None, metavar="N",
                   help=f"refuse a design of more than N cases, before any is made (default "
                        f"{DEFAULT_MAX_CASES:,}; max_cases in [sweep])")
    s = p.add_argument_group("simulation of each case")
    s.add_argument("--stop-time", type=seconds("--stop-time"), default=None,
                   help="[s] (default 20)")
    s.add_argument("--step", type=seconds("--step"), default=None,
                   help="base communication step [s] (default 1e-3)")
    s.add_argument("--plant-step", type=seconds("--plant-step"), default=None)
    s.add_argument("--controller-step", type=seconds("--controller-step"),
                   default=None)
    s.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default=None)
    s.add_argument("--output-interval", type=seconds("--output-interval"),
                   default=None,
                   help="recording interval [s] (default 1e-2)")
    s.add_argument("--t-from", type=seconds("--t-from", positive=False),
                   default=None,
                   help="start of the window of the RMS/max metrics [s] (default 2)")
    r = p.add_argument_group("execution and output")
    r.add_argument("--out", default=None, help="output folder (default sweep_results)")
    r.add_argument("--workers", type=integer("--workers", 0), default=None,
                   help="local worker processes, one thread each (default: one per core; "
                        "0: run in this process without Dask)")
    r.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="use an existing Dask cluster, e.g. tcp://host:8786")
    r.add_argument("--connect-timeout", type=seconds("--connect-timeout"), default=None,
                   metavar="SECONDS",
                   help="give up connecting to --scheduler after this long (default 20 s)")
    r.add_argument("--restart-workers", action="store_true",
                   help="restart the cluster's workers if one has run another build of the "
                        "FMUs (a worker process keeps the first build's Python code)")
    r.add_argument("--case-timeout", type=seconds("--case-timeout", positive=False), default=None, metavar="SECONDS",
                   help="wall-time limit of one case; a case past it is a 'timeout' row and "
                        "its worker is freed (default: max(60 s, 30 x stop time); 0: none)")
    r.add_argument("--retry-failed", action="store_true",
                   help="rerun the cases of the table whose status is not ok")
    r.add_argument("--overwrite", action="store_true",
                   help="start afresh (the old table is kept as sweep.csv.bak)")
    r.add_argument("--plot", action="append", default=None, metavar="METRIC",
                   help="metric column to plot (repeatable or comma separated; default "
                        f"{','.join(DEFAULT_PLOTS)})")
    r.add_argument("--plot-axes", default=None, metavar="X[,Y]",
                   help="parameters on the plot axes (default: the first two grid axes)")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--parquet", action="store_true", help="also write sweep.parquet (pyarrow)")
    r.add_argument("--dry-run", action="store_true",
                   help="list the cases and columns; run nothing")
    r.add_argument("--plot-only", action="store_true",
                   help="run nothing: rewrite the table and plot what it holds")
    r.add_argument("--no-progress", action="store_true")
    r.add_argument("--build-dir", default=None, help="folder of the FMUs (default build/; "
                                                     "built if missing or stale)")
    p.set_defaults(fn=cmd_sweep)
    return p


def _read_toml(path: Path) -> dict:
    if not path.is_file():
        raise ConfigurationError(f"sweep file not found: {path}")
    try:
        import tomllib
    except ImportError:  # Python 3.10
        try:
            import tomli as tomllib
        except ImportError:
            raise ConfigurationError("reading TOML on Python 3.10 needs tomli "
                                     "(pip install tomli)") from None
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigurationError(f"{path}: not a TOML file (not UTF-8 text: byte "
                                 f"{exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{path}: invalid TOML: {exc}") from None


def design_from_args(args) -> tuple[Design, dict]:
    max_cases = args.max_cases
    if args.config:
        data = _read_toml(Path(args.config))
        design, run = design_from_toml(data, max_cases)
        if max_cases is None:
            max_cases = design.max_cases
    else:
        design, run = Design(), {}
    if max_cases is None:
        max_cases = DEFAULT_MAX_CASES
    design.max_cases = max_cases
    grid = {ax.name: ax for ax in design.grid}
    for name, spec in args.grid:
        grid[name] = Axis(name, grid_values(name, spec, max_cases))
    rnd = {d.name: d for d in design.random}
    for d in args.random:
        rnd[d.name] = d
    design.grid, design.random = list(grid.values()), list(rnd.values())
    for name, value in args.set:
        design.fixed[name] = value
    for attr, val in (("samples", args.samples), ("seed", args.seed), ("method", args.method)):
        if val is not None:
            setattr(design, attr, val)
    st = design.settings
    for attr, val in (("stop_time", args.stop_time), ("base_step", args.step),
                      ("plant_step", args.plant_step), ("controller_step", args.controller_step),
                      ("algorithm", args.algorithm), ("output_interval", args.output_interval),
                      ("t_from", args.t_from)):
        if val is not None:
            setattr(st, attr, val)
    for key in ("out", "workers", "scheduler", "build_dir", "plot_axes"):
        v = getattr(args, key)
        if v is not None:
            run[key] = v
    if args.plot is not None:
        run["plot"] = args.plot
    if args.parquet:
        run["parquet"] = True
    design.check_size()         # before the FMUs are built or read (a --dry-run too)
    return design, run


def cmd_sweep(args):
    from orchestrator.fmus import DEFAULT_BUILD, ensure_built
    from orchestrator.sweep.run import (
        ROLES,
        STATUSES,
        TABLE,
        check_workers,
        run_sweep,
        scheduler_address,
    )

    design, run = design_from_args(args)
    if run.get("scheduler") is not None:
        run["scheduler"] = scheduler_address(run["scheduler"])
    elif not args.dry_run:
        check_workers(run.get("workers"))
    if not design.grid and not design.random:
        raise ConfigurationError("nothing to sweep: give --grid NAME=SPEC and/or --random "
                                 "NAME=SPEC, or a TOML file with [grid] / [random] "
                                 "(spacerobot sweep --help)")
    build_dir = Path(run.get("build_dir") or DEFAULT_BUILD)
    if args.build_dir is None and run.get("build_dir") is None:
        paths = ensure_built(build_dir)
    else:
        from orchestrator.cosim.system import fmu_paths

        paths = fmu_paths(build_dir)
    fmus = {r: paths[r] for r in ROLES}
    out = Path(run.get("out") or "sweep_results")
    if not args.dry_run:
        from orchestrator.checks import output_dir

        output_dir(out)
    plots = [] if args.no_plots else _split_list(run.get("plot") or list(DEFAULT_PLOTS))
    axes = _split_list(run.get("plot_axes")) if run.get("plot_axes") else None
    if args.dry_run:
        return _dry_run(design, fmus, out)
    workers = run.get("workers")
    if workers is not None and not (isinstance(workers, int) and workers >= 0):
        raise ConfigurationError(f"workers must be an integer >= 0, got {workers!r}")
    try:
        res = run_sweep(design, fmus, out, scheduler=run.get("scheduler"), workers=workers,
                        retry_failed=args.retry_failed, overwrite=args.overwrite,
                        restart_workers=args.restart_workers,
                        progress=not args.no_progress, plots=plots, plot_axes=axes,
                        parquet=bool(run.get("parquet")), run=not args.plot_only,
                        case_timeout=args.case_timeout,
                        connect_timeout=args.connect_timeout)
    except KeyboardInterrupt as exc:
        print(f"\nspacerobot sweep: interrupted; the finished cases are in {out / TABLE}: "
              f"run the same command again to resume", file=sys.stderr)
        return interrupted_exit(exc)
    except WorkersLost as exc:
        print(f"spacerobot sweep: error: {exc}", file=sys.stderr)
        return EXIT_INCOMPLETE
    c = res.counts
    if res.interrupted or signal_requested():
        print(f"spacerobot sweep: interrupted after {res.ran} case(s) of this run; "
              f"{sum(c.values())} of {res.total} are in {res.table} (the interrupted ones are "
              f"not recorded): run the same command again to resume", file=sys.stderr)
        return interrupted_exit()
    print(f"sweep: {res.total} cases ({res.skipped} from an earlier run, {res.ran} run): "
          + ", ".join(f"{c[s]} {s}" for s in STATUSES if c[s]) + f" in {res.wall_time:.1f} s")
    missing = res.total - sum(c.values())
    if missing:
        print(f"sweep: {missing} case(s) have no row yet (--plot-only)")
    print(f"wrote {res.table} and {res.meta}" +
          (f" and {res.parquet}" if res.parquet else ""))
    for pth in res.plots:
        print(f"wrote {pth}")
    recorded = sum(c.values())
    if recorded and c["failed"] + c["error"] == recorded:
        # a study of which no case gave a result (an FMU or kernel that fails every case);
        # a case past --case-timeout is the user's own limit: its row is a result
        print("INCOMPLETE: every case of the sweep failed ("
              + ", ".join(f"{c[s]} {s}" for s in STATUSES if c[s]) + ")"
              + (f"; the first error: {res.first_error}" if res.first_error else ""),
              file=sys.stderr)
        return EXIT_INCOMPLETE
    return 0


def _split_list(v):
    items = v if isinstance(v, (list, tuple)) else [v]
    return [x.strip() for it in items for x in str(it).split(",") if x.strip()]


def _dry_run(design, fmus, out):
    from orchestrator.sweep.run import TABLE, columns_of, prepare
    from orchestrator.sweep.table import read

    rd, cs, dup, shas = prepare(design, fmus)
    cols, inputs, mcols = columns_of(rd)
    header, rows = read(Path(out) / TABLE)
    done = {r["case_id"] for r in rows} if header == cols else set()
    print(f"{len(cs)} cases" + (f" ({dup} duplicates dropped)" if dup else "") +
          f", {sum(c.case_id in done for c in cs)} already in {Path(out) / TABLE}")
    print("inputs:  " + ", ".join(inputs))
    print("metrics: " + ", ".join(mcols))
    for c in cs[:10]:
        print(f"  {c.index:5d} {c.case_id} " +
              " ".join(f"{k}={v}" for k, v in c.parameters.items() if k in rd.varied))
    if len(cs) > 10:
        print(f"  ... {len(cs) - 10} more")
    return 0
