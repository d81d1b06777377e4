"""Command line ``spacerobot``: build, simulate, plot, animate, report, validate, paper."""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from orchestrator.checks import arg, finite_time, output_dir, result_name
from orchestrator.cosim.master import INTERRUPT
from orchestrator.errors import ConfigurationError
from orchestrator.fmus import DEFAULT_BUILD, ensure_built

# exit codes (README "Command line" and "What happens when things go wrong")
EXIT_OK, EXIT_INTERNAL, EXIT_CONFIG, EXIT_INCOMPLETE, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

# modules that add sub-commands: each defines register(subparsers)
EXTRA_COMMANDS: tuple = ("orchestrator.sweep.run", "orchestrator.interop.ssp", "orchestrator.interop.hosts")


def _on_off(value: str) -> bool:
    v = value.strip().lower()
    if v in ("on", "1", "true", "yes"):
        return True
    if v in ("off", "0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected on or off, got {value!r}")


def _seconds(what):
    return arg(finite_time, what)


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return n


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

    output_dir(args.out)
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


def finish_run(res, name: str) -> int:
    """The exit code of a finished run, with its one-line status on stderr (shared by
    simulate and run-ssp): 0 ok, 3 failed or diverged (the FMU's or the check's message),
    130 interrupted."""
    if res.complete:
        return EXIT_OK
    if res.status == "interrupted":
        print(f"INTERRUPTED: {name}: {res.error}", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"INCOMPLETE: {res.error}", file=sys.stderr)
    return EXIT_INCOMPLETE


def cmd_simulate(args):
    from orchestrator.analysis import metrics
    from orchestrator.output.results import write_result
    from orchestrator.cosim.system import run_scenario

    name = result_name(args.name)
    out = output_dir(args.out)
    build_dir = Path(args.build_dir)
    ensure_built(build_dir)
    sc = scenario_from_args(args)
    record = None
    if args.record:
        chosen = [n.strip() for item in args.record for n in item.split(",") if n.strip()]
        record = list(dict.fromkeys(chosen + list(metrics.REQUIRED) + list(sc.bounds)))
    with INTERRUPT:       # a Ctrl-C from here on stops the run and still writes the result
        res = run_scenario(sc, build_dir, record=record)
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
    geo = {"b0": 0.5, "L1": 4.5, "L2": 4.5}
    params = res.meta.get("fmus", {}).get("plant", {}).get("parameters", {})
    geo.update({k: float(v) for k, v in params.items() if k in geo})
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

    from orchestrator.checks import fmu_archive
    from orchestrator.cosim.system import fmu_paths

    bad = 0
    for name, p in fmu_paths(args.build_dir).items():
        if not p.exists():
            print(f"{name}: {p} missing (run 'spacerobot build')")
            bad += 1
            continue
        # an archive that cannot be loaded is reported, not handed to validate_fmu
        problems = fmu_archive(p, name)
        if not problems:
            try:
                problems = validate_fmu(str(p))
            except Exception as exc:  # noqa: BLE001 - fmpy raises many types on bad input
                problems = [f"fmpy.validation.validate_fmu failed: {type(exc).__name__}: {exc}"]
        print(f"{name}: {p.name}: {len(problems)} problem(s)")
        for pr in problems:
            print(f"  - {pr}")
        bad += len(problems)
    return 1 if bad else 0


def cmd_paper(args):
    from orchestrator.paper import run_paper

    out = output_dir(args.out)
    n = args.stop_time / args.step
    if round(n) < 1 or abs(round(n) - n) > 1e-9 * max(1.0, n):
        raise ConfigurationError(f"--stop-time {args.stop_time} s is not a positive multiple "
                                 f"of --step {args.step} s")
    build_dir = Path(args.build_dir)
    ensure_built(build_dir, force=args.rebuild)
    with INTERRUPT:
        report, status = run_paper(build_dir, out, stop_time=args.stop_time, step=args.step)
    print(f"wrote {report}")
    if status == "interrupted":
        print(f"INTERRUPTED: the finished cases and the interrupted one are in {out}; the "
              f"report lists which (run 'spacerobot paper' again for all of them)",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    if status != "ok":
        print(f"INCOMPLETE: {status}", file=sys.stderr)
        return EXIT_INCOMPLETE
    return EXIT_OK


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
    p.add_argument("--step", type=_seconds("--step"), default=1e-3,
                   help="base communication step [s]")
    p.add_argument("--plant-step", type=_seconds("--plant-step"), default=None,
                   help="plant communication step [s], a multiple of --step (default --step)")
    p.add_argument("--controller-step", type=_seconds("--controller-step"), default=None,
                   help="controller communication step [s], a multiple of --step")
    p.add_argument("--plant-substep", type=_seconds("--plant-substep"), default=None,
                   help="largest internal RK4 step of the plant [s] (default 1e-3)")
    p.add_argument("--stop-time", type=_seconds("--stop-time"), default=20.0, help="[s]")
    p.add_argument("--output-interval", type=_seconds("--output-interval"), default=1e-2,
                   help="recording interval [s]")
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
    p.add_argument("--fps", type=_positive_int, default=20)
    p.add_argument("--duration", type=_seconds("--duration"), default=None,
                   help="animate only [0, T] s")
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
    p.add_argument("--stop-time", type=_seconds("--stop-time"), default=20.0)
    p.add_argument("--step", type=_seconds("--step"), default=1e-3)
    p.add_argument("--rebuild", action="store_true")
    p.set_defaults(fn=cmd_paper)

    for mod in EXTRA_COMMANDS:
        importlib.import_module(mod).register(sub)
    return ap


def _one_line(text) -> str:
    return " | ".join(line.strip() for line in str(text).splitlines() if line.strip())


def main(argv=None) -> int:
    """Run a command. Bad input ends with a one-line message and exit 2 (argparse's own
    errors too); no traceback reaches the user unless SPACEROBOT_TRACEBACK=1."""
    import os

    args = make_parser().parse_args(argv)
    try:
        return args.fn(args)
    except ConfigurationError as exc:
        print(f"spacerobot {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_CONFIG
    except OSError as exc:         # a file or folder that cannot be read or written
        print(f"spacerobot {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:      # outside a run (runs stop between steps, see INTERRUPT)
        print(f"spacerobot {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:       # a bug: say so in one line (the traceback on request)
        if os.environ.get("SPACEROBOT_TRACEBACK"):
            raise
        print(f"spacerobot {args.command}: internal error: {type(exc).__name__}: "
              f"{_one_line(exc)} (set SPACEROBOT_TRACEBACK=1 for the traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
