"""The interop commands: export-ssp, validate-ssp, env, run-ssp (the work: orchestrator.interop)."""
from __future__ import annotations

import sys
from pathlib import Path

from fmu_runtime import experiment
from orchestrator.checks import output_dir, result_name
from orchestrator.cli.common import (
    RunProgress,
    add_progress_argument,
    assignment,
    finish_run,
    on_off,
    seconds,
)
from orchestrator.errors import ConfigurationError
from orchestrator.fmus import DEFAULT_BUILD
from orchestrator.interop import TOOLS  # their names; the tools load when they run


def _cmd_export(args):
    from orchestrator.fmus import ensure_built
    from orchestrator.interop.ssp import PARAMETER_SET, SSD_NAME, export_ssp, validate_ssp

    build_dir = Path(args.build_dir)
    ensure_built(build_dir)
    params = {}
    if args.tau_f is not None:
        params["controller.enable_fast"] = args.tau_f
    for name, value in args.set or []:
        params[name] = value
    out = export_ssp(args.out, build_dir, stop_time=args.stop_time, step=args.step,
                     parameters=params)
    problems = validate_ssp(out)
    print(f"wrote {out} (SSP 1.0: {SSD_NAME}, 2 FMUs, parameter set '{PARAMETER_SET}'; "
          f"step {args.step:g} s, stop {args.stop_time:g} s)")
    if problems:
        for p in problems:
            print(f"  - {p}")
        return 1
    print("schema validation (fmpy SSP 1.0 XSDs): OK")
    return 0


def _cmd_validate(args):
    from orchestrator.interop.ssp import validate_ssp

    if not Path(args.ssp).is_file():
        raise ConfigurationError(f"{args.ssp}: no such file")
    problems = validate_ssp(args.ssp)
    print(f"{args.ssp}: {len(problems)} problem(s)")
    for p in problems:
        print(f"  - {p}")
    return 1 if problems else 0


def _register_ssp(subparsers):
    p = subparsers.add_parser(
        "export-ssp", help="write the closed loop as an SSP 1.0 archive (libcosim, ecos, fmpy)",
        description="Write SystemStructure.ssd, both FMUs and a parameter set 'paper' (the "
                    "paper's settings, overridable with --set) into one .ssp file, then "
                    "validate it against the SSP 1.0 schema.")
    p.add_argument("--out", default="SpaceRobotClosedLoop.ssp", help="archive path")
    p.add_argument("--step", type=seconds("--step"), default=experiment.STEP_SIZE,
                   help="fixed base step written for libcosim (osp:FixedStepAlgorithm) [s]")
    p.add_argument("--stop-time", type=seconds("--stop-time"), default=experiment.STOP_TIME,
                   help="DefaultExperiment stop [s]")
    p.add_argument("--tau-f", type=on_off("--tau-f"), default=None, metavar="on|off",
                   help="fast controller tau_f on or off (default on)")
    p.add_argument("--set", type=assignment(), action="append", metavar="NAME=VALUE",
                   help="override a parameter in the parameter set (plant.NAME / "
                        "controller.NAME, or NAME if unique)")
    p.add_argument("--build-dir", default=str(DEFAULT_BUILD))
    p.set_defaults(fn=_cmd_export)

    p = subparsers.add_parser("validate-ssp", help="check an SSP archive against the SSP 1.0 "
                                                   "schema and its FMUs")
    p.add_argument("ssp", help=".ssp file")
    p.set_defaults(fn=_cmd_validate)


def _cmd_env(args):
    from orchestrator.interop.hosts import HostError, env_lines

    try:
        lines = env_lines()
    except HostError as exc:
        print(f"spacerobot env: error: {exc}", file=sys.stderr)
        return 2
    print("# environment for C/C++ FMI importers (ecos CLI, libcosim's cosim, FMPy's "
          "fmusim, ...) loading the spacerobot FMUs")
    for line in lines:
        print(line)
    return 0


def _cmd_run_ssp(args):
    from orchestrator.analysis import metrics
    from orchestrator.cosim.master import INTERRUPT
    from orchestrator.interop.hosts import HostError, run_tool
    from orchestrator.output.report import metrics_table
    from orchestrator.output.results import write_result

    name = result_name(args.name or f"ssp_{args.tool}")
    out = output_dir(args.out)
    with INTERRUPT:
        try:
            res = run_tool(args.tool, args.ssp, args.stop_time, args.step,
                           progress=RunProgress(f"run-ssp {args.tool}", args.stop_time)
                           if args.progress else None)
        except HostError as exc:
            print(f"spacerobot run-ssp: error: {exc}", file=sys.stderr)
            return 2
        # hosts give no units; take them from nothing (the CSV keeps the names)
        m = metrics.compute(res)
        paths = write_result(res, out, name, extra={"tool": args.tool, "ssp": str(args.ssp),
                                                    "metrics": m})
    print(f"{args.tool}: {len(res.time)} samples, {res.wall_time:.2f} s wall; wrote "
          f"{paths['csv']}")
    print(metrics_table({name: m}))
    return finish_run(res, name)


def _register_hosts(subparsers):
    p = subparsers.add_parser(
        "env", help="print the shell lines a C host needs to load the FMUs",
        description="Print 'export' lines (LD_PRELOAD of libpython, PYTHONHOME, PYTHONPATH "
                    "with numpy) for running the spacerobot FMUs in a non-Python FMI importer, "
                    "e.g.: eval \"$(spacerobot env)\"; ecos simulate --path loop.ssp ...")
    p.set_defaults(fn=_cmd_env)

    p = subparsers.add_parser(
        "run-ssp", help="run an exported SSP in libcosim, ecos, the ecos CLI or fmpy",
        description="Run an SSP archive written by 'spacerobot export-ssp' in another "
                    "co-simulation tool and write the result like 'simulate' does.")
    p.add_argument("ssp", help=".ssp archive")
    p.add_argument("--tool", choices=TOOLS, default="libcosim")
    p.add_argument("--stop-time", type=seconds("--stop-time"), default=experiment.STOP_TIME,
                   help="[s]")
    p.add_argument("--step", type=seconds("--step"), default=experiment.STEP_SIZE,
                   help="fixed step [s]")
    p.add_argument("--out", default="results", help="output folder")
    p.add_argument("--name", default=None, help="result file stem (default ssp_TOOL)")
    add_progress_argument(p)
    p.set_defaults(fn=_cmd_run_ssp)



def register(subparsers) -> None:
    """Add the commands of this module to the ``spacerobot`` parser."""
    _register_ssp(subparsers)
    _register_hosts(subparsers)
