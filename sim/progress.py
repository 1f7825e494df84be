"""A plain-text progress bar on stderr (no dependency)."""
from __future__ import annotations

import sys
from typing import TextIO


class ProgressBar:
    """Redraws one line ``label [#####.....]  50% extra`` on a stream, at most every `every` calls."""

    def __init__(self, total: int, label: str = "", width: int = 30, stream: TextIO | None = None,
                 enabled: bool = True, every: int = 5) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.width = width
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.every = max(int(every), 1)
        self.calls = 0
        # on a terminal the line is redrawn; into a file or a pipe only the final state is written
        isatty = getattr(self.stream, "isatty", None)
        self.redraw = bool(isatty and isatty())

    def update(self, done: int, extra: str = "", force: bool = False) -> None:
        """Show `done` of `total` with an optional note."""
        if not self.enabled:
            return
        self.calls += 1
        if not force and (self.calls % self.every or not self.redraw):
            return
        frac = min(max(done / self.total, 0.0), 1.0)
        fill = int(round(frac * self.width))
        bar = "#" * fill + "." * (self.width - fill)
        self.stream.write(f"{chr(13) if self.redraw else ''}{self.label} [{bar}] {100 * frac:3.0f}% {extra:<40}")
        self.stream.flush()

    def close(self, extra: str = "") -> None:
        """Draw the final state and end the line."""
        if not self.enabled:
            return
        self.update(self.total, extra, force=True)
        self.stream.write("\n")
        self.stream.flush()
