"""The main job: every paper case through the FMUs, figures like Figs 3-6, and report.md."""
from __future__ import annotations

import json
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import NamedTuple

import numpy as np

from fmu_runtime import experiment
from orchestrator.analysis import metrics, stability
from orchestrator.analysis.inprocess import parameters_of
from orchestrator.cosim.master import INTERRUPT
from orchestrator.cosim.system import E_BOUND, TAU_BOUND, Scenario, run_scenario
from orchestrator.output.report import metrics_table
from orchestrator.output.results import package_versions, write_result

# (key, title, parameters)
CASES = [
    ("tauf_on", "tau_f on (paper Figs 3-4)", {}),
    ("tauf_off", "tau_f off, no joint damping (paper Figs 5-6)",
     {"controller.enable_fast": False}),
    ("tauf_off_B5", "tau_f off, joint damping B = 5 N m s/rad",
     {"controller.enable_fast": False, "plant.B1": 5.0, "plant.B2": 5.0}),
    ("nn_off", "NN off: Kv s + tau_f baseline", {"controller.enable_nn": False}),
    ("frozen_c_sigma", "centres and widths frozen (weights adapt)",
     {"controller.adapt_centres": False, "controller.adapt_widths": False}),
    ("design_K1_6", "K1 = 6 of the reference set (our default is 3)", {"controller.K1": 6.0}),
]

# the acceptance targets for the tau_f-on case
TARGETS = [
    ("joints settle into 0.05 rad", "settle_005", 1.0, "s"),
    ("rotors follow joints into 0.01 rad", "settle_defl", 3.0, "s"),
    ("RMS e over [2 s, T]", "rms_e", 0.01, "rad"),
]


class CaseRunner:
    """One case -- its run through the FMUs, metrics, ``<case>.csv`` and ``<case>.json`` --
    in this process or in a worker's (:class:`orchestrator.processes.Pool`).
    ``progress(key, stop_time)``, if given, makes the ``progress`` callback of a case's run
    (see :meth:`orchestrator.cosim.master.Master.run`)."""

    def __init__(self, build_dir, out: Path, stop_time=experiment.STOP_TIME, step=experiment.STEP_SIZE, fmus=None,
                 progress=None):
        self.build_dir, self.out, self.fmus, self.progress = build_dir, Path(out), fmus, progress
        self.stop_time, self.step = stop_time, step

    def __call__(self, case) -> tuple:
        """(key, Result, metrics) of ``case`` = (key, title, parameters)."""
        key, title, params = case
        sc = Scenario(name=key, stop_time=self.stop_time, base_step=self.step,
                      parameters=dict(params))
        res = run_scenario(sc, self.build_dir, fmus=self.fmus, progress=None
                           if self.progress is None else self.progress(key, self.stop_time))
        m = metrics.compute(res)
        write_result(res, self.out / key, key, extra={"title": title, "scenario": sc.__dict__,
                                                      "metrics": m})
        return key, res, m

    def prepare(self):
        """Read, check and extract both FMUs in this process (once per process, see
        :func:`orchestrator.cosim.master.extract_once`), so that worker processes forked
        from it find them ready."""
        from orchestrator.cosim.master import extract_once
        from orchestrator.cosim.system import build_master

        for s in build_master(Scenario(), self.build_dir, self.fmus).slaves:
            extract_once(s.path, s.sha256)


def _case_line(key, res) -> str:
    state = "complete" if res.complete else f"STOPPED: {res.error}"
    return f"  {key:15s} {res.wall_time:6.2f} s wall  {state}"


def run_cases(build_dir, out: Path, stop_time=experiment.STOP_TIME, step=experiment.STEP_SIZE, cases=CASES, fmus=None,
              progress=None):
    """Run the cases in this process, in order; return ({key: Result}, {key: metrics}) in
    the order of ``cases``. A Ctrl-C stops the one running (its partial result is written
    and marked 'interrupted'; the cases after it are not run); with ``--jobs`` the cases run
    in worker processes instead (:func:`_paper_pool`). ``fmus``: {'plant': path,
    'controller': path} (default: the FMI 2.0 build in ``build_dir``; FMI 3.0 FMUs run the
    same way, docs/design.md, section 12). ``progress``: see :class:`CaseRunner`."""
    done = {}

    def finished(key, res, m):
        done[key] = (res, m)
        print(_case_line(key, res), flush=True)

    runner = CaseRunner(build_dir, out, stop_time, step, fmus, progress)
    with INTERRUPT:
        for case in cases:
            if INTERRUPT.requested:
                break
            key, res, m = runner(case)
            finished(key, res, m)
            if res.status == "interrupted":
                break
    results = {k: done[k][0] for k, _, _ in cases if k in done}
    table = {k: done[k][1] for k, _, _ in cases if k in done}
    return results, table


