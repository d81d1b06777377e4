"""The figures cost what a screen needs and look the same (issue 27).

* Lines with many points per pixel column are thinned to the M4 points of each column
  (orchestrator/output/plots.py, ``thin_lines``): the PNG of a thinned line is compared
  with the PNG drawn from every point, pixel array against pixel array.
* The per-joint figures reuse one figure set-up, the comparison figures another: a figure
  drawn on a reused set-up is the same pixel array as the one drawn on a new figure.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import matplotlib.image as mpimg  # noqa: E402

from orchestrator.cosim.system import Scenario, run_scenario  # noqa: E402
from orchestrator.output import plots  # noqa: E402


def pixels(path) -> np.ndarray:
    return mpimg.imread(str(path))[..., :3]


def test_m4_keeps_first_last_lowest_highest_of_each_column():
    col = np.array([0, 0, 0, 0, 0, 1, 1, 1, 2])
    y = np.array([0.0, 5.0, -3.0, 1.0, 2.0, 7.0, 7.5, 6.0, 1.0])
    # column 0: first 0, last 4, lowest 2, highest 1; column 1: 5, 7, 7 (low), 6 (high)
    assert np.array_equal(plots.m4_indices(col, y), [0, 1, 2, 4, 5, 6, 7, 8])


@pytest.fixture(scope="module")
def dense_runs(built_fmus):
    """Two 20 s runs through the FMUs recorded every 1 ms (20,001 samples a signal):
    tau_f on, and tau_f off with B = 5 (a joint mode that rings)."""
    runs = []
    for params in ({}, {"controller.enable_fast": False, "plant.B1": 5.0, "plant.B2": 5.0}):
        r = run_scenario(Scenario(stop_time=20.0, output_interval=1e-3, parameters=params),
                         fmus=built_fmus)
        assert r.complete and len(r.time) == 20001, r.error
        runs.append(r)
    return runs


def _draw_all(runs, folder):
    on, damped = runs
    return [plots.plot_joint_tracking(on, folder / "joints.png"),
            plots.plot_rotor_tracking(damped, folder / "rotors.png"),
            plots.plot_comparison({"on": on, "B5": damped}, folder / "compare.png", "defl"),
            plots.paper_figure(on, damped, folder / "summary.png")]


# What thinning may change: antialiasing at line edges. A pixel on a line's edge is
# partly covered, and the path through the M4 points covers it a little differently than
# the path through every point (matplotlib's own path simplification, on by default in
# both renderings, does the same kind of thing). So: no channel off by more than 0.3 of
# full scale (measured: at most 0.25), and fewer than 0.05 % of the pixels off by more
# than 0.1 (measured: at most 0.014 %). A stroke that moved or was lost leaves pixels off
# by nearly full scale: keeping about one point a pixel column (the control below) does
# that to the ringing deflections (measured: 0.85 and more).
MAX_EDGE = 0.3
MAX_SHARE = 5e-4


def _compare(a, b):
    d = np.abs(pixels(a) - pixels(b)).max(axis=2)
    return float(d.max()), float(np.mean(d > 0.1))


def test_thinned_lines_draw_the_picture_of_every_point(dense_runs, tmp_path, monkeypatch):
    thinned_dir, full_dir, naive_dir = (tmp_path / n for n in ("thin", "full", "naive"))
    sizes = []
    real_thin = plots.thin_lines

    def counting(fig, dpi, **kw):
        before = [len(line.get_xdata()) for ax in fig.axes for line in ax.get_lines()]
        real_thin(fig, dpi, **kw)
        after = [len(line.get_xdata()) for ax in fig.axes for line in ax.get_lines()]
        sizes.append((sum(before), sum(after)))

    monkeypatch.setattr(plots, "thin_lines", counting)
    thinned = _draw_all(dense_runs, thinned_dir)
    # the lines were thinned (else the comparison below proves nothing): to less than a
    # third of their points in every figure
    assert all(after < before / 3 for before, after in sizes), sizes

    monkeypatch.setattr(plots, "thin_lines", lambda fig, dpi, **kw: None)
    full = _draw_all(dense_runs, full_dir)

    def naive(fig, dpi, **kw):          # every 30th point: about one a pixel column
        for ax in fig.axes:
            ax.get_xlim()
            for line in ax.get_lines():
                x, y = line.get_data(orig=True)
                line.set_data(x[::30], y[::30])

    monkeypatch.setattr(plots, "thin_lines", naive)
    naive_pngs = _draw_all(dense_runs, naive_dir)

    seen = {}
    for a, b, c in zip(thinned, full, naive_pngs):
        seen[a.name] = (_compare(a, b), _compare(c, b))
    for name, ((worst, share), _) in seen.items():
        assert worst <= MAX_EDGE and share < MAX_SHARE, (name, worst, share)
    # where the deflections ring over few pixels, one point a column loses strokes
    for name in ("compare.png", "summary.png"):
        worst_naive, share_naive = seen[name][1]
        assert worst_naive > MAX_EDGE or share_naive >= MAX_SHARE, (name, seen[name])


def test_reused_set_up_draws_what_a_new_figure_draws(dense_runs, tmp_path, monkeypatch):
    on, damped = dense_runs
    # on the set-up reused after two other figures (another run, other colours and labels)
    plots.plot_rotor_tracking(on, tmp_path / "before1.png")
    plots.plot_joint_tracking(damped, tmp_path / "before2.png", "a longer title than the next")
    reused = plots.plot_joint_tracking(on, tmp_path / "reused.png")
    # on a new one
    monkeypatch.setattr(plots, "_PER_JOINT", {})
    new = plots.plot_joint_tracking(on, tmp_path / "new.png")
    assert np.array_equal(pixels(reused), pixels(new))


def test_reused_comparison_set_up_draws_what_a_new_figure_draws(dense_runs, tmp_path,
                                                                 monkeypatch):
    on, damped = dense_runs
    # a run whose errors peak late (no initial transient): its panels have no peak note,
    # where those of the paper's runs have one (their initial transients run off scale)
    late = dataclasses.replace(on, data=dict(on.data, **{
        f"controller.qd{i}": on.data[f"plant.q{i}"] + 1e-3 * on.time for i in (1, 2)}))
    # after a comparison of other runs in another order, of the other signal
    plots.plot_comparison({"B5": damped, "on": on}, tmp_path / "before.png", "defl",
                          "a longer title than the next")
    reused = plots.plot_comparison({"on": on, "late": late}, tmp_path / "reused.png", "e")
    monkeypatch.setattr(plots, "_COMPARISON", {})
    new = plots.plot_comparison({"on": on, "late": late}, tmp_path / "new.png", "e")
    assert np.array_equal(pixels(reused), pixels(new))


def test_each_figure_is_drawn_once(dense_runs, tmp_path, monkeypatch):
    """tight_layout measures the figure, then savefig draws it once (matplotlib would draw
    it a second time, with drawing disabled, for the layout engine tight_layout leaves)."""
    from matplotlib.figure import Figure

    draws = []
    real_draw = Figure.draw

    def counting(self, renderer):
        draws.append(self)
        return real_draw(self, renderer)

    monkeypatch.setattr(Figure, "draw", counting)
    for png in _draw_all(dense_runs, tmp_path):
        assert png.stat().st_size > 0
    assert len(draws) == 4, len(draws)


def test_compare_figures_give_each_case_its_own_scale(dense_runs, tmp_path, monkeypatch):
    """Issue 26: one panel per case and joint, scaled to what the case does after the
    metrics' window start (2 s), not one fixed scale that flattens them all."""
    figs = []
    real_save = plots.save_figure
    monkeypatch.setattr(plots, "save_figure",
                        lambda fig, path, reused=False: figs.append(fig) or
                        real_save(fig, path, reused=True))
    on, damped = dense_runs
    plots.plot_comparison({"on": on, "B5": damped}, tmp_path / "e.png", "e")
    (fig,) = figs
    axes = fig.axes
    assert len(axes) == 4                                   # 2 cases x 2 joints
    for ax, (r, i) in zip(axes, [(on, 1), (on, 2), (damped, 1), (damped, 2)]):
        e = r.data[f"controller.qd{i}"] - r.data[f"plant.q{i}"]
        late = abs(e[r.time >= 2.0]).max()
        lo, hi = ax.get_ylim()
        assert hi == -lo == pytest.approx(1.25 * late)      # the late error fills the panel
        assert hi < 0.1                                     # not the old fixed 0.6 rad
