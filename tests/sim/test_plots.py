"""Figures a reader can read: axis labels with units, no overlapping text, zeros on log axes shown.

Every figure the reports write (sim/plots.py: path, clearance, solver time, FPR, infeasibility,
inputs; sim/beyond.py: paths with plans and events, distance to the goal with events) is drawn
from short closed-loop runs with the stand-in solver of tests/support/closed_loop.py and caught at
savefig. Checked on the drawn figure:

* every axes has a y label with a unit in brackets, and an x label with a unit wherever its x
  tick labels are shown;
* no two pieces of text (titles, axis labels, tick labels, legend entries, annotations) overlap;
* on a log axis every plotted value is finite and positive: a zero of the log is drawn at a floor
  below the smallest positive value, and the legend says so.
"""
from __future__ import annotations

import itertools
import re
from pathlib import Path
from typing import List, Tuple

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from sim import beyond  # noqa: E402
from sim.controllers import NmpcController  # noqa: E402
from sim.loop import RunConfig, run_scenario  # noqa: E402
from sim.plots import figures, log_floor, plot_inputs  # noqa: E402
from sim.scene import load_scenario  # noqa: E402
from support.closed_loop import SCEN, FakeSolver  # noqa: E402

UNIT = re.compile(r"\[[^\]]+\]")


@pytest.fixture(scope="module")
def results():
    """Two runs of the opening scenario; the second with zeros and spread values of fpr and ||G||."""
    sc = load_scenario(SCEN / "opening.json")
    out = []
    for name in ("nmpc", "variant"):
        res = run_scenario(sc, RunConfig(perception="lidar", max_time_s=3.0, progress=False),
                           controller=NmpcController(FakeSolver(), sc.goal))
        res.summary["controller"] = name
        out.append(res)
    rng = np.random.default_rng(1)
    for k, row in enumerate(out[1].log):
        row["f2_norm"] = 0.0 if k % 3 == 0 else float(10 ** rng.uniform(-6, -1))
        row["fpr"] = 0.0 if k % 5 == 0 else float(10 ** rng.uniform(-7, -3))
    return out


@pytest.fixture
def caught(monkeypatch) -> List[Tuple[Figure, str]]:
    """Figures as they are saved (the drawing code closes them right after)."""
    got: List[Tuple[Figure, str]] = []
    original = Figure.savefig

    def savefig(self, fname, *a, **k):
        got.append((self, str(fname)))
        return original(self, fname, *a, **k)
    monkeypatch.setattr(Figure, "savefig", savefig)
    return got


def _texts(fig: Figure):
    """(what, text, bbox) of every drawn piece of text."""
    canvas = FigureCanvasAgg(fig)  # pyplot has closed the figure: draw it on a canvas of its own
    canvas.draw()
    r = canvas.get_renderer()
    out = []
    for ax in fig.axes:
        items = [("title", ax.title), ("xlabel", ax.xaxis.label), ("ylabel", ax.yaxis.label)]
        lo, hi = sorted(ax.get_xlim())
        items += [("xtick", t) for t, v in zip(ax.get_xticklabels(), ax.get_xticks()) if lo <= v <= hi]
        lo, hi = sorted(ax.get_ylim())
        items += [("ytick", t) for t, v in zip(ax.get_yticklabels(), ax.get_yticks()) if lo <= v <= hi]
        if ax.get_legend() is not None:
            items += [("legend", t) for t in ax.get_legend().get_texts()]
        items += [("annotation", t) for t in ax.texts]
        for what, t in items:
            if t.get_visible() and t.get_text().strip():
                out.append((what, t.get_text(), t.get_window_extent(r)))
    return out


def _overlaps(fig: Figure) -> List[str]:
    bad = []
    for (w1, t1, b1), (w2, t2, b2) in itertools.combinations(_texts(fig), 2):
        dx = min(b1.x1, b2.x1) - max(b1.x0, b2.x0)
        dy = min(b1.y1, b2.y1) - max(b1.y0, b2.y0)
        if dx > 1 and dy > 1:
            bad.append(f"{w1} {t1!r} overlaps {w2} {t2!r}")
    return bad


