"""Markdown metrics tables."""
from __future__ import annotations

from orchestrator.analysis.metrics import window_note


def _f(x, unit="", digits=4, none="never"):
    if x is None:
        return none
    if isinstance(x, float):
        return f"{x:.{digits}g}{unit}"
    return str(x)


COLUMNS = [
    ("settle 0.05 [s]", "settle_005"),
    ("settle 0.01 [s]", "settle_001"),
    ("overshoot [rad]", "overshoot"),
    ("RMS e [rad]", "rms_e"),
    ("max e [rad]", "max_e"),
    ("RMS θ-q [rad]", "rms_defl"),
    ("θ-q settle 0.01 [s]", "settle_defl"),
    ("max abs(τ) [N m]", "max_tau"),
]


def metrics_table(table: dict) -> str:
    """One row per case and joint; RMS/max over [2 s, T]."""
    head = ["case", "joint"] + [c for c, _ in COLUMNS] + ["base drift [rad]", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for case, m in table.items():
        status = ("ok" if m["complete"] else
                  f"diverged at {_f(m['diverged_at'])} s" if m["diverged"] else
                  f"{m['status']} at {_f(m['stop_time'])} s"
                  if m.get("status") in ("interrupted", "timeout") else
                  f"failed at {_f(m['stop_time'])} s")
        for i, jm in m["joints"].items():
            empty = (m.get("window") or {}).get("to", 0.0) is None   # no samples at all
            row = [case, str(i)] + [_f(jm[k], none="never" if k.startswith("settle") and
                                       not empty else "n/a") for _, k in COLUMNS]
            row += [_f(m["base_drift"], none="n/a"), status]
            lines.append("| " + " | ".join(row) + " |")
    notes = [f"- {case}: {n}" for case, m in table.items() if (n := window_note(m))]
    return "\n".join(lines + ([""] + notes if notes else []))
