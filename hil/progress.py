"""Progress on long work, for people watching a terminal (silent when piped or logged)."""

from __future__ import annotations

import sys


class ProgressBar:
    """A one-line progress bar on stderr, redrawn at most every 1 % (only on a terminal)."""

    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr  # the current one, not import time's
        self.tty = self.stream.isatty()
        self._last = -1

    def __call__(self, done: int, total: int) -> None:
        if not self.tty or total <= 0:
            return
        pct = done * 100 // total
        if pct == self._last and done != total:
            return
        self._last = pct
        width = 30
        filled = width * done // total
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}")
        if done == total:
            self.stream.write("\n")
        self.stream.flush()
