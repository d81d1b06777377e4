"""The run, result and FMU commands: build, simulate, plot, animate, report, validate, paper.

Argument parsing only: each command checks its arguments and output paths
first, then calls the orchestrator (imported when the command runs).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from fmu_runtime import experiment
from orchestrator import values
from orchestrator.checks import output_dir, result_name
from orchestrator.cli.common import (
    EXIT_INCOMPLETE,
    EXIT_OK,
    RunProgress,
    add_overwrite_argument,
    add_progress_argument,
    arg,
    assignment,
    finish_run,
    free_name,
    integer,
    interrupted_exit,
    notice,
    on_off,
    progress_on,
    refuse_existing,
    seconds,
)
from orchestrator.cosim.system import PLANT_INTERFACES
from orchestrator.errors import ConfigurationError
from orchestrator.fmus import DEFAULT_BUILD, ensure_built
from orchestrator.processes import default_jobs


def _geometry(res) -> dict:
    """Lever arms b0, L1, L2 [m] of a result's plant: its recorded parameters, else the
    plant table's defaults (fmu_plant/interface.py)."""
    from fmu_plant.interface import PARAMETERS

    geo = {v["name"]: v["start"] for v in PARAMETERS if v["name"] in ("b0", "L1", "L2")}
    params = res.meta.get("fmus", {}).get("plant", {}).get("parameters", {})
    geo.update({k: float(v) for k, v in params.items() if k in geo})
    return geo


def cmd_build(args):
    import time

    from spacerobot_build.build_fmus import PACKAGES, build_fmu, fmi_versions

    output_dir(args.out)
    verbose = progress_on(args)
    for version in fmi_versions(args.fmi):
        for package in PACKAGES.values():
            if verbose:
                notice(f"build: {package} (FMI {version}.0) ...")
            t0 = time.perf_counter()
            p = build_fmu(package, args.out, shim=not args.no_shim, fmi_version=version)
            print(f"built {p}" + (f" ({time.perf_counter() - t0:.0f} s)" if verbose else ""))
    return 0


def built_fmus(args, force: bool = False) -> dict:
    """The FMUs a run uses: the build of ``--fmi`` in ``--build-dir`` (built when stale),
    then ``--plant-fmu`` / ``--controller-fmu`` in their place (any FMI version: mixed
    loops). {'plant': Path, 'controller': Path}."""
    build_dir = Path(args.build_dir)
    paths = dict(ensure_built(build_dir, force=force, fmi_version=args.fmi, log=notice))
    for role in ("plant", "controller"):
        chosen = getattr(args, f"{role}_fmu", None)
        if chosen is not None:
            paths[role] = Path(chosen)
    if getattr(args, "plant_interface", "cs") == "me":
        paths["plant"] = Path(getattr(args, "plant_fmu", None) or paths.get("plant_me")
                              or paths["plant"])
    return paths


def _check_interface(args):
    if args.plant_interface == "me" and args.fmi != 3 and args.plant_fmu is None:
        raise ConfigurationError("--plant-interface me runs the FMI 3.0 Model Exchange plant: "
                                 "add --fmi 3 (or give it with --plant-fmu)")
    if args.rtol is not None and args.plant_interface != "me":
        raise ConfigurationError("--rtol is the Model Exchange plant's solver tolerance: use it "
                                 "with --plant-interface me")


def scenario_from_args(args):
    from orchestrator.cosim.system import Scenario

    params = {}
    if args.tau_f is not None:
        params["controller.enable_fast"] = args.tau_f
    if args.nn is not None:
        params["controller.enable_nn"] = args.nn
    if args.plant_substep is not None:
        params["plant.max_substep"] = args.plant_substep
    for name, value in args.set or []:
        params[name] = value
    return Scenario(name=args.name, stop_time=args.stop_time, base_step=args.step,
                    plant_step=args.plant_step, controller_step=args.controller_step,
                    algorithm=args.algorithm, output_interval=args.output_interval,
                    parameters=params)


