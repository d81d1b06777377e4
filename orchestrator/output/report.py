"""Markdown metrics tables."""
from __future__ import annotations


def _f(x, unit="", digits=4):
    if x is None:
        return "never"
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
                  f"failed at {_f(m['stop_time'])} s")
        for i, jm in m["joints"].items():
            row = [case, str(i)] + [_f(jm[k]) for _, k in COLUMNS]
            row += [_f(m["base_drift"]), status]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)
