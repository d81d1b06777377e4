"""Figures like the paper's Figs 3-6 and an animation of the robot (PNG / GIF)."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

DPI = 110      # of every PNG


def save_figure(fig, path, reused: bool = False):
    """tight_layout, lines thinned to what the pixels show (:func:`thin_lines`), save as PNG
    (creating the folder) drawing the figure once, close (unless ``reused``: a figure
    set-up kept for the next figure of its kind); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    # tight_layout leaves a placeholder layout engine behind, and savefig draws a figure
    # that has one twice (the first time with drawing disabled, for the layout): the
    # layout is done, so the figure goes without one and is drawn once
    fig.set_layout_engine(None)
    thin_lines(fig, DPI)
    fig.savefig(path, dpi=DPI)
    if not reused:
        plt.close(fig)
    return path


def m4_indices(col: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The points a line needs in each pixel column (M4: the first, last, lowest and
    highest point of each run of equal ``col``), sorted: a line through them rasterises
    like the line through every point, since within a pixel column a line only reaches
    from its lowest to its highest point and enters and leaves at the first and last."""
    n = len(col)
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    ends = np.r_[starts[1:], n] - 1
    seg = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, n]))
    order = np.lexsort((y, seg))                 # by column, then by value
    return np.unique(np.concatenate([starts, ends, order[starts], order[ends]]))


def thin_lines(fig, dpi: float, per_column: int = 16, bins: int = 2):
    """Replace the data of each line with more than ``per_column`` points per pixel column
    of its axes (linear x, x increasing, finite values) by the points of
    :func:`m4_indices` of ``bins`` columns a pixel at ``dpi`` (two: half a pixel wide, so
    the antialiased edges stay closer to those of every point): at most 8 a pixel, so a
    line is thinned only where that at least halves it (the paper's 2,001 samples over
    20 s are drawn as they are; a 1 ms recording's 20,001 are not). Call after the
    layout: the axes' limits (kept: the thinned line has the same extremes) and pixel
    width are then final. What it changes in the picture is antialiasing at the edges of
    the lines (tests/test_plots.py)."""
    width_px = fig.get_figwidth() * dpi
    for ax in fig.axes:
        if ax.get_xscale() != "linear":
            continue
        x0, x1 = ax.get_xlim()                   # resolves a pending autoscale first
        pos = ax.get_position()
        columns = pos.width * width_px * bins
        if x1 <= x0 or columns < 1:
            continue
        for line in ax.get_lines():
            x, y = (np.asarray(v, dtype=float) for v in line.get_data(orig=True))
            if x.ndim != 1 or len(x) <= per_column * columns / bins or x.shape != y.shape \
                    or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))) \
                    or np.any(np.diff(x) < 0):
                continue
            col = np.floor(pos.x0 * width_px * bins + (x - x0) / (x1 - x0) * columns)
            keep = m4_indices(col, y)
            line.set_data(x[keep], y[keep])


# the per-joint figures' set-up (figure, two stacked axes, two lines in each), made on
# first use and reused by every per-joint figure of the process (see _per_joint)
_PER_JOINT: dict = {}


def _per_joint_setup():
    fig = _PER_JOINT.get("fig")
    if fig is None or not plt.fignum_exists(fig.number):
        fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        lines = []
        for ax in axes:
            ref, = ax.plot([], [], "k--", lw=1.2)
            sig, = ax.plot([], [], lw=1.1)
            ax.grid(alpha=0.3)
            lines.append((ref, sig))
        _PER_JOINT.update(fig=fig, axes=axes, lines=lines)
    fig = _PER_JOINT["fig"]
    # the layout of a new figure: tight_layout then starts where it starts there
    fig.subplots_adjust(**{k: matplotlib.rcParams[f"figure.subplot.{k}"]
                           for k in ("left", "right", "bottom", "top", "wspace", "hspace")})
    return fig, _PER_JOINT["axes"], _PER_JOINT["lines"]


def _per_joint(result, path, title, ref, sig, ref_label, sig_label, ylabel, color):
    """Two stacked axes (joint 1, joint 2): signal ``sig{i}`` against reference ``ref{i}``,
    drawn on the reused set-up: the same picture as a new figure (tests/test_plots.py)."""
    t, d = result.time, result.data
    fig, axes, lines = _per_joint_setup()
    for i, ax, (ref_line, sig_line) in zip((1, 2), axes, lines):
        ref_line.set_data(t, d[f"{ref}{i}"])
        ref_line.set_label(ref_label.format(i=i))
        sig_line.set_data(t, d[f"{sig}{i}"])
        sig_line.set_color(color)
        sig_line.set_label(sig_label.format(i=i))
        ax.set_ylabel(ylabel.format(i=i))
        ax.relim()
        ax.autoscale_view()
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(title + ("" if result.complete else "  (run stopped: incomplete)"))
    return save_figure(fig, path, reused=True)


def plot_joint_tracking(result, path, title="Joint angle tracking"):
    """Fig 3 / Fig 5: q_i and qd_i against time."""
    return _per_joint(result, path, title, "controller.qd", "plant.q", "q{i}d (desired)",
                      "q{i} (joint)", "q{i} [rad]", "C0")


def plot_rotor_tracking(result, path, title="Rotor angle tracking"):
    """Fig 4 / Fig 6: theta_i against q_i."""
    return _per_joint(result, path, title, "plant.q", "plant.theta", "q{i} (joint)",
                      "theta{i} (rotor)", "angle {i} [rad]", "C3")


def _panel_scale(t, y, t_from: float) -> tuple[float, float, float]:
    """(half-height of a panel's y scale, the peak |y|, its time): 1.25 x the largest |y|
    from ``t_from`` on (the metrics' window, after the initial transient), or over the whole
    run when it ends before; at least 1e-9."""
    a = np.abs(np.asarray(y, dtype=float))
    late = a[np.asarray(t) >= t_from - 1e-12]
    ref = late if late.size else a
    k = int(np.argmax(a)) if a.size else 0
    return (max(1.25 * float(ref.max()) if ref.size else 0.0, 1e-9),
            float(a[k]) if a.size else 0.0, float(t[k]) if a.size else 0.0)


# the comparison figures' set-ups (figure, n x 2 axes, a line and a peak note in each),
# one per number of rows, made on first use and reused (see plot_comparison)
_COMPARISON: dict = {}


def _comparison_setup(n: int):
    got = _COMPARISON.get(n)
    if got is None or not plt.fignum_exists(got["fig"].number):
        fig, axes = plt.subplots(n, 2, figsize=(9, 1.45 * n + 1.1), sharex=True,
                                 squeeze=False)
        cells = []
        for k in range(n):
            for ax in axes[k]:
                line, = ax.plot([], [], color=f"C{k}", lw=1.0)
                note = ax.text(0.99, 0.93, "", transform=ax.transAxes, ha="right", va="top",
                               fontsize=7)
                ax.tick_params(labelsize=7)
                ax.grid(alpha=0.3)
                cells.append((ax, line, note))
        for ax in axes[-1]:
            ax.set_xlabel("time [s]")
        got = _COMPARISON[n] = dict(fig=fig, cells=cells)
    fig = got["fig"]
    fig.subplots_adjust(**{k: matplotlib.rcParams[f"figure.subplot.{k}"]
                           for k in ("left", "right", "bottom", "top", "wspace", "hspace")})
    return fig, got["cells"]


def plot_comparison(results: dict, path, signal="e", title="Tracking error e = qd - q"):
    """Tracking error (signal='e') or deflection ('defl') of several runs: one row of
    panels per run, joint 1 and joint 2, each on its own scale (1.25 x its largest value
    after the metrics' window start, so the runs' differences show; a larger initial
    transient runs off the panel, its peak is written in it). Drawn on a set-up reused
    for every comparison figure of as many runs: the same picture as a new figure
    (tests/test_plots.py)."""
    from orchestrator.analysis.metrics import T_FROM

    fig, cells = _comparison_setup(len(results))
    name = "e" if signal == "e" else "theta-q"
    panels = [(label, r, i) for label, r in results.items() for i in (1, 2)]
    for (label, r, i), (ax, line, note) in zip(panels, cells):
        d = r.data
        y = (d[f"controller.qd{i}"] - d[f"plant.q{i}"]) if signal == "e" else \
            (d[f"plant.theta{i}"] - d[f"plant.q{i}"])
        line.set_data(r.time, y)
        lim, peak, t_peak = _panel_scale(r.time, y, T_FROM)
        ax.set_ylim(-lim, lim)
        note.set_text(f"peak {peak:.3g} rad at t = {t_peak:.3g} s (off scale)"
                      if peak > lim else "")
        ax.set_title(f"{label}: joint {i}", fontsize=8, loc="left")
        ax.set_ylabel(f"{name}{i} [rad]", fontsize=8)
    for ax, _, _ in cells:              # the shared time axis: from every run's data
        ax.relim()
    for ax, _, _ in cells:
        ax.autoscale_view(scaley=False)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path, reused=True)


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
