"""Finding the plant child that a `hil run` started (for tests that signal it)."""

from __future__ import annotations

from pathlib import Path


def plant_children(parent: int) -> list[int]:
    """Pids of `hil plant ... --parent-pid PARENT` processes."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"plant" in cmd and b"--parent-pid" in cmd and str(parent).encode() in cmd:
            found.append(int(d.name))
    return found
