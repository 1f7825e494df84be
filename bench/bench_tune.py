"""Throughput of the tuning search (prints figures; not a test).

    python bench/bench_tune.py [--trials 24] [--workers 1,2] [--scenarios cylinder,two_walls,opening]

For each worker count K, a fresh study (temporary folder) runs `--trials` trials of
``python -m sim tune``'s search (the default space of the tunable build, ideal perception) on an
embedded Dask LocalCluster of K worker processes, without the report. The figure is trials per
minute of wall time from the first trial submitted to the last one told (cluster start-up and
solver build excluded; both are printed), and the mean duration of one trial on its worker.

Writes bench/results/tune.json and tune.md and prints the table.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_model  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sim.tune import TuneConfig, run_study  # noqa: E402


def one(workers: int, trials: int, scenarios: list[str]) -> dict:
    """Run one study; returns its figures."""
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        log = io.StringIO()
        t0 = time.perf_counter()
        res = run_study(TuneConfig(scenarios=scenarios, out=Path(d) / "study", trials=trials, workers=workers,
                                   report=False, progress=log))
        total = time.perf_counter() - t0
        import optuna
        st = optuna.load_study(study_name="tune", storage=f"sqlite:///{Path(d) / 'study' / 'study.db'}")
        tr = [t for t in st.trials if t.datetime_start and t.datetime_complete]
        first = min(t.datetime_start for t in tr)
        last = max(t.datetime_complete for t in tr)
        span = (last - first).total_seconds()
        durations = [t.user_attrs["duration_s"] for t in tr if "duration_s" in t.user_attrs]
        workers_used = {t.user_attrs.get("worker") for t in tr}
    started = re.search(r"study .*", log.getvalue())
    return {"workers": workers, "trials": len(tr), "complete": res.complete, "span_s": span,
            "trials_per_minute": 60.0 * len(tr) / span, "mean_trial_s": sum(durations) / len(durations),
            "total_s": total, "overhead_s": total - span, "workers_used": len(workers_used),
            "header": started.group(0) if started else "", "load_before": load_before,
            "load_after": os.getloadavg()[0]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=24)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--scenarios", default="cylinder,two_walls,opening")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    args = ap.parse_args()
    scen = [s for s in args.scenarios.split(",") if s]
    rows = [one(int(k), args.trials, scen) for k in args.workers.split(",")]
    base = rows[0]["trials_per_minute"]
    head = ("| local workers | trials | trials per minute | speed-up | mean trial on its worker [s] | "
            "outside the trials (cluster start, build check) [s] | load average before, after |")
    lines = [f"Machine: {cpu_model()}, {os.cpu_count()} cores; battery {', '.join(scen)} (ideal perception), "
             f"{args.trials} trials each, default space. The load average shows the other work on the machine.",
             "", head, "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['workers']} | {r['trials']} | {r['trials_per_minute']:.1f} | "
                     f"{r['trials_per_minute'] / base:.2f}x | {r['mean_trial_s']:.2f} | {r['overhead_s']:.1f} | "
                     f"{r['load_before']:.1f}, {r['load_after']:.1f} |")
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "tune.md").write_text("# Tuning throughput (bench/bench_tune.py)\n\n" + text + "\n")
    (args.out / "tune.json").write_text(json.dumps({"machine": cpu_model(), "scenarios": scen, "rows": rows},
                                                   indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