def _check(fig: Figure, name: str, sources: dict) -> None:
    problems = _overlaps(fig)
    for ax in fig.axes:
        if not UNIT.search(ax.get_ylabel()):
            problems.append(f"y label {ax.get_ylabel()!r} without a unit")
        if any(t.get_visible() and t.get_text() for t in ax.get_xticklabels()) and not UNIT.search(ax.get_xlabel()):
            problems.append(f"x label {ax.get_xlabel()!r} without a unit")
        if ax.get_yscale() == "log":
            legend = [t.get_text() for t in ax.get_legend().get_texts()] if ax.get_legend() else []
            for line in ax.get_lines():
                y = np.asarray(line.get_ydata(), float)
                if not np.all(np.isfinite(y) & (y > 0)):
                    problems.append(f"log axis: line {line.get_label()!r} has values that are not drawn")
            column = sources.get(name)
            if column is not None and any(np.any(v == 0) for v in column):
                floor = log_floor(column)
                assert all(floor < np.min(v[v > 0]) for v in column if np.any(v > 0))
                if not any("floor" in t for t in legend):
                    problems.append("log axis with zeros: the legend does not name the floor")
                drawn = [np.asarray(line.get_ydata(), float) for line in ax.get_lines()][:len(column)]
                for v, d in zip(column, drawn):
                    assert np.array_equal(d[v == 0], np.full(int(np.sum(v == 0)), floor))
    assert not problems, f"{name}: " + "; ".join(problems)


def test_report_figures_are_readable(results, caught, tmp_path):
    figs = figures(results, tmp_path)
    plot_inputs(results[0], tmp_path / "inputs.png")
    assert set(figs) == {"path", "clearance", "solver_time", "fpr", "infeasibility"}
    sources = {"fpr.png": [r.column("fpr") for r in results], "infeasibility.png": [r.column("f2_norm") for r in results]}
    assert len(caught) == 6
    for fig, fname in caught:
        _check(fig, Path(fname).name, sources)
    # the clearance plot's reference lines (0.4 m and 0.3 m, close together) are named in the legend
    clearance = next(f for f, n in caught if n.endswith("clearance.png"))
    legend = [t.get_text() for t in clearance.axes[0].get_legend().get_texts()]
    assert "safety distance 0.4 m" in legend and "UAV radius 0.3 m" in legend


def test_beyond_figures_are_readable(results, caught, tmp_path):
    plan = results[0].path[::20, :2]
    t_stall = float(results[0].column("t")[20])
    events = [{"kind": "stall", "t": t_stall, "position": tuple(results[0].path[200, :2])},
              {"kind": "escape_start", "t": t_stall, "waypoint": (2.0, 1.0)},
              {"kind": "escape_end", "t": t_stall + 0.1, "position": tuple(results[0].path[220, :2])}]
    beyond._plot_paths(results, ["paper", "beyond"], tmp_path / "paths.png", "opening: paths", capsule=True,
                       plans=[plan], events=events)
    beyond._plot_distance(results, ["paper", "beyond"], tmp_path / "distance.png", "opening: distance to the goal",
                          events=events)
    assert len(caught) == 2
    for fig, fname in caught:
        _check(fig, Path(fname).name, {})
    legend = [t.get_text() for t in caught[1][0].axes[0].get_legend().get_texts()]
    assert "stall" in legend and "escape ends" in legend


def test_log_floor():
    assert log_floor([np.array([0.0, 3e-5, 1.0])]) == pytest.approx(1e-6)
    assert log_floor([np.array([0.0]), np.array([2e-3])]) == pytest.approx(1e-4)
    assert log_floor([np.zeros(4)]) == 1e-12
