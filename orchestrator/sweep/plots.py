"""Plots of sweep metrics (matplotlib, Agg): heatmap over two axes, line over one, scatter.

* two plot axes (default: the first two grid axes with more than one value): heatmap of
  the metric's mean over every other dimension (other grid axes, random draws); cells
  where a case did not finish ok are marked with x, cells without a value are grey;
* one axis: mean line with the min-max band over the other dimensions, and the points;
* no grid axis (a pure random design): scatter of the metric against each random
  parameter, each x axis scaled as its parameter is drawn (``scales``: log for a
  log-uniform parameter, linear for a uniform, normal or choice one); cases not ok are
  drawn as red x at the bottom.
"""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from orchestrator.output.plots import save_figure  # noqa: E402
from orchestrator.sweep.table import to_float  # noqa: E402


def _label(v: str) -> str:
    f = to_float(v)
    if v in ("True", "False") or math.isnan(f):
        return v
    return f"{f:.4g}"


def _logscale(ax, x):
    """Log x axis for positive values spanning 20x or more (e.g. a loguniform stiffness)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size > 1 and np.all(x > 0) and x.max() / x.min() >= 20:
        ax.set_xscale("log")


def _values(rows, name):
    vals = sorted({r[name] for r in rows}, key=lambda s: (to_float(s), s))
    return vals


def default_axes(rows, grid: list[str]) -> list[str]:
    return [g for g in grid if len({r[g] for r in rows}) > 1][:2]


def plot_metric(rows: list[dict], metric: str, grid: list[str], random: list[str], path,
                axes: list[str] | None = None, labels: dict | None = None,
                scales: dict | None = None) -> Path:
    """Plot one metric column of the table rows; ``labels``: axis name -> axis label;
    ``scales``: random parameter -> 'log' or 'linear', the x scale of its scatter
    (:meth:`orchestrator.sweep.design.Dist.axis_scale`; a parameter without one: log when
    its values are positive and span 20x or more)."""
    if rows and metric not in rows[0]:
        raise KeyError(metric)
    axes = list(axes) if axes else default_axes(rows, grid)
    n_bad = sum(r["status"] != "ok" for r in rows)
    title = f"{metric}  ({len(rows)} cases" + (f", {n_bad} not ok)" if n_bad else ")")
    lab = dict(labels or {})
    if len(axes) >= 2:
        fig = _heatmap(rows, metric, axes[0], axes[1], title, lab)
    elif len(axes) == 1:
        fig = _line(rows, metric, axes[0], title, lab)
    else:
        fig = _scatter(rows, metric, random or [], title, lab, scales or {})
    return save_figure(fig, path)


# metrics that describe how a run ended: averaged over every case (a fraction), not ok ones too
STATUS_METRICS = ("complete", "diverged")


def _usable(r, metric) -> bool:
    return r["status"] == "ok" or metric in STATUS_METRICS


def _cells(rows, metric, keys):
    cells = defaultdict(list)
    bad = defaultdict(bool)
    for r in rows:
        k = tuple(r[a] for a in keys)
        y = to_float(r.get(metric, ""))
        if r["status"] != "ok":
            bad[k] = True
        if _usable(r, metric) and math.isfinite(y):
            cells[k].append(y)
    return cells, bad


def _heatmap(rows, metric, xa, ya, title, lab):
    xs, ys = _values(rows, xa), _values(rows, ya)
    cells, bad = _cells(rows, metric, (xa, ya))
    Z = np.full((len(ys), len(xs)), np.nan)
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            v = cells.get((x, y))
            if v:
                Z[i, j] = float(np.mean(v))
    fig, ax = plt.subplots(figsize=(max(5.0, 0.7 * len(xs) + 2.5), max(4.0, 0.5 * len(ys) + 2)))
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.8")
    im = ax.imshow(np.ma.masked_invalid(Z), origin="lower", aspect="auto", cmap=cmap)
    fig.colorbar(im, ax=ax, label=metric)
    ax.set_xticks(range(len(xs)), [_label(x) for x in xs], rotation=45 if len(xs) > 6 else 0)
    ax.set_yticks(range(len(ys)), [_label(y) for y in ys])
    ax.set_xlabel(lab.get(xa, xa))
    ax.set_ylabel(lab.get(ya, ya))
    small = len(xs) * len(ys) <= 150
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            if bad.get((x, y)):
                ax.text(j, i, "x", ha="center", va="center", color="red", fontsize=12)
            elif small and np.isfinite(Z[i, j]):
                light = im.norm(Z[i, j]) > 0.6          # viridis is light at the top
                ax.text(j, i, f"{Z[i, j]:.3g}", ha="center", va="center",
                        color="k" if light else "w", fontsize=7)
    ax.set_title(title, fontsize=10)
    return fig


def _line(rows, metric, xa, title, lab):
    xs = _values(rows, xa)
    cells, bad = _cells(rows, metric, (xa,))
    xf = np.array([to_float(x) for x in xs])
    numeric = np.all(np.isfinite(xf))
    pos = xf if numeric else np.arange(len(xs))
    mean = np.array([np.mean(cells[(x,)]) if cells.get((x,)) else np.nan for x in xs])
    lo = np.array([np.min(cells[(x,)]) if cells.get((x,)) else np.nan for x in xs])
    hi = np.array([np.max(cells[(x,)]) if cells.get((x,)) else np.nan for x in xs])
    fig, ax = plt.subplots(figsize=(7, 4))
    if np.any(hi > lo):
        ax.fill_between(pos, lo, hi, alpha=0.25, color="C0", label="min-max")
    for p, x in zip(pos, xs):
        v = cells.get((x,), [])
        ax.plot([p] * len(v), v, ".", color="C0", ms=3, alpha=0.5)
    ax.plot(pos, mean, "o-", color="C0", label="mean" if np.any(hi > lo) else metric)
    for p, x in zip(pos, xs):
        if bad.get((x,)):
            ax.axvline(p, color="red", lw=0.8, ls=":")
    if not numeric:
        ax.set_xticks(pos, [_label(x) for x in xs])
    else:
        _logscale(ax, pos)
    ax.set_xlabel(lab.get(xa, xa))
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title + ("  (red: a case not ok)" if any(bad.values()) else ""), fontsize=10)
    return fig


def _scatter(rows, metric, names, title, lab, scales=None):
    names = names or ["case"]
    n = len(names)
    cols = min(n, 3)
    nrows = math.ceil(n / cols)
    fig, axs = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.4 * nrows), squeeze=False)
    y = np.array([to_float(r.get(metric, "")) if _usable(r, metric) else np.nan for r in rows])
    ok = np.isfinite(y)
    floor = np.nanmin(y) if ok.any() else 0.0
    for k, name in enumerate(names):
        ax = axs[k // cols][k % cols]
        x = np.array([to_float(r[name]) for r in rows])
        ax.plot(x[ok], y[ok], ".", ms=4, color="C0")
        if (~ok).any():
            ax.plot(x[~ok], np.full((~ok).sum(), floor), "x", color="red", ms=5, label="not ok")
            ax.legend(fontsize=7)
        if name in (scales or {}):
            ax.set_xscale(scales[name])
        else:
            _logscale(ax, x)
        ax.set_xlabel(lab.get(name, name))
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
    for k in range(n, nrows * cols):
        axs[k // cols][k % cols].set_visible(False)
    fig.suptitle(title, fontsize=10)
    return fig
