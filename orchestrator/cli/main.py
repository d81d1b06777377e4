"""Command line ``spacerobot``: build, simulate, plot, animate, report, validate, paper."""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from orchestrator.errors import ConfigurationError
from orchestrator.fmus import DEFAULT_BUILD, ensure_built

# modules that add sub-commands: each defines register(subparsers)
EXTRA_COMMANDS: tuple = ("orchestrator.sweep.run", "orchestrator.interop.ssp", "orchestrator.interop.hosts")


def _on_off(value: str) -> bool:
    v = value.strip().lower()
    if v in ("on", "1", "true", "yes"):
        return True
    if v in ("off", "0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected on or off, got {value!r}")


def _assignment(text: str):
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"--set expects NAME=VALUE, got {text!r}")
    value = value.strip()
    try:
        return name.strip(), float(value)
    except ValueError:
        return name.strip(), value        # Booleans like on/off/true are resolved by the master


def cmd_build(args):
    from spacerobot_build.build_fmus import build_all

    for p in build_all(args.out):
        print(f"built {p}")
    return 0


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
    from orchestrator.output.results import write_result
    from orchestrator.cosim.system import run_scenario

    build_dir = Path(args.build_dir)
    ensure_built(build_dir)
    sc = scenario_from_args(args)
    record = None
    if args.record:
        chosen = [n.strip() for item in args.record for n in item.split(",") if n.strip()]
        record = list(dict.fromkeys(chosen + list(metrics.REQUIRED) + list(sc.bounds)))
    res = run_scenario(sc, build_dir, record=record)
    m = metrics.compute(res)
    paths = write_result(res, args.out, sc.name, extra={"scenario": sc.__dict__, "metrics": m})
    print(f"wrote {paths['csv']} and {paths['json']} ({len(res.time)} samples, "
          f"{res.wall_time:.2f} s wall)")
    from orchestrator.output.report import metrics_table

    print(metrics_table({sc.name: m}))
    if not res.complete:
        print(f"INCOMPLETE: {res.error}", file=sys.stderr)
        return 3
    return 0


def _load(path):
    from orchestrator.output.results import read_result

    return read_result(path)


def cmd_plot(args):
    from orchestrator.output import plots

    res = _load(args.result)
    out = Path(args.out or (Path(args.result) if Path(args.result).is_dir()
                            else Path(args.result).parent))
    name = args.prefix
    for p in (plots.plot_joint_tracking(res, out / f"{name}_joints.png"),
              plots.plot_rotor_tracking(res, out / f"{name}_rotors.png")):
        print(f"wrote {p}")
    return 0


def cmd_animate(args):
    from orchestrator.output import plots

    res = _load(args.result)
    geo = {"b0": 0.5, "L1": 4.5, "L2": 4.5}
    params = res.meta.get("fmus", {}).get("plant", {}).get("parameters", {})
    geo.update({k: float(v) for k, v in params.items() if k in geo})
    out = Path(args.out or (Path(args.result) if Path(args.result).is_dir()
                            else Path(args.result).parent) / "robot.gif")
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

    from orchestrator.cosim.system import fmu_paths

    bad = 0
    for name, p in fmu_paths(args.build_dir).items():
        if not p.exists():
            print(f"{name}: {p} missing (run 'spacerobot build')")
            bad += 1
            continue
        problems = validate_fmu(str(p))
        print(f"{name}: {p.name}: {len(problems)} problem(s)")
        for pr in problems:
            print(f"  - {pr}")
        bad += len(problems)
    return 1 if bad else 0


def cmd_paper(args):
    from orchestrator.paper import run_paper

    build_dir = Path(args.build_dir)
    ensure_built(build_dir, force=args.rebuild)
    report = run_paper(build_dir, Path(args.out), stop_time=args.stop_time, step=args.step)
    print(f"wrote {report}")
    return 0


