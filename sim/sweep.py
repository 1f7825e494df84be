"""Tuning sweep: the closed loop over a grid of weights, without regenerating the solver.

    python -m sim sweep --grid 'qx.2=20,40,80' --grid 'qdu.1=10,20' \
        [--scenarios cylinder,two_walls,opening] [--workers 2] [--perception ideal] [--out DIR]

The tunable build (``sim.variants`` "tune": weights qx (8), qu (3), qdu (3) as runtime parameter
blocks after the paper's 77 numbers, defaults from examples/uav_nav.tuning.toml) is generated once;
each grid point only changes numbers in the parameter vector. A grid axis is
``BLOCK.INDEX=v1,v2,...`` (0-based index; ``BLOCK.I:J`` sets entries I..J-1 together, ``BLOCK``
alone sets the whole block). The grid is the product of the axes; unset entries keep their defaults.
"""
from __future__ import annotations

import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .report import _fmt
from .study import RunSpec, run_specs

WEIGHT_SIZES = {"qx": 8, "qu": 3, "qdu": 3}
_AXIS = re.compile(r"^\s*([a-zA-Z_]\w*)(?:\.(\d+)(?::(\d+))?)?\s*=\s*(.+)$")


@dataclass(frozen=True)
class Axis:
    """One grid axis: entries [start, stop) of a weight block take each of `values` in turn."""

    block: str
    start: int
    stop: int
    values: tuple[float, ...]

    @property
    def key(self) -> str:
        if self.start == 0 and self.stop == WEIGHT_SIZES[self.block]:
            return self.block
        if self.stop == self.start + 1:
            return f"{self.block}.{self.start}"
        return f"{self.block}.{self.start}:{self.stop}"


def parse_axis(text: str) -> Axis:
    """Parse ``qx.2=20,40,80`` (also ``qx.0:2=1,2`` and ``qdu=...``); ValueError names the problem."""
    m = _AXIS.match(text)
    if not m:
        raise ValueError(f"grid {text!r}: expected BLOCK.INDEX=v1,v2,... (e.g. qx.2=20,40,80)")
    block, i, j, vals = m.group(1), m.group(2), m.group(3), m.group(4)
    if block not in WEIGHT_SIZES:
        raise ValueError(f"grid {text!r}: unknown weight block {block!r}; blocks: {', '.join(WEIGHT_SIZES)}")
    size = WEIGHT_SIZES[block]
    start = 0 if i is None else int(i)
    stop = size if i is None else (start + 1 if j is None else int(j))
    if not (0 <= start < stop <= size):
        raise ValueError(f"grid {text!r}: index out of range for {block} (size {size})")
    try:
        values = tuple(float(v) for v in vals.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"grid {text!r}: values must be numbers separated by commas") from None
    if not values or any(not np.isfinite(v) or v < 0 for v in values):
        raise ValueError(f"grid {text!r}: expected one or more finite non-negative weights")
    return Axis(block, start, stop, values)


def grid_points(axes: Sequence[Axis], defaults: dict[str, list[float]]) -> list[tuple[dict[str, float], dict[str, list[float]]]]:
    """Every grid point as (axis values by key, full weight blocks)."""
    points = []
    for combo in itertools.product(*(a.values for a in axes)):
        w = {k: list(map(float, v)) for k, v in defaults.items()}
        for a, v in zip(axes, combo):
            for k in range(a.start, a.stop):
                w[a.block][k] = v
        points.append(({a.key: v for a, v in zip(axes, combo)}, w))
    return points


def default_weights(tuning: dict[str, list[float]] | None = None) -> dict[str, list[float]]:
    """The tunable build's default blocks qx, qu, qdu (the tuning file's, else the paper's)."""
    from .variants import load_tuning

    t = tuning or load_tuning()
    return {"qx": list(t["Qx"]), "qu": list(t["Qu"]), "qdu": list(t["Qdu"])}


SWEEP_COLUMNS = [("reached", "reached", 0), ("time_to_goal_s", "time to goal [s]", 2),
                 ("min_clearance_m", "min clearance [m]", 3), ("solve_time_p95_ms", "p95 solve [ms]", 2),
                 ("solve_time_mean_ms", "mean solve [ms]", 2), ("collision", "collision", 0)]


def sweep_table(rows: Sequence[dict[str, Any]], keys: Sequence[str], markdown: bool = False) -> str:
    """Table of a sweep: weight values, scenario, then the metrics of SWEEP_COLUMNS."""
    head = list(keys) + ["scenario"] + [h for _, h, _ in SWEEP_COLUMNS]
    body = [[_fmt(r["weights_set"][k], 3) for k in keys] + [r["scenario"]]
            + [_fmt(r.get(c), d) for c, _, d in SWEEP_COLUMNS] for r in rows]
    if markdown:
        out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        return "\n".join(out + ["| " + " | ".join(b) + " |" for b in body])
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths))] + [fmt.format(*b) for b in body])


def run_sweep(axes: Sequence[Axis], scenarios: Sequence[str] = ("cylinder", "two_walls", "opening"),
              perception: str = "ideal", workers: int | None = None, seed: int = 0,
              generated_dir: str | Path | None = None, tuning: dict[str, list[float]] | None = None,
              out_dir: str | Path | None = None) -> list[dict[str, Any]]:
    """Run the grid on every scenario; returns one row per (grid point, scenario).

    Each row has ``weights_set`` (the axis values), ``weights`` (the full blocks) and the run summary.
    With out_dir, writes sweep.json and sweep.md there.
    """
    defaults = default_weights(tuning)
    points = grid_points(axes, defaults)
    specs = [RunSpec(label="tune", variant="tune", scenario=sc, perception=perception, seed=seed,
                     weights=w, tags={"point": i})
             for i, (_, w) in enumerate(points) for sc in scenarios]
    results = run_specs(specs, workers=workers, generated_dir=generated_dir, tuning=tuning)
    rows = []
    for spec, item in zip(specs, results):
        i = spec.tags["point"]
        row = {"weights_set": points[i][0], "weights": points[i][1], "scenario": spec.scenario,
               "perception": perception}
        row.update({k: v for k, v in item["summary"].items() if k not in ("scenario", "events")})
        rows.append(row)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        keys = [a.key for a in axes]
        (out / "sweep.json").write_text(json.dumps(rows, indent=2) + "\n")
        (out / "sweep.md").write_text("# Tuning sweep\n\n" + f"Perception {perception}; weights changed in the "
                                      "parameter vector of one tunable build.\n\n"
                                      + sweep_table(rows, keys, markdown=True) + "\n")
    return rows
