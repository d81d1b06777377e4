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
    add_progress_argument,
    arg,
    assignment,
    finish_run,
    integer,
    interrupted_exit,
    on_off,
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
    from spacerobot_build.build_fmus import build_all, fmi_versions

    output_dir(args.out)
    for version in fmi_versions(args.fmi):
        for p in build_all(args.out, shim=not args.no_shim, fmi_version=version):
            print(f"built {p}")
    return 0


def built_fmus(args, force: bool = False) -> dict:
    """The FMUs a run uses: the build of ``--fmi`` in ``--build-dir`` (built when stale),
    then ``--plant-fmu`` / ``--controller-fmu`` in their place (any FMI version: mixed
    loops). {'plant': Path, 'controller': Path}."""
    build_dir = Path(args.build_dir)
    paths = dict(ensure_built(build_dir, force=force, fmi_version=args.fmi))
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

    name = result_name(args.name)
    out = output_dir(args.out)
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
                           if args.progress else None)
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


def cmd_plot(args):
    from orchestrator.output import plots

    name = result_name(args.prefix, "--prefix")
    res = _load(args.result)
    out = output_dir(args.out or (Path(args.result) if Path(args.result).is_dir()
                                  else Path(args.result).parent))
    for p in (plots.plot_joint_tracking(res, out / f"{name}_joints.png"),
              plots.plot_rotor_tracking(res, out / f"{name}_rotors.png")):
        print(f"wrote {p}")
    return 0


