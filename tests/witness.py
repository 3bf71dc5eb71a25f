"""A witness of the machine's pauses that is not hil: a bare wake-up loop in a process of its own.

A real-time test starts one beside the run (``with Witness(ts) as w: ...``); the loop wakes
every Ts on absolute deadlines, as the nodes do (a sleep, then a spin of min(0.5 ms, Ts/5)),
and counts its own late wake-ups. What the machine did to this loop it did to any loop:
those pauses, and only those, may excuse what a run lost. hil's own lateness is never an
excuse (a defect of hil's loop shows as lateness of hil's, not of the witness).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from dataclasses import dataclass

_LOOP = r"""
import json, signal, sys, time
ts = float(sys.argv[1])
spin = min(0.0005, ts / 5)
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
late = []
print("ready", flush=True)
t0 = time.monotonic()
k = 0
while not stop:
    k += 1
    deadline = t0 + k * ts
    rest = deadline - time.monotonic() - spin
    if rest > 0:
        time.sleep(rest)
    now = time.monotonic()
    while now < deadline:
        now = time.monotonic()
    d = now - deadline
    late.append(d)
    if d >= ts:  # a pause: start again from now, as a node's loop skips the periods it missed
        t0, k = now, 0
print(json.dumps({"wakes": len(late), "late": [x for x in late if x > ts / 2]}), flush=True)
"""


@dataclass
class Pauses:
    """What the witness saw: its wake-ups and the lateness of those over Ts/2 (s)."""

    ts: float
    wakes: int
    late: list[float]

    def over(self, seconds: float) -> int:
        """Wake-ups later than ``seconds``."""
        return sum(x > seconds for x in self.late)

    @property
    def half(self) -> int:
        """Wake-ups over half a period late: each can move one state into the next period."""
        return self.over(self.ts / 2)

    @property
    def long(self) -> int:
        """Wake-ups over 2 Ts late: after one, a node's newest state or command can be older than
        the 3 Ts watchdog (the cause of SAFE cycles and safe steps)."""
        return self.over(2 * self.ts)

    def __str__(self) -> str:
        worst = max(self.late, default=0.0)
        return (
            f"witness: {self.wakes} wake-ups at Ts {self.ts:g} s, {self.half} over Ts/2, {self.long} over 2 Ts, "
            f"max {worst * 1e3:.2f} ms"
        )


class Witness:
    """``with Witness(ts) as w: <the run>``; then ``w.pauses`` (a ``Pauses``)."""

    def __init__(self, ts: float):
        self.ts = ts
        self.pauses: Pauses | None = None
        self._proc: subprocess.Popen[str] | None = None

    def __enter__(self) -> Witness:
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _LOOP, repr(self.ts)], stdout=subprocess.PIPE, text=True
        )
        assert self._proc.stdout is not None and self._proc.stdout.readline().strip() == "ready"
        return self

    def __exit__(self, *exc: object) -> None:
        proc = self._proc
        assert proc is not None
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
        data = json.loads(out.strip().splitlines()[-1])
        self.pauses = Pauses(self.ts, data["wakes"], data["late"])