def _fmt_poly(a):
    return " + ".join(f"{c:.4g} s^{4 - i}" if i < 4 else f"{c:.4g}" for i, c in enumerate(a))


def stability_section(cases=CASES) -> tuple[str, dict]:
    lines = ["## Linearised stability (why tau_f off fails on the paper's model)", "",
             "Per joint, decoupled, linearised at the desired trajectory with the network at "
             "W = 0 (docs/design.md, section 3): "
             "`D Jm s^4 + (D Kf + (D+Jm) B) s^3 + ((D+Jm) K + B Kv) s^2 + Kv (K + B Lambda) s "
             "+ K Kv Lambda`, D = diagonal of the paper's D(q0, q) (eq 2, zero momentum). "
             "'Frozen-time' = eigenvalues of the full coupled nonlinear closed loop "
             "(free base, both joints) linearised at t = 0, 5, 10, 15 s.", ""]
    verdicts = {}
    for key, title, params in cases:
        if key not in ("tauf_on", "tauf_off", "tauf_off_B5"):
            continue
        pp, cp = parameters_of(params)
        a = stability.analyse(pp, cp)
        verdicts[key] = a["stable"]
        p0 = a["points"][0]
        lines += [f"### {title}: {'stable' if a['stable'] else 'UNSTABLE'}", ""]
        for j in p0["joints"]:
            lines.append(f"- joint {j['joint']} at t = 0 (D = {j['D']:.3g} kg m^2): "
                         f"`{_fmt_poly(j['coefficients'])}`; roots "
                         + ", ".join(f"{r.real:.3g}{r.imag:+.3g}j" for r in j["roots"])
                         + f"; {j['reason']}")
        lines.append("- largest real part of the per-joint roots / frozen-time eigenvalues at "
                     "t = " + ", ".join(
                         f"{p['t']:g} s: {max(j['max_real'] for j in p['joints']):+.3g} / "
                         f"{p['max_real']:+.3g}" for p in a["points"]) + " [1/s]")
        lines.append("")
    return "\n".join(lines), verdicts


def _target_rows(m):
    rows = []
    window = metrics.window_note(m)
    for label, key, limit, unit in TARGETS:
        for i in (1, 2):
            v = m["joints"][i][key]
            if v is None and key in WINDOWED and window:
                end, start = m["window"]["to"], m["window"]["from"]
                why = ("no samples" if end is None else f"the run ends at {end:g} s"
                       if end < start - 1e-12 else f"one sample in [{start:g} s, {end:g} s]")
                rows.append(f"| {label}, joint {i} | <= {limit:g} {unit} | not measured "
                            f"({why}) | n/a |")
                continue
            ok = v is not None and v <= limit
            shown = "never" if v is None else f"{v:.4g} {unit}"
            rows.append(f"| {label}, joint {i} | <= {limit:g} {unit} | {shown} | "
                        f"{'PASS' if ok else 'FAIL'} |")
    return rows


WINDOWED = ("rms_e", "max_e", "rms_defl")


def _rms_text(m) -> str:
    vals = [m["joints"][i]["rms_e"] for i in (1, 2)]
    if any(v is None for v in vals):
        return "RMS e not measured: " + (metrics.window_note(m) or "no samples")
    return "RMS e " + ", ".join(f"{v:.3g}" for v in vals) + " rad"


def _fmi_versions(res) -> str:
    """'FMI 2.0' / 'FMI 3.0' / 'FMI 3.0 plant, FMI 2.0 controller' from a result's metadata."""
    fmus = res.meta.get("fmus", {})
    got = {k: f"FMI {v.get('fmi', '2.0')}" for k, v in fmus.items()}
    if len(set(got.values())) == 1:
        return next(iter(got.values()))
    return ", ".join(f"{v} {k}" for k, v in got.items())


