"""report.md of a tuning study: kept here for existing imports; the code is `sim.tune.report`."""
from __future__ import annotations

from .tune.report import (importances, plot_history, plot_importances, plot_pareto, plot_paths, verdict,
                          write_report)

__all__ = ["importances", "plot_history", "plot_importances", "plot_pareto", "plot_paths", "verdict", "write_report"]
