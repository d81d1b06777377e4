"""Figures like the paper's Figs 3-6 and an animation of the robot (PNG / GIF)."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def save_figure(fig, path):
    """tight_layout, save as PNG (creating the folder), close; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _per_joint(result, path, title, ref, sig, ref_label, sig_label, ylabel, color):
    """Two stacked axes (joint 1, joint 2): signal ``sig{i}`` against reference ``ref{i}``."""
    t, d = result.time, result.data
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for i, ax in zip((1, 2), axes):
        ax.plot(t, d[f"{ref}{i}"], "k--", lw=1.2, label=ref_label.format(i=i))
        ax.plot(t, d[f"{sig}{i}"], color, lw=1.1, label=sig_label.format(i=i))
        ax.set_ylabel(ylabel.format(i=i))
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(title + ("" if result.complete else "  (run stopped: incomplete)"))
    return save_figure(fig, path)


def plot_joint_tracking(result, path, title="Joint angle tracking"):
    """Fig 3 / Fig 5: q_i and qd_i against time."""
    return _per_joint(result, path, title, "controller.qd", "plant.q", "q{i}d (desired)",
                      "q{i} (joint)", "q{i} [rad]", "C0")


def plot_rotor_tracking(result, path, title="Rotor angle tracking"):
    """Fig 4 / Fig 6: theta_i against q_i."""
    return _per_joint(result, path, title, "plant.q", "plant.theta", "q{i} (joint)",
                      "theta{i} (rotor)", "angle {i} [rad]", "C3")


def plot_comparison(results: dict, path, signal="e", title="Tracking error e = qd - q"):
    """Overlay of several runs: tracking error (signal='e') or deflection ('defl') per joint."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for k, (label, r) in enumerate(results.items()):
        for i, ax in zip((1, 2), axes):
            d = r.data
            y = (d[f"controller.qd{i}"] - d[f"plant.q{i}"]) if signal == "e" else \
                (d[f"plant.theta{i}"] - d[f"plant.q{i}"])
            ax.plot(r.time, y, color=f"C{k}", lw=1.0, label=label)
    for i, ax in zip((1, 2), axes):
        ax.set_ylabel(("e" if signal == "e" else "theta-q") + f"{i} [rad]")
        ax.grid(alpha=0.3)
        ax.set_ylim(-0.6, 0.6)
    axes[0].legend(fontsize=7, ncol=2, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(title)
    return save_figure(fig, path)


def paper_figure(on, off_damped, path):
    """README figure: tau_f on vs tau_f off with B = 5 (joint 1 and 2 tracking + deflection)."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for col, (label, r) in enumerate((("tau_f on", on), ("tau_f off, B = 5 N m s/rad",
                                                          off_damped))):
        d, t = r.data, r.time
        for i in (1, 2):
            axes[0, col].plot(t, d[f"controller.qd{i}"], "k--", lw=1)
            axes[0, col].plot(t, d[f"plant.q{i}"], lw=1.2, label=f"q{i}")
            axes[1, col].plot(t, d[f"plant.theta{i}"] - d[f"plant.q{i}"], lw=1,
                              label=f"theta{i} - q{i}")
        axes[0, col].set_title(label)
        axes[0, col].legend(fontsize=8)
        axes[1, col].legend(fontsize=8)
        axes[1, col].set_xlabel("time [s]")
        for a in axes[:, col]:
            a.grid(alpha=0.3)
    axes[0, 0].set_ylabel("q, qd [rad]")
    axes[1, 0].set_ylabel("deflection [rad]")
    return save_figure(fig, path)


def animate(result, path, geometry: dict, fps=20, duration=None, progress=None):
    """GIF of base and arm. geometry: b0, L1, L2 [m] (drawing only). ``progress(t)`` is
    called with the simulated time of each frame written."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    d, t = result.data, result.time
    b0, L1, L2 = geometry["b0"], geometry["L1"], geometry["L2"]
    step = max(1, int(round((1.0 / fps) / max(t[1] - t[0], 1e-9)))) if len(t) > 1 else 1
    idx = np.arange(0, len(t), step)
    if duration is not None:
        idx = idx[t[idx] <= duration]
    x0, y0, q0 = d["plant.x0"], d["plant.y0"], d["plant.q0"]
    q1, q2 = d["plant.q1"], d["plant.q2"]
    a1 = q0 + q1
    a2 = a1 + q2
    j1 = np.stack([x0 + b0 * np.cos(q0), y0 + b0 * np.sin(q0)])
    j2 = j1 + L1 * np.stack([np.cos(a1), np.sin(a1)])
    tip = j2 + L2 * np.stack([np.cos(a2), np.sin(a2)])
    fig, ax = plt.subplots(figsize=(5, 5))
    reach = b0 + L1 + L2 + 1.0
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    half = 0.6
    base_line, = ax.plot([], [], "k-", lw=2)
    arm, = ax.plot([], [], "o-", color="C0", lw=3)
    trace, = ax.plot([], [], "C1-", lw=0.8)
    label = ax.text(0.02, 0.95, "", transform=ax.transAxes)

    def frame(k):
        i = idx[k]
        c, s = math.cos(q0[i]), math.sin(q0[i])
        corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half],
                            [-half, -half]])
        R = np.array([[c, -s], [s, c]])
        pts = corners @ R.T + [x0[i], y0[i]]
        base_line.set_data(pts[:, 0], pts[:, 1])
        arm.set_data([j1[0, i], j2[0, i], tip[0, i]], [j1[1, i], j2[1, i], tip[1, i]])
        trace.set_data(tip[0, : i + 1], tip[1, : i + 1])
        label.set_text(f"t = {t[i]:.2f} s")
        return base_line, arm, trace, label

    anim = FuncAnimation(fig, frame, frames=len(idx), blit=True)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=PillowWriter(fps=fps), progress_callback=None if progress is None
              else lambda k, n: progress(float(t[idx[k]])))
    plt.close(fig)
    return path