def cmd_simulate(args):
    from orchestrator.analysis import metrics
    from orchestrator.cosim.master import INTERRUPT
    from orchestrator.cosim.system import run_scenario
    from orchestrator.output.results import write_result

    name = None if args.name is None else result_name(args.name)
    out = output_dir(args.out)
    if name is None:
        name = free_name(out, "run")
    else:
        refuse_existing([out / f"{name}.csv", out / f"{name}.json"], args.overwrite)
    _check_interface(args)
    fmus = built_fmus(args)
    sc = scenario_from_args(args)
    record = None
    if args.record:
        chosen = [n.strip() for item in args.record for n in item.split(",") if n.strip()]
        record = list(dict.fromkeys(chosen + list(metrics.REQUIRED) + list(sc.bounds)))
    with INTERRUPT:       # a Ctrl-C from here on stops the run and still writes the result
        res = run_scenario(sc, fmus=fmus, record=record, plant_interface=args.plant_interface,
                           rtol=args.rtol, progress=RunProgress("simulate", sc.stop_time)
                           if progress_on(args) else None)
        m = metrics.compute(res)
        paths = write_result(res, out, name, extra={"scenario": sc.__dict__, "metrics": m})
    print(f"wrote {paths['csv']} and {paths['json']} ({len(res.time)} samples, "
          f"{res.wall_time:.2f} s wall)")
    from orchestrator.output.report import metrics_table

    print(metrics_table({name: m}))
    return finish_run(res, name)


def _load(path):
    from orchestrator.analysis.metrics import REQUIRED
    from orchestrator.output.results import read_result

    res = read_result(path)
    missing = [k for k in REQUIRED if k not in res.data]
    if missing:
        raise ConfigurationError(f"{path}: no column(s) {', '.join(missing)}; plot, animate and "
                                 f"report need a result of 'spacerobot simulate'")
    return res


def _csv_of(path) -> Path:
    """The result CSV a path names: the file, or the one CSV of a folder (read_result
    refuses a folder holding several)."""
    p = Path(path)
    return next(iter(sorted(p.glob("*.csv"))), p) if p.is_dir() else p


def cmd_plot(args):
    from orchestrator.output import plots

    if args.prefix is not None:
        result_name(args.prefix, "--prefix")
    res = _load(args.result)
    csv = _csv_of(args.result)
    name = args.prefix if args.prefix is not None else csv.stem
    out = output_dir(args.out or csv.parent)
    files = (out / f"{name}_joints.png", out / f"{name}_rotors.png")
    refuse_existing(files, args.overwrite)
    for p in (plots.plot_joint_tracking(res, files[0]), plots.plot_rotor_tracking(res, files[1])):
        print(f"wrote {p}")
    return 0


def cmd_animate(args):
    from orchestrator.output import plots

    res = _load(args.result)
    geo = _geometry(res)
    csv = _csv_of(args.result)
    out = Path(args.out or csv.with_suffix(".gif"))
    if out.is_dir():
        raise ConfigurationError(f"--out {out} is a folder; give the GIF's file name")
    refuse_existing([out], args.overwrite)
    output_dir(out.parent, "the GIF's folder")
    if len(res.time) < 2:
        raise ConfigurationError(f"{args.result}: {len(res.time)} sample(s); an animation "
                                 f"needs at least 2")
    last = res.time[-1] if args.duration is None else min(res.time[-1], args.duration)
    progress = RunProgress("animate", last) if progress_on(args) else None
    print(f"wrote {plots.animate(res, out, geo, fps=args.fps, duration=args.duration, progress=progress)}")
    return 0


def cmd_report(args):
    from orchestrator.analysis import metrics
    from orchestrator.output.report import metrics_table

    table = {}
    for r in args.results:
        res = _load(r)
        table[Path(r).stem if not Path(r).is_dir() else Path(r).name] = metrics.compute(res)
    print(metrics_table(table))
    if args.json:
        print(json.dumps(table, indent=2))
    return 0


