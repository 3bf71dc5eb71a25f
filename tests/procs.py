"""Finding the plant child that a `hil run` started (for tests that signal it)."""

from __future__ import annotations

from pathlib import Path

from hil.nodes.plantproc import PLANT_NAME


def plant_children(parent: int) -> list[int]:
    """Pids of the plant children of PARENT: forked ones (named ``hil plant``, with PARENT as
    their parent) and spawned ones (``hil plant ... --parent-pid PARENT``)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
            stat = (d / "stat").read_bytes()
        except OSError:
            continue
        # stat: "PID (COMM) STATE PPID ..."; COMM may hold spaces, so split after its ')'
        comm = stat[stat.index(b"(") + 1 : stat.rindex(b")")]
        ppid = int(stat[stat.rindex(b")") + 2 :].split()[1])
        forked = comm == PLANT_NAME and ppid == parent
        spawned = b"plant" in cmd and b"--parent-pid" in cmd and str(parent).encode() in cmd
        if forked or spawned:
            found.append(int(d.name))
    return found