def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="spacerobot", description=(
        "Co-simulation of a free-floating flexible-joint space robot (SpaceRobotPlant.fmu) "
        "and its adaptive RBF-NN vibration-suppression controller (FlexJointController.fmu)."))
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("build", help="build build/SpaceRobotPlant.fmu and FlexJointController.fmu")
    p.add_argument("--out", default=str(DEFAULT_BUILD), help="output folder (default: build/)")
    p.set_defaults(fn=cmd_build)

    p = sub.add_parser("simulate", help="run one closed-loop co-simulation through the FMUs")
    p.add_argument("--tau-f", type=_on_off, default=None, metavar="on|off",
                   help="fast controller tau_f (VDFC, eq 6) on or off (default on)")
    p.add_argument("--nn", type=_on_off, default=None, metavar="on|off",
                   help="RBF network + robust term on or off (off: Kv*s baseline)")
    p.add_argument("--step", type=float, default=1e-3, help="base communication step [s]")
    p.add_argument("--plant-step", type=float, default=None,
                   help="plant communication step [s], a multiple of --step (default --step)")
    p.add_argument("--controller-step", type=float, default=None,
                   help="controller communication step [s], a multiple of --step")
    p.add_argument("--plant-substep", type=float, default=None,
                   help="largest internal RK4 step of the plant [s] (default 1e-3)")
    p.add_argument("--stop-time", type=float, default=20.0, help="[s]")
    p.add_argument("--output-interval", type=float, default=1e-2, help="recording interval [s]")
    p.add_argument("--record", action="append", metavar="FMU.VAR[,...]",
                   help="record only these signals (plus those the metrics and the divergence "
                        "check need); default: every output of both FMUs")
    p.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default="gauss-seidel")
    p.add_argument("--set", type=_assignment, action="append", metavar="NAME=VALUE",
                   help="set a parameter of either FMU; NAME or plant.NAME / controller.NAME "
                        "when both have it (e.g. plant.K1 stiffness vs controller.K1 gain)")
    p.add_argument("--name", default="run", help="result file stem")
    p.add_argument("--out", default="results", help="output folder")
    p.add_argument("--build-dir", default=str(DEFAULT_BUILD))
    p.set_defaults(fn=cmd_simulate)

    p = sub.add_parser("plot", help="PNG figures like the paper's Figs 3-6 from a result")
    p.add_argument("result", help="result CSV (or folder holding one)")
    p.add_argument("--out", default=None, help="output folder (default: beside the result)")
    p.add_argument("--prefix", default="fig")
    p.set_defaults(fn=cmd_plot)

    p = sub.add_parser("animate", help="GIF of the base and arm moving")
    p.add_argument("result")
    p.add_argument("--out", default=None, help="GIF path")
    p.add_argument("--fps", type=int, default=20)
    p.add_argument("--duration", type=float, default=None, help="animate only [0, T] s")
    p.set_defaults(fn=cmd_animate)

    p = sub.add_parser("report", help="metrics table of one or more results")
    p.add_argument("results", nargs="+")
    p.add_argument("--json", action="store_true", help="also print the metrics as JSON")
    p.set_defaults(fn=cmd_report)

    p = sub.add_parser("validate", help="fmpy.validation.validate_fmu on the built FMUs")
    p.add_argument("--build-dir", default=str(DEFAULT_BUILD))
    p.set_defaults(fn=cmd_validate)

    p = sub.add_parser("paper", help="main job: build if needed, run all paper cases, write "
                                     "figures and report.md")
    p.add_argument("--out", default="paper_results")
    p.add_argument("--build-dir", default=str(DEFAULT_BUILD))
    p.add_argument("--stop-time", type=float, default=20.0)
    p.add_argument("--step", type=float, default=1e-3)
    p.add_argument("--rebuild", action="store_true")
    p.set_defaults(fn=cmd_paper)

    for mod in EXTRA_COMMANDS:
        importlib.import_module(mod).register(sub)
    return ap


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.fn(args)
    except ConfigurationError as exc:
        print(f"spacerobot {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, PermissionError) as exc:
        print(f"spacerobot {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
