"""The main job: every paper case through the FMUs, figures like Figs 3-6, and report.md."""
from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from orchestrator.analysis import metrics
from orchestrator.analysis.inprocess import parameters_of
from orchestrator.output import plots
from orchestrator.analysis import stability
from orchestrator.output.report import metrics_table
from orchestrator.output.results import package_versions, write_result
from orchestrator.cosim.system import Scenario, run_scenario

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


def run_cases(build_dir, out: Path, stop_time=20.0, step=1e-3, cases=CASES):
    results, table = {}, {}
    for key, title, params in cases:
        sc = Scenario(name=key, stop_time=stop_time, base_step=step, parameters=dict(params))
        res = run_scenario(sc, build_dir)
        m = metrics.compute(res)
        write_result(res, out / key, key, extra={"title": title, "scenario": sc.__dict__,
                                                 "metrics": m})
        results[key], table[key] = res, m
        state = "complete" if res.complete else f"STOPPED: {res.error}"
        print(f"  {key:15s} {res.wall_time:6.2f} s wall  {state}")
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
    for label, key, limit, unit in TARGETS:
        for i in (1, 2):
            v = m["joints"][i][key]
            ok = v is not None and v <= limit
            shown = "never" if v is None else f"{v:.4g} {unit}"
            rows.append(f"| {label}, joint {i} | <= {limit:g} {unit} | {shown} | "
                        f"{'PASS' if ok else 'FAIL'} |")
    return rows


def write_report(out: Path, results, table, verdicts, stab_text, build_dir, stop_time) -> Path:
    on, off = table["tauf_on"], table["tauf_off"]
    lines = [
        "# spacerobot: paper reproduction report", "",
        f"Generated {datetime.now(timezone.utc).isoformat(timespec='seconds')} by "
        f"`spacerobot paper`; {stop_time:g} s per case, 1 ms steps, Gauss-Seidel, through "
        f"the FMUs in `{build_dir}`. Versions: " + ", ".join(
            f"{k} {v}" for k, v in package_versions().items() if k != "platform"), "",
        "## Acceptance targets (tau_f on)", "",
        "| target | limit | measured | |", "|---|---|---|---|", *_target_rows(on), "",
        "## tau_f off on the paper's model", "",
        f"- Simulation: {'diverged, stopped at t = ' + format(off['diverged_at'], '.3g') + ' s' if off['diverged'] else 'did not diverge'}"
        + (f" ({off['error']})" if off["error"] else "") + ".",
        f"- Linear analysis: {'unstable' if not verdicts.get('tauf_off', True) else 'stable'}"
        " (details below). The paper's Figs 5-6 (tau_f off still tracks) cannot hold on its "
        "own model; with joint damping B = 5 N m s/rad the tau_f-off loop is "
        + ("stable" if verdicts.get("tauf_off_B5") else "not stable")
        + (" and tracks (RMS e "
           + ", ".join(f"{table['tauf_off_B5']['joints'][i]['rms_e']:.3g}" for i in (1, 2))
           + " rad)." if "tauf_off_B5" in table else "."), "",
        "## Metrics", "",
        "RMS and max over [2 s, T]; settling = first time after which the signal stays "
        "inside the band; overshoot = excursion past zero opposite the initial error.", "",
        metrics_table(table), "",
        "Paper's claims (tau_f on): joints track in about 0.5 s, rotors follow the joints in "
        "about 2 s.", "",
        stab_text,
        "## Figures", "",
        "- `fig3_joints_tauf_on.png`, `fig4_rotors_tauf_on.png`: like the paper's Figs 3-4",
        "- `fig5_joints_tauf_off.png`, `fig6_rotors_tauf_off.png`: like Figs 5-6 (until the "
        "run was stopped)",
        "- `fig5b_joints_tauf_off_B5.png`, `fig6b_rotors_tauf_off_B5.png`: tau_f off with B = 5",
        "- `compare_error.png`, `compare_deflection.png`: every case overlaid",
        "- `paper_summary.png`: the README figure", "",
        "Each case folder holds `<case>.csv` (units in the header) and `<case>.json` "
        "(everything needed to rerun it: FMU hashes, parameters, steps, algorithm, versions).",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def run_paper(build_dir, out: Path, stop_time=20.0, step=1e-3) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"running {len(CASES)} cases through the FMUs ...")
    results, table = run_cases(build_dir, out, stop_time, step)
    titles = {k: t for k, t, _ in CASES}
    for key, fig, label in (("tauf_on", "3", "tau_f on"),
                            ("tauf_off", "5", "tau_f off (B = 0)"),
                            ("tauf_off_B5", "5b", "tau_f off, B = 5 N m s/rad")):
        rot = fig.replace("5", "6").replace("3", "4")
        plots.plot_joint_tracking(results[key], out / f"fig{fig}_joints_{key}.png",
                                  f"Fig {fig}: joint angles, {label}")
        plots.plot_rotor_tracking(results[key], out / f"fig{rot}_rotors_{key}.png",
                                  f"Fig {rot}: rotor vs joint angles, {label}")
    stable = {titles[k]: r for k, r in results.items() if k != "tauf_off"}
    plots.plot_comparison(stable, out / "compare_error.png", "e",
                          "Tracking error e = qd - q (tau_f off with B = 0 left out: diverges)")
    plots.plot_comparison(stable, out / "compare_deflection.png", "defl",
                          "Joint deflection theta - q")
    plots.paper_figure(results["tauf_on"], results["tauf_off_B5"], out / "paper_summary.png")
    stab_text, verdicts = stability_section()
    (out / "summary.json").write_text(json.dumps(
        {"metrics": table, "stable": verdicts}, indent=2, default=_jsonable))
    return write_report(out, results, table, verdicts, stab_text, build_dir, stop_time)


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x))