def cmd_validate(args):
    from orchestrator.checks import fmu_problems
    from orchestrator.fmus import fmu_paths

    if args.paths:
        missing = [p for p in args.paths if not Path(p).exists()]
        if missing:
            raise ConfigurationError(f"{', '.join(missing)}: no such file")
        targets = [(None, Path(p)) for p in args.paths]
    else:
        targets = list(fmu_paths(Path(args.build_dir), args.fmi).items())
    bad = 0
    for name, p in targets:
        if name is not None and not p.exists():
            print(f"{name}: {p} missing (run 'spacerobot build')")
            bad += 1
            continue
        if _is_ssp(p):
            from orchestrator.interop.ssp import validate_ssp

            problems = validate_ssp(p)
        else:
            problems = fmu_problems(p, name or "FMU")
        print(f"{name + ': ' + p.name if name else p}: {len(problems)} problem(s)")
        for pr in problems:
            print(f"  - {pr}")
        bad += len(problems)
    return 1 if bad else 0


def _is_ssp(path: Path) -> bool:
    """An SSP archive: named .ssp, or a zip holding SystemStructure.ssd."""
    import zipfile

    if path.suffix.lower() == ".ssp":
        return True
    try:
        with zipfile.ZipFile(path) as z:
            return "SystemStructure.ssd" in z.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def cmd_paper(args):
    from orchestrator.cosim.master import INTERRUPT
    from orchestrator.paper import run_paper

    out = output_dir(args.out)
    n = args.stop_time / args.step
    if round(n) < 1 or abs(round(n) - n) > 1e-9 * max(1.0, n):
        raise ConfigurationError(f"--stop-time {args.stop_time} s is not a positive multiple "
                                 f"of --step {args.step} s")
    build_dir = Path(args.build_dir)
    fmus = built_fmus(args, force=args.rebuild)
    if (out / "report.md").exists():       # the paper job's folder: replaced, never silently
        print(f"spacerobot paper: {out} holds an earlier paper run: its files are replaced "
              f"(--out names another folder)", file=sys.stderr)
    with INTERRUPT:
        report, status = run_paper(build_dir, out, stop_time=args.stop_time, step=args.step,
                                   fmus=fmus, progress=(lambda key, stop: RunProgress(
                                       f"paper {key}", stop)) if progress_on(args) else None,
                                   jobs=args.jobs)
    print(f"wrote {report}")
    if status == "interrupted":
        print(f"INTERRUPTED: the finished cases and the interrupted one are in {out}; the "
              f"report lists which (run 'spacerobot paper' again for all of them)",
              file=sys.stderr)
        return interrupted_exit()
    if status != "ok":
        print(f"INCOMPLETE: {status}", file=sys.stderr)
        return EXIT_INCOMPLETE
    return EXIT_OK


