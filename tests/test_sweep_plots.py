"""Sweep plots (issue 26): a Monte Carlo scatter scales each x axis by how its parameter
is drawn, whatever the values' span."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from orchestrator.sweep import plots  # noqa: E402
from orchestrator.sweep.design import random_dist  # noqa: E402


def _rows(n=40, seed=1):
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n):
        rows.append({"status": "ok", "plant.K1": repr(float(rng.uniform(1.0, 100.0))),
                     "plant.B1": repr(float(np.exp(rng.uniform(np.log(100.0), np.log(1000.0))))),
                     "m": repr(float(k))})
    return rows


def test_scatter_axes_follow_the_distributions(monkeypatch, tmp_path):
    """A uniform parameter over 1..100 (a span of 100x, which the old heuristic drew on a
    log axis) gets a linear axis; a log-uniform one over 100..1000 (10x, drawn linear
    before) a log axis."""
    dists = [random_dist("plant.K1", "uniform:1:100"), random_dist("plant.B1", "loguniform:100:1000")]
    assert [d.axis_scale() for d in dists] == ["linear", "log"]
    figs = []
    real_save = plots.save_figure
    monkeypatch.setattr(plots, "save_figure", lambda fig, path: figs.append(fig) or
                        real_save(fig, path, reused=True))
    plots.plot_metric(_rows(), "m", [], [d.name for d in dists], tmp_path / "p.png",
                      scales={d.name: d.axis_scale() for d in dists})
    (fig,) = figs
    axes = {ax.get_xlabel(): ax.get_xscale() for ax in fig.axes if ax.get_visible()}
    assert axes == {"plant.K1": "linear", "plant.B1": "log"}
    assert (tmp_path / "p.png").stat().st_size > 0
