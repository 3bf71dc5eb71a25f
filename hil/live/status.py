"""The status line of a real-time run on a terminal: once a second, on stderr, only on a TTY."""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any, TextIO


def status_text(h: Mapping[str, Any], total: int | None = None, clients: str = "") -> str:
    """One line from a ``/hil/health`` record."""
    cycles = f"{h.get('cycles', 0)}" + (f"/{total}" if total else "")
    p99 = h.get("lateness_p99")
    late = f"{p99 * 1e3:.2f} ms" if p99 is not None else "-"
    parts = [
        f"cycles {cycles}",
        str(h.get("mode", "-")),
        f"lateness p99 {late}",
        f"overruns {h.get('overruns', 0)}",
        f"SAFE {h.get('safe_cycles', 0)}",
        f"rejects {h.get('frames_rejected', 0)}",
    ]
    if clients:
        parts.append(clients)
    return "  ".join(parts)


class StatusLine:
    """Redraws one line in place (``\\r``, cleared to the end); ``close`` ends it with a newline."""

    def __init__(self, stream: TextIO | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty()
        self._drawn = False

    def show(self, text: str) -> None:
        if not self.enabled:
            return
        try:
            self.stream.write("\r" + text + "\x1b[K")
            self.stream.flush()
            self._drawn = True
        except (OSError, ValueError):
            self.enabled = False

    def close(self) -> None:
        if self._drawn:
            try:
                self.stream.write("\n")
                self.stream.flush()
            except (OSError, ValueError):
                pass
            self._drawn = False