def register(sub) -> None:
    """Add the commands of this module to the ``spacerobot`` parser."""
    p = sub.add_parser("build", help="build SpaceRobotPlant.fmu and FlexJointController.fmu",
                       description="Build both FMUs into --out (a source checkout: the "
                                   "repository's build/; installed: build/ in the working "
                                   "folder, never site-packages).")
    p.add_argument("--out", default=str(DEFAULT_BUILD), help="output folder")
    p.add_argument("--no-shim", action="store_true",
                   help="ship pythonfmu's binary without the FMI status shim (no C compiler "
                        "needed; bad inputs then give fmi2OK/fmi3OK with a logged message instead of "
                        "fmi2Error/fmi3Error, and neither the GUID nor the resource URI is checked)")
    p.add_argument("--fmi", default="2", metavar="2|3|all",
                   help="FMI version: 2 (pythonfmu, into --out), 3 (pythonfmu3: Co-Simulation "
                        "FMUs, the plant also Model Exchange, into --out/fmi3) or all")
    add_progress_argument(p, "a line per FMU built")
    p.set_defaults(fn=cmd_build)

    p = sub.add_parser("simulate", help="run one closed-loop co-simulation through the FMUs",
                       description="Run plant and controller FMUs in closed loop and write "
                                   "OUT/NAME.csv and OUT/NAME.json. Without --name a run never "
                                   "replaces another: it is 'run', or 'run-2', 'run-3', ... if "
                                   "taken; an existing --name is refused without --overwrite.")
    p.add_argument("--tau-f", type=on_off("--tau-f"), default=None, metavar="on|off",
                   help="fast controller tau_f (VDFC, eq 6) on or off (default on)")
    p.add_argument("--nn", type=on_off("--nn"), default=None, metavar="on|off",
                   help="RBF network + robust term on or off (off: Kv*s baseline; default on)")
    p.add_argument("--step", type=seconds("--step"), default=experiment.STEP_SIZE,
                   help="base communication step [s]")
    p.add_argument("--plant-step", type=seconds("--plant-step"), default=None,
                   help="plant communication step [s], a multiple of --step (default --step)")
    p.add_argument("--controller-step", type=seconds("--controller-step"), default=None,
                   help="controller communication step [s], a multiple of --step (default "
                        "--step)")
    p.add_argument("--plant-substep", type=seconds("--plant-substep"), default=None,
                   help="largest internal RK4 step of the plant [s] (default 1e-3)")
    p.add_argument("--stop-time", type=seconds("--stop-time"), default=experiment.STOP_TIME,
                   help="[s]")
    p.add_argument("--output-interval", type=seconds("--output-interval"), default=1e-2,
                   help="recording interval [s]")
    p.add_argument("--record", action="append", metavar="FMU.VAR[,...]",
                   help="record only these signals (plus those the metrics and the divergence "
                        "check need); default: every output of both FMUs")
    p.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="gauss-seidel: the controller sees the plant's outputs of the same "
                        "communication point; jacobi: both FMUs step from the previous point's "
                        "values")
    p.add_argument("--set", type=assignment(), action="append", metavar="NAME=VALUE",
                   help="set a parameter of either FMU; NAME or plant.NAME / controller.NAME "
                        "when both have it (e.g. plant.K1 stiffness vs controller.K1 gain); "
                        "default: the paper's values")
    p.add_argument("--name", default=None,
                   help="result file stem (default: run, or run-2, run-3, ... if taken)")
    p.add_argument("--out", default="results", help="output folder")
    add_overwrite_argument(p, "OUT/NAME.csv and .json")
    p.add_argument("--build-dir", default=str(DEFAULT_BUILD),
                   help="folder of the FMUs, built there if missing or stale")
    add_progress_argument(p)
    _fmu_arguments(p)
    p.add_argument("--plant-interface", choices=PLANT_INTERFACES, default="cs",
                   help="cs: the plant as co-simulation FMU; me: the FMI 3.0 Model "
                        "Exchange plant, integrated by fmpy's CVode between the controller's "
                        "samples (needs --fmi 3; much slower, see README)")
    p.add_argument("--rtol", type=arg(values.to_real, "--rtol"), default=None,
                   help="CVode relative tolerance of the Model Exchange plant (default 1e-8)")
    p.set_defaults(fn=cmd_simulate)

    p = sub.add_parser("plot", help="PNG figures like the paper's Figs 3-6 from a result",
                       description="Write PREFIX_joints.png and PREFIX_rotors.png; an existing "
                                   "file is refused without --overwrite.")
    p.add_argument("result", help="result CSV (or a folder holding exactly one)")
    p.add_argument("--out", default=None, help="output folder (default: beside the result)")
    p.add_argument("--prefix", default=None,
                   help="file name prefix (default: the result's stem, e.g. run-2)")
    add_overwrite_argument(p, "the PNG files")
    p.set_defaults(fn=cmd_plot)

    p = sub.add_parser("animate", help="GIF of the base and arm moving",
                       description="Write a GIF of the result (about 20 s for a 20 s run); an "
                                   "existing file is refused without --overwrite.")
    p.add_argument("result", help="result CSV (or a folder holding exactly one)")
    p.add_argument("--out", default=None,
                   help="GIF path (default: beside the result, its stem with .gif)")
    p.add_argument("--fps", type=integer("--fps", 1), default=20, help="frames per second")
    p.add_argument("--duration", type=seconds("--duration"), default=None,
                   help="animate only [0, T] s (default: the whole result)")
    add_overwrite_argument(p, "the GIF")
    add_progress_argument(p, "a line each time the frames pass another 5 %% of the "
                                 "animated time")
    p.set_defaults(fn=cmd_animate)

    p = sub.add_parser("report", help="metrics table of one or more results")
    p.add_argument("results", nargs="+",
                   help="result CSVs (or folders holding exactly one each)")
    p.add_argument("--json", action="store_true", help="also print the metrics as JSON")
    p.set_defaults(fn=cmd_report)

    p = sub.add_parser("validate", help="check FMUs or SSPs (any, or the built ones) and list "
                                        "every problem",
                       description="Check each FMU or SSP archive given (ours or another "
                                   "tool's): an FMU as an archive (zip, modelDescription.xml, "
                                   "a binary for this platform, whole shared libraries) and "
                                   "with fmpy.validation.validate_fmu; an SSP as "
                                   "'validate-ssp' does. Without a path: the FMUs of "
                                   "--build-dir. Exit 1 if any problem was found.")
    p.add_argument("paths", nargs="*", metavar="PATH",
                   help=".fmu or .ssp files (default: the build's two FMUs)")
    p.add_argument("--build-dir", default=str(DEFAULT_BUILD),
                   help="the build to validate when no PATH is given")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="which build to validate: 2 or 3 (the FMI 3.0 FMUs in fmi3/)")
    p.set_defaults(fn=cmd_validate)

    p = sub.add_parser("paper", help="main job: build if needed, run all paper cases, write "
                                     "figures and report.md")
    p.add_argument("--out", default="paper_results",
                   help="folder for the case results, figures and report.md (default: "
                        "%(default)s); an earlier paper run there is replaced, and the "
                        "command says so")
    p.add_argument("--build-dir", default=str(DEFAULT_BUILD),
                   help="folder of the FMUs, built there if missing or stale (default: %(default)s)")
    p.add_argument("--stop-time", type=seconds("--stop-time"), default=experiment.STOP_TIME,
                   help="simulated time per case, s (default: %(default)s, the paper's)")
    p.add_argument("--step", type=seconds("--step"), default=experiment.STEP_SIZE,
                   help="communication step of plant and controller, s (default: %(default)s)")
    p.add_argument("--rebuild", action="store_true", help="rebuild the FMUs even if they are current")
    p.add_argument("--jobs", type=integer("--jobs", 1), default=default_jobs(),
                   help="worker processes for the cases and figures, 1: all in this process "
                        "(default: %(default)s, the processors available; same files)")
    add_progress_argument(p, "a line each time a case passes another 5 %% of its stop "
                                 "time")
    _fmu_arguments(p, mixed=False)
    p.set_defaults(fn=cmd_paper)


def _fmu_arguments(p, mixed: bool = True) -> None:
    """--fmi (which build of --build-dir), and for simulate --plant-fmu/--controller-fmu."""
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version of the FMUs to build and run: 2 (FMI 2.0) or 3 "
                        "(FMI 3.0 co-simulation)")
    if mixed:
        p.add_argument("--plant-fmu", default=None, metavar="PATH",
                       help="run this plant FMU instead of the build's (FMI 2.0 or 3.0: mixed "
                            "loops; default: the build's)")
        p.add_argument("--controller-fmu", default=None, metavar="PATH",
                       help="run this controller FMU instead of the build's (FMI 2.0 or 3.0; "
                            "default: the build's)")

