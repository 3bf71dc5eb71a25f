"""What a test (or a module's fixtures) may leave behind, looked at before and after it: threads
still alive, by name, and child processes still running (Linux: /proc). The conftest fails a
test that leaves either, naming them, as it fails one that leaves a loop running."""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path


def threads() -> dict[int, str]:
    return {t.ident: t.name for t in threading.enumerate() if t.is_alive() and t.ident is not None}


def children() -> dict[int, str]:
    """This process's children that are running (not zombies): pid -> command."""
    me = os.getpid()
    found: dict[int, str] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        comm_end = text.rfind(")")
        fields = text[comm_end + 2 :].split()
        if len(fields) > 1 and fields[1] == str(me) and fields[0] != "Z":
            pid = int(stat.parent.name)
            try:
                cmd = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
            except OSError:
                cmd = text[text.find("(") + 1 : comm_end]
            found[pid] = cmd[:120]
    return found


@dataclass
class Snapshot:
    threads: dict[int, str]
    children: dict[int, str]

    @classmethod
    def now(cls) -> Snapshot:
        return cls(threads(), children())

    def left(self, grace: float, blamed: set[tuple[str, int]] | None = None) -> list[str]:
        """What is alive now and was not then, after up to ``grace`` s for it to end; each one
        is added to ``blamed``, and what is in it already is not said again."""
        blamed = set() if blamed is None else blamed
        deadline = time.monotonic() + grace
        while True:
            new_threads = {i: n for i, n in threads().items() if i not in self.threads and ("t", i) not in blamed}
            new_children = {
                p: c for p, c in children().items() if p not in self.children and ("p", p) not in blamed
            }
            if (not new_threads and not new_children) or time.monotonic() >= deadline:
                break
            time.sleep(0.02)
        blamed.update(("t", i) for i in new_threads)
        blamed.update(("p", p) for p in new_children)
        return [f"thread {n!r}" for n in sorted(new_threads.values())] + [
            f"child process {p} ({c})" for p, c in sorted(new_children.items())
        ]