def cmd_animate(args):
    from orchestrator.output import plots

    res = _load(args.result)
    geo = _geometry(res)
    out = Path(args.out or (Path(args.result) if Path(args.result).is_dir()
                            else Path(args.result).parent) / "robot.gif")
    if out.is_dir():
        raise ConfigurationError(f"--out {out} is a folder; give the GIF's file name")
    output_dir(out.parent, "the GIF's folder")
    if len(res.time) < 2:
        raise ConfigurationError(f"{args.result}: {len(res.time)} sample(s); an animation "
                                 f"needs at least 2")
    print(f"wrote {plots.animate(res, out, geo, fps=args.fps, duration=args.duration)}")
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
    from fmpy.validation import validate_fmu

    from orchestrator.checks import fmu_archive, native_problems
    from orchestrator.fmus import fmu_paths

    bad = 0
    for name, p in fmu_paths(Path(args.build_dir), args.fmi).items():
        if not p.exists():
            print(f"{name}: {p} missing (run 'spacerobot build')")
            bad += 1
            continue
        # an archive that cannot be loaded is reported, not handed to validate_fmu
        problems = fmu_archive(p, name)
        if not problems:
            problems = native_problems(p, name)
            try:
                problems += validate_fmu(str(p))
            except Exception as exc:  # noqa: BLE001 - fmpy raises many types on bad input
                problems = [f"fmpy.validation.validate_fmu failed: {type(exc).__name__}: {exc}"]
        print(f"{name}: {p.name}: {len(problems)} problem(s)")
        for pr in problems:
            print(f"  - {pr}")
        bad += len(problems)
    return 1 if bad else 0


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
    with INTERRUPT:
        report, status = run_paper(build_dir, out, stop_time=args.stop_time, step=args.step,
                                   fmus=fmus, progress=(lambda key, stop: RunProgress(
                                       f"paper {key}", stop)) if args.progress else None,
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
    p = sub.add_parser("build", help="build build/SpaceRobotPlant.fmu and FlexJointController.fmu")
    p.add_argument("--out", default=str(DEFAULT_BUILD), help="output folder (default: build/)")
    p.add_argument("--no-shim", action="store_true",
                   help="ship pythonfmu's binary without the FMI status shim (no C compiler "
                        "needed; bad inputs then give fmi2OK/fmi3OK with a logged message instead of "
                        "fmi2Error/fmi3Error, and neither the GUID nor the resource URI is checked)")
    p.add_argument("--fmi", default="2", metavar="2|3|all",
                   help="FMI version: 2 (pythonfmu, into --out), 3 (pythonfmu3: Co-Simulation "
                        "FMUs, the plant also Model Exchange, into --out/fmi3) or all "
                        "(default: 2)")
    p.set_defaults(fn=cmd_build)

    p = sub.add_parser("simulate", help="run one closed-loop co-simulation through the FMUs")
    p.add_argument("--tau-f", type=on_off("--tau-f"), default=None, metavar="on|off",
                   help="fast controller tau_f (VDFC, eq 6) on or off (default on)")
    p.add_argument("--nn", type=on_off("--nn"), default=None, metavar="on|off",
                   help="RBF network + robust term on or off (off: Kv*s baseline)")
    p.add_argument("--step", type=seconds("--step"), default=experiment.STEP_SIZE,
                   help="base communication step [s]")
    p.add_argument("--plant-step", type=seconds("--plant-step"), default=None,
                   help="plant communication step [s], a multiple of --step (default --step)")
    p.add_argument("--controller-step", type=seconds("--controller-step"), default=None,
                   help="controller communication step [s], a multiple of --step")
    p.add_argument("--plant-substep", type=seconds("--plant-substep"), default=None,
                   help="largest internal RK4 step of the plant [s] (default 1e-3)")
    p.add_argument("--stop-time", type=seconds("--stop-time"), default=experiment.STOP_TIME,
                   help="[s]")
    p.add_argument("--output-interval", type=seconds("--output-interval"), default=1e-2,
                   help="recording interval [s]")
    p.add_argument("--record", action="append", metavar="FMU.VAR[,...]",
                   help="record only these signals (plus those the metrics and the divergence "
                        "check need); default: every output of both FMUs")
    p.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default="gauss-seidel")
    p.add_argument("--set", type=assignment(), action="append", metavar="NAME=VALUE",
                   help="set a parameter of either FMU; NAME or plant.NAME / controller.NAME "
                        "when both have it (e.g. plant.K1 stiffness vs controller.K1 gain)")
    p.add_argument("--name", default="run", help="result file stem")
    p.add_argument("--out", default="results", help="output folder")
    p.add_argument("--build-dir", default=str(DEFAULT_BUILD))
    add_progress_argument(p)
    _fmu_arguments(p)
    p.add_argument("--plant-interface", choices=PLANT_INTERFACES, default="cs",
                   help="cs: the plant as co-simulation FMU (default); me: the FMI 3.0 Model "
                        "Exchange plant, integrated by fmpy's CVode between the controller's "
                        "samples (needs --fmi 3; much slower, see README)")
    p.add_argument("--rtol", type=arg(values.to_real, "--rtol"), default=None,
                   help="CVode relative tolerance of the Model Exchange plant (default 1e-8)")
    p.set_defaults(fn=cmd_simulate)

    p = sub.add_parser("plot", help="PNG figures like the paper's Figs 3-6 from a result")
    p.add_argument("result", help="result CSV (or folder holding one)")
    p.add_argument("--out", default=None, help="output folder (default: beside the result)")
    p.add_argument("--prefix", default="fig")
    p.set_defaults(fn=cmd_plot)

    p = sub.add_parser("animate", help="GIF of the base and arm moving")
    p.add_argument("result")
    p.add_argument("--out", default=None, help="GIF path")
    p.add_argument("--fps", type=integer("--fps", 1), default=20)
    p.add_argument("--duration", type=seconds("--duration"), default=None,
                   help="animate only [0, T] s")
    p.set_defaults(fn=cmd_animate)

    p = sub.add_parser("report", help="metrics table of one or more results")
    p.add_argument("results", nargs="+")
    p.add_argument("--json", action="store_true", help="also print the metrics as JSON")
    p.set_defaults(fn=cmd_report)

    p = sub.add_parser("validate", help="fmpy.validation.validate_fmu on the built FMUs")
    p.add_argument("--build-dir", default=str(DEFAULT_BUILD))
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="which build to validate: 2 (default) or 3 (the FMI 3.0 FMUs in fmi3/)")
    p.set_defaults(fn=cmd_validate)

    p = sub.add_parser("paper", help="main job: build if needed, run all paper cases, write "
                                     "figures and report.md")
    p.add_argument("--out", default="paper_results",
                   help="folder for the case results, figures and report.md (default: %(default)s)")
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
    add_progress_argument(p, "a case")
    _fmu_arguments(p, mixed=False)
    p.set_defaults(fn=cmd_paper)


def _fmu_arguments(p, mixed: bool = True) -> None:
    """--fmi (which build of --build-dir), and for simulate --plant-fmu/--controller-fmu."""
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version of the FMUs to build and run: 2 (FMI 2.0, default) or 3 "
                        "(FMI 3.0 co-simulation)")
    if mixed:
        p.add_argument("--plant-fmu", default=None, metavar="PATH",
                       help="run this plant FMU instead of the build's (FMI 2.0 or 3.0: mixed "
                            "loops)")
        p.add_argument("--controller-fmu", default=None, metavar="PATH",
                       help="run this controller FMU instead of the build's (FMI 2.0 or 3.0)")