def write_report(out: Path, results, table, verdicts, stab_text, build_dir, stop_time,
                 fmi: str = "FMI 2.0", notes=()) -> Path:
    on, off = table["tauf_on"], table["tauf_off"]
    lines = [
        "# spacerobot: paper reproduction report", "",
        f"Generated {datetime.now(timezone.utc).isoformat(timespec='seconds')} by "
        f"`spacerobot paper`; {stop_time:g} s per case, 1 ms steps, Gauss-Seidel, through "
        f"the {fmi} co-simulation FMUs in `{build_dir}`. Versions: " + ", ".join(
            f"{k} {v}" for k, v in package_versions().items() if k != "platform"), "",
        "## Acceptance targets (tau_f on)", "",
        "| target | limit | measured | |", "|---|---|---|---|", *_target_rows(on), "",
        "## tau_f off on the paper's model", "",
        "- Simulation: " + (f"diverged, stopped at t = {off['diverged_at']:.3g} s" if off["diverged"]
                            else f"did not diverge within {stop_time:g} s")
        + (f" ({off['error']})" if off["error"] else "") + ".",
        f"- Linear analysis: {'unstable' if not verdicts.get('tauf_off', True) else 'stable'}"
        " (details below). The paper's Figs 5-6 (tau_f off still tracks) cannot hold on its "
        "own model; with joint damping B = 5 N m s/rad the tau_f-off loop is "
        + ("stable" if verdicts.get("tauf_off_B5") else "not stable")
        + (" and tracks (" + _rms_text(table["tauf_off_B5"]) + ")."
           if "tauf_off_B5" in table else "."), "",
        "## Metrics", "",
        "RMS and max over [2 s, T] (n/a: the run ended before 2 s); settling = first time "
        "after which the signal stays inside the band; overshoot = excursion past zero "
        "opposite the initial error. Divergence: |e| = |qd - q| above "
        f"{E_BOUND:.4g} rad (a full turn off the reference) or |tau| above {TAU_BOUND:g} N m; "
        "a non-finite value stops a run as failed.", "",
        metrics_table(table), "",
        "Paper's claims (tau_f on): joints track in about 0.5 s, rotors follow the joints in "
        "about 2 s.", "",
        stab_text,
        "## Figures", "",
        "- `fig3_joints_tauf_on.png`, `fig4_rotors_tauf_on.png`: like the paper's Figs 3-4",
        "- `fig5_joints_tauf_off.png`, `fig6_rotors_tauf_off.png`: like Figs 5-6 (until the "
        "run was stopped)",
        "- `fig5b_joints_tauf_off_B5.png`, `fig6b_rotors_tauf_off_B5.png`: tau_f off with B = 5",
        "- `compare_error.png`, `compare_deflection.png`: every case but tau_f off (B = 0), "
        "one panel per case and joint, each on its own scale",
        "- `paper_summary.png`: the README figure", "",
        "Each case folder holds `<case>.csv` (units in the header) and `<case>.json` "
        "(everything needed to rerun it: FMU hashes, parameters, steps, algorithm, versions).",
        *(["", *notes] if notes else []),
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


class Figure(NamedTuple):
    """One figure of a paper run: ``plot`` (a function of :mod:`orchestrator.output.plots`)
    of the results of the ``cases`` (keys), its arguments ``args(*those results)``, and the
    PNG it writes."""
    plot: str
    cases: tuple
    args: Callable
    path: Path


def figure_specs(out: Path) -> list[Figure]:
    """The figures of a paper run, each drawn once; the cross-case ones first (they take
    longest)."""
    titles = {k: t for k, t, _ in CASES}
    stable = tuple(k for k, _, _ in CASES if k != "tauf_off")

    def comparison(path, signal, title):
        return lambda *res: ({titles[k]: r for k, r in zip(stable, res)}, path, signal, title)

    def per_case(plot, key, path, title):
        return Figure(plot, (key,), lambda r: (r, path, title), path)

    error, deflection, summary = (out / f"{n}.png" for n in ("compare_error",
                                                            "compare_deflection",
                                                            "paper_summary"))
    specs = [Figure("plot_comparison", stable, comparison(
                 error, "e", "Tracking error e = qd - q (tau_f off with B = 0 left out: diverges)"),
                 error),
             Figure("plot_comparison", stable, comparison(
                 deflection, "defl", "Joint deflection theta - q"), deflection),
             Figure("paper_figure", ("tauf_on", "tauf_off_B5"),
                    lambda on, off: (on, off, summary), summary)]
    for key, fig, label in (("tauf_on", "3", "tau_f on"),
                            ("tauf_off", "5", "tau_f off (B = 0)"),
                            ("tauf_off_B5", "5b", "tau_f off, B = 5 N m s/rad")):
        rot = fig.replace("5", "6").replace("3", "4")
        specs += [per_case("plot_joint_tracking", key, out / f"fig{fig}_joints_{key}.png",
                           f"Fig {fig}: joint angles, {label}"),
                  per_case("plot_rotor_tracking", key, out / f"fig{rot}_rotors_{key}.png",
                           f"Fig {rot}: rotor vs joint angles, {label}")]
    return specs


def figure_jobs(results: dict, out: Path) -> list[tuple]:
    """The figures of a paper run with every case's result: (function of
    :mod:`orchestrator.output.plots`, arguments), in the order of :func:`figure_specs`."""
    return [figure_job(f, *(results[k] for k in f.cases)) for f in figure_specs(out)]


def figure_job(figure: Figure, *results) -> tuple:
    """(function, arguments) of ``figure`` for the results of its cases: what
    :func:`draw_figure` takes."""
    return figure.plot, figure.args(*results)


def figure_path(job) -> Path:
    """The PNG a job of :func:`figure_jobs` writes (the path among its arguments)."""
    return next(a for a in job[1] if isinstance(a, Path))


def draw_figure(job):
    """Draw one of :func:`figure_jobs` (matplotlib is imported on the first)."""
    from orchestrator.output import plots

    name, args = job
    return getattr(plots, name)(*args)


def _prepare_figures():
    """Import what drawing the figures needs (matplotlib)."""
    from orchestrator.output import plots  # noqa: F401


class _Importer:
    """:func:`_prepare_figures` in a thread of the parent while the workers run the cases,
    so that the workers forked for the figures have it (one import for every worker);
    an import error is left to the workers, which meet it again and report it."""

    def __init__(self):
        import threading

        self.thread = threading.Thread(target=self._run, name="spacerobot-import-plots",
                                       daemon=True)

    def _run(self):
        try:
            _prepare_figures()
        except BaseException:  # noqa: BLE001 - the figure workers import it again
            pass

    def start(self):
        self.thread.start()

    def join(self):
        self.thread.join()


def run_paper(build_dir, out: Path, stop_time=experiment.STOP_TIME, step=experiment.STEP_SIZE, fmus=None,
              progress=None, jobs: int = 1) -> tuple[Path, str]:
    """Run every case, write the figures, summary.json and report.md.

    Returns (report path, status): 'ok' (every case ran; tau_f off is expected to
    diverge), 'interrupted' (Ctrl-C: the cases run so far, the interrupted ones marked so,
    and a short report listing them; also when the Ctrl-C comes while the figures are
    drawn or the report is written: then every case ran, and the figures and report are
    not complete), or a line naming the failed case(s).
    ``jobs``: worker processes for the cases and the figures (1: all in this process; the
    files are the same). ``progress``: see :class:`CaseRunner`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runner = CaseRunner(build_dir, out, stop_time, step, fmus, progress)
    jobs = max(1, min(int(jobs), len(CASES)))
    print(f"running {len(CASES)} cases through the FMUs"
          + (f" in {jobs} processes" if jobs > 1 else "") + " ...", flush=True)
    with INTERRUPT:
        if jobs == 1:
            return _paper(runner)
        from orchestrator.processes import Pool

        runner.prepare()
        with Pool(jobs, {"case": runner, "figure": draw_figure}) as pool:
            importer = _Importer()      # after the fork: no thread runs while forking
            importer.start()
            try:
                return _paper_pool(runner, pool, importer)
            finally:
                importer.join()


def _paper(runner: CaseRunner) -> tuple[Path, str]:
    """In this process: the cases one after another, then the figures."""
    out = runner.out
    results, table = run_cases(runner.build_dir, out, runner.stop_time, runner.step,
                               fmus=runner.fmus, progress=runner.progress)
    if len(results) < len(CASES) or any(r.status == "interrupted" for r in results.values()):
        return _write_unfinished(out, results, table), "interrupted"
    for job in figure_jobs(results, out):
        if INTERRUPT.requested:
            break
        draw_figure(job)
    return _finish(runner, results, table)


def _paper_pool(runner: CaseRunner, pool, importer: _Importer) -> tuple[Path, str]:
    """In the pool's workers: the cases, and each figure as soon as the cases it shows
    have finished and a worker is free, in a worker forked after ``importer`` has
    imported matplotlib in this process (while the cases ran)."""
    from orchestrator.processes import NOT_RUN, Job, Lost

    out = runner.out
    index = {key: i for i, (key, _, _) in enumerate(CASES)}
    done = {}

    def finished(i, value):
        if i < len(CASES):
            key, res, m = value
            done[key] = (res, m)
            print(_case_line(key, res), flush=True)
            if res.status == "interrupted":
                pool.stop()

    def job(figure):
        return lambda *values: figure_job(figure, *(res for _, res, _ in values))

    figures = figure_specs(out)
    jobs = [Job("case", case) for case in CASES]
    jobs += [Job("figure", needs=tuple(index[k] for k in f.cases), make=job(f), fresh=True)
             for f in figures]
    values = pool.run(jobs, done=finished, refresh=importer.join)
    results = {k: done[k][0] for k, _, _ in CASES if k in done}
    table = {k: done[k][1] for k, _, _ in CASES if k in done}
    drawn = [v for v in values[len(CASES):] if v is not NOT_RUN and not isinstance(v, Lost)]
    lost = {key: v.reason for (key, _, _), v in zip(CASES, values) if isinstance(v, Lost)}
    for key, why in lost.items():
        print(f"  {key:15s} FAILED: {why}", flush=True)
    if lost or len(results) < len(CASES) \
            or any(r.status == "interrupted" for r in results.values()):
        report = _write_unfinished(out, results, table, figures=drawn, lost=lost)
        if lost and not INTERRUPT.requested:
            return report, "case(s) failed: " + "; ".join(f"{k}: {why}"
                                                          for k, why in lost.items())
        return report, "interrupted"
    not_drawn = [f"{f.path.name} (the worker process drawing it ended ({v.how}))"
                 for f, v in zip(figures, values[len(CASES):]) if isinstance(v, Lost)]
    return _finish(runner, results, table, not_drawn)


def _finish(runner: CaseRunner, results, table, not_drawn=()) -> tuple[Path, str]:
    """After the cases and figures: summary.json and report.md (or the interrupted
    ones, when a Ctrl-C came while the figures were drawn). ``not_drawn``: the figures
    whose worker process ended (each with how), said in both and in the status."""
    out = runner.out
    if INTERRUPT.requested:
        return _write_unfinished(out, results, table, "drawing the figures"), "interrupted"
    failed = [k for k, r in results.items() if r.status not in ("ok", "diverged")]
    stab_text, verdicts = stability_section()
    summary = {"metrics": table, "stable": verdicts}
    if not_drawn:
        summary["figures not drawn"] = list(not_drawn)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_jsonable))
    report = write_report(out, results, table, verdicts, stab_text, runner.build_dir,
                          runner.stop_time, _fmi_versions(results["tauf_on"]),
                          notes=[f"Not drawn: {'; '.join(not_drawn)}."] if not_drawn else [])
    if INTERRUPT.requested:     # the last moment a Ctrl-C can make the report incomplete
        return _write_unfinished(out, results, table, "writing the report"), "interrupted"
    if failed:
        return report, "case(s) failed: " + "; ".join(f"{k}: {results[k].error}"
                                                      for k in failed)
    if not_drawn:
        return report, "figure(s) not drawn: " + "; ".join(not_drawn)
    return report, "ok"


def _write_unfinished(out: Path, results, table, during: str | None = None,
                       figures=(), lost=None) -> Path:
    """summary.json and report.md of an interrupted or incomplete paper run: which cases
    ran and how far; ``during``: the phase after the cases that the Ctrl-C stopped (every
    case ran); ``figures``: the paths of those drawn before a stop during the cases (with
    ``--jobs``, a figure is drawn once the cases it shows have run); ``lost``: {case: why}
    of the cases whose worker process ended while running them (a crash, a kill)."""
    lost = lost or {}
    interrupted = INTERRUPT.requested or not lost
    status = {k: f"failed: {lost[k]}" if k in lost else results[k].status if k in results
              else "not run" for k, _, _ in CASES}
    summary = {"interrupted": interrupted, "during": during or "the cases", "cases": status,
               "metrics": table}
    if figures:
        summary["figures"] = [Path(f).name for f in figures]
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_jsonable))
    if during is not None:
        why = (f"every case ran, but it stopped while {during}: the figures and targets "
               f"are not complete")
    elif figures:
        why = ("no targets were written; the figures of the cases that had run: "
               + ", ".join(f"`{Path(f).name}`" for f in figures))
    else:
        why = "no figures or targets were written"
    if interrupted:
        lines = ["# spacerobot: paper reproduction report (INTERRUPTED)", "",
                 f"The run was interrupted (Ctrl-C); {why}. Cases:", ""]
    else:
        lines = ["# spacerobot: paper reproduction report (INCOMPLETE)", "",
                 f"Case(s) {', '.join(f'`{k}`' for k in lost)} could not finish (their "
                 f"worker process ended; the other cases ran); {why}. Cases:", ""]
    lines += [f"- `{k}`: {v}" + (f" (until t = {table[k]['stop_time']:g} s)"
                                 if v == "interrupted" else "") for k, v in status.items()]
    lines += ["", metrics_table(table) if table else "", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x))
