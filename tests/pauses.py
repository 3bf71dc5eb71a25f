"""What this machine's pauses cost a real-time run, from what the run itself reports.

A shared 2-core machine pauses even SCHED_FIFO processes for 5-35 ms now and then (CI
has seen one 35 ms pause put 11 cycles in SAFE, and 25 states skipped in a 20 s run whose
plant woke late in bursts). A bound fixed in advance is either too tight for such a run or
too loose to catch a bug, so the real-time tests bound what a run lost in units of the
pauses it reports: each process counts its wake-ups over half a period late (``... ; N
over Ts/2`` after its wake lateness) and the controller its overruns. A quiet run reports
none and must then lose (almost) nothing; a stale-command bug (SAFE for good) or a lost
schedule (a state skipped every few cycles) stays outside however many pauses there were.
"""

from __future__ import annotations

import re

LATE = re.compile(r"wake lateness: p50 [\d.]+ +p99 [\d.]+ +max [\d.]+ ms; (\d+) over Ts/2")
OVERRUNS = re.compile(r"(\d+) overrun \(skipped\)")
# A pause ends in SAFE only when it outlasts the state or command age limit (3 Ts); the
# cycles SAFE then are those of the pause plus recover_cycles (5) to be sure again.
SAFE_PER_PAUSE = 6


def pauses(stdout: str, stderr: str = "") -> int:
    """Late wake-ups of the controller (stdout) and the plant (stderr) and the controller's
    overruns: how many times the machine held one of the run's processes back."""
    late = [int(n) for n in LATE.findall(stdout + "\n" + stderr)]
    assert late, "no wake lateness with its count of late wake-ups in:\n" + stdout + stderr
    overruns = OVERRUNS.search(stdout)
    return sum(late) + (int(overruns.group(1)) if overruns else 0)
