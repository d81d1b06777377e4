"""Tracking and vibration metrics of a closed-loop result (post-processing only).

Definitions (per joint i, e_i = qd_i - q_i, deflection d_i = theta_i - q_i):

* ``settle_005`` / ``settle_001`` [s]: first time after which |e_i| stays below
  0.05 / 0.01 rad until the end of the run (None: never settles).
* ``overshoot`` [rad]: largest excursion of e_i past zero, opposite to the sign of
  the initial error (0 when the error never changes sign).
* ``rms_e`` / ``max_e`` [rad]: RMS and maximum of |e_i| over [t_from, T].
* ``rms_defl`` [rad]: RMS of theta_i - q_i over [t_from, T]; ``settle_defl`` [s]:
  first time after which |theta_i - q_i| stays below 0.01 rad.
* ``max_tau`` [N m]: max |tau_i|.
Global: ``base_drift`` [rad] = q0(T) - q0(0), ``max_base_dev`` [rad] = max |q0 - q0(0)|,
``diverged`` and ``diverged_at`` [s] (a signal left its bound), ``complete`` (False also
when an FMU failed; ``error`` says why), ``stop_time`` [s] reached, ``window``: the
interval the RMS/max values cover (``{"from": t_from, "to": T, "fits": bool}``).

A run that ends before ``t_from`` (a short run, or one stopped early) has no samples in
[t_from, T], one that ends at ``t_from`` a single one: its RMS/max values are None (n/a)
and ``window.fits`` is False, never values over another interval or of fewer than
``MIN_WINDOW_SAMPLES`` samples. A run with no samples at all (an FMU failed at
initialisation) gives None for every per-joint value.
"""
from __future__ import annotations

import math

import numpy as np

T_FROM = 2.0
# an RMS or maximum over fewer samples than this is no statistic of the window: None (n/a)
MIN_WINDOW_SAMPLES = 2
# the recorded signals compute() needs (always recorded by `spacerobot simulate --record`)
REQUIRED = ("plant.q1", "plant.q2", "plant.theta1", "plant.theta2", "plant.q0",
            "controller.qd1", "controller.qd2", "controller.tau1", "controller.tau2")


def settling_time(t: np.ndarray, x: np.ndarray, tol: float):
    """First time after which |x| <= tol until the end; None if |x| > tol at the end."""
    bad = np.flatnonzero(np.abs(x) > tol)
    if bad.size == 0:
        return float(t[0])
    if bad[-1] == len(t) - 1:
        return None
    return float(t[bad[-1] + 1])


# compute()'s entries that are not numeric columns (left out of sweep tables)
NOT_COLUMNS = ("error", "window", "status")


def overshoot(e: np.ndarray) -> float:
    s0 = np.sign(e[0]) if e[0] != 0 else 1.0
    return float(max(0.0, np.max(-s0 * e)))


def joint_metrics(t, e, defl, tau, t_from=T_FROM) -> dict:
    if not t.size:
        return dict.fromkeys(("settle_005", "settle_001", "overshoot", "rms_e", "max_e",
                              "rms_defl", "settle_defl", "max_tau"))
    w = t >= t_from - 1e-12
    fits = int(w.sum()) >= MIN_WINDOW_SAMPLES
    return dict(
        settle_005=settling_time(t, e, 0.05),
        settle_001=settling_time(t, e, 0.01),
        overshoot=overshoot(e),
        rms_e=float(np.sqrt(np.mean(e[w] ** 2))) if fits else None,
        max_e=float(np.max(np.abs(e[w]))) if fits else None,
        rms_defl=float(np.sqrt(np.mean(defl[w] ** 2))) if fits else None,
        settle_defl=settling_time(t, defl, 0.01),
        max_tau=float(np.max(np.abs(tau))) if tau.size else math.nan,
    )


def compute(result, t_from=T_FROM) -> dict:
    """Metrics of a Result recorded with the plant/controller loop's standard names."""
    t = result.time
    d = result.data
    out = {"joints": {}}
    for i in (1, 2):
        e = d[f"controller.qd{i}"] - d[f"plant.q{i}"]
        defl = d[f"plant.theta{i}"] - d[f"plant.q{i}"]
        out["joints"][i] = joint_metrics(t, e, defl, d[f"controller.tau{i}"], t_from)
    q0 = d["plant.q0"]
    out["base_drift"] = float(q0[-1] - q0[0]) if q0.size else None
    out["max_base_dev"] = float(np.max(np.abs(q0 - q0[0]))) if q0.size else None
    out["complete"] = bool(result.complete)
    out["diverged"] = bool(result.diverged)
    out["diverged_at"] = result.diverged["time"] if result.diverged else None
    out["stop_time"] = float(t[-1]) if t.size else 0.0
    out["error"] = result.error
    out["status"] = result.status
    end = float(t[-1]) if t.size else None
    n_window = int(np.sum(t >= t_from - 1e-12)) if t.size else 0
    out["window"] = {"from": float(t_from), "to": end,
                     "fits": n_window >= MIN_WINDOW_SAMPLES}
    return out


def window_note(m: dict) -> str | None:
    """One line saying the RMS/max window did not fit the run (None when it did)."""
    w = m.get("window") or {}
    if w.get("fits", True):
        return None
    if w.get("to") is None:
        return "no metrics: no samples were recorded"
    if w["to"] < w["from"] - 1e-12:
        return (f"RMS/max over [{w['from']:g} s, T] not computed: the run ends at "
                f"{w['to']:g} s, before the window starts")
    return (f"RMS/max over [{w['from']:g} s, {w['to']:g} s] not computed: one sample in "
            f"the window, at least {MIN_WINDOW_SAMPLES} needed")
