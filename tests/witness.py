"""A witness of the machine's pauses that is not hil: a bare wake-up loop in a process of its own.

A real-time test starts one beside the run (``with Witness(ts) as w: ...``, ``realtime=True``
beside a ``--realtime`` run: the witness then asks for SCHED_FIFO as the run's processes do);
the loop wakes every Ts on absolute deadlines, as the nodes do (a sleep, then a spin of
min(0.5 ms, Ts/5)), and counts its own late wake-ups. What the machine did to this loop it did
to any loop: those pauses, and only those, may excuse what a run lost. hil's own lateness is
never an excuse (a defect of hil's loop shows as lateness of hil's, not of the witness); it is
itself bounded by the witness's (``Pauses.own_excess``), and what a run lost is bounded in the
witness's units (``half``, ``periods``, ``missed``, ``long``), never by hil's own figures.

This module and its loop use nothing of hil. ``own_lateness`` only reads what hil printed.
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
from dataclasses import dataclass
from typing import Any

#: One above the priority hil's loops ask for (hil.nodes.clock.enable_realtime): no busy loop
#: of hil's can hold the witness back and so excuse itself.
PRIORITY = 51

_LOOP = r"""
import json, os, signal, sys, time
ts = float(sys.argv[1])
policy = "SCHED_OTHER"
if sys.argv[2] == "1":
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(sys.argv[3])))
        policy = "SCHED_FIFO"
    except (OSError, AttributeError):
        pass  # not permitted: the run's processes were refused it too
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
print(json.dumps({"wakes": len(late), "late": [x for x in late if x > ts / 2], "worst": max(late, default=0.0),
                  "policy": policy}), flush=True)
"""

#: What hil's own loops may add to the witness's pauses: late wake-ups (and skipped cycles)
#: the witness did not see, as when the machine held back one core's process and not the other.
#: The issue's defect (a plant waking 7 ms late every 20th step) adds 100 in a 20 s run.
OWN_SLACK = 3


@dataclass
class Pauses:
    """What the witness saw: its wake-ups and the lateness of those over Ts/2 (s)."""

    ts: float
    wakes: int
    late: list[float]
    worst: float = 0.0  # s, the latest of all its wake-ups
    policy: str = "SCHED_OTHER"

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

    @property
    def periods(self) -> int:
        """The wake-ups over Ts/2 late a loop that runs every period it missed (the plant's)
        would count in the same pauses: ceil(x / Ts - 1/2) for a pause of x s (a pause of 36 ms
        at Ts 0.01: the steps due 36, 26, 16 and 6 ms before it ended)."""
        return sum(math.ceil(x / self.ts - 0.5) for x in self.late)

    @property
    def missed(self) -> int:
        """The periods a loop that skips the periods it missed (the controller's overruns) would
        skip in the same pauses: floor(x / Ts) for a pause of x s."""
        return self.skipped(self.ts)

    @property
    def held(self) -> float:
        """s the machine held the witness back in its pauses (its wake-ups over Ts/2, summed)."""
        return sum(self.late)

    def stats_excess(self, st: Any) -> dict[str, str]:
        """``own_excess`` and ``loss_excess`` of an in-process run's controller statistics
        (``hil.nodes.controller.ControllerStats``: read, not imported)."""
        own = OwnLateness(controller=st.lateness.count_over(self.ts / 2), overruns=st.overruns)
        return self.own_excess(own) | self.loss_excess(st.skipped_states, st.safe_cycles, st.cycles - st.stepped)

    def timing_excess(self, timing: dict[str, Any]) -> dict[str, str]:
        """``loss_excess`` of a controller's log summary (``summary["timing"]``), and its
        overruns within ``missed`` (its late wake-ups are not in it: ``own_excess`` of what the
        run printed, or of its cycle records)."""
        unfed = timing["cycles"] - timing["stepped"]
        lost = self.loss_excess(timing["skipped_states"], timing["safe_cycles"], unfed)
        return self.own_excess(OwnLateness(overruns=timing["overruns"])) | lost

    def plant_excess(self, plant: dict[str, Any]) -> dict[str, str]:
        """A real-time plant's own lateness and safe steps beyond these pauses, from its log
        summary (``summary["plant"]``): its steps decided over Ts/2 late within ``periods`` (plus
        ``OWN_SLACK``), its safe steps once started within 6 per ``long`` (the 3 Ts command age
        limit passed, then the controller's recovery)."""
        safe = plant["safe_after_start"]
        lost = {"safe steps": f"{safe} > {6 * self.long}"} if safe > 6 * self.long else {}
        return self.own_excess(OwnLateness(plant=plant["late_steps"])) | lost

    def delay_excess(self, what: str, delay: float, allowed: float) -> dict[str, str]:
        """A delay of hil's (s) beyond ``allowed`` plus what the machine held the witness back
        (``held``), by name (``{what: "1.20 > 1.00 + 0.03 s"}``); a test asserts it empty. For
        a time a loop of hil's promises on the wall clock (a log chunk ended every 0.5 s)."""
        if delay <= allowed + self.held:
            return {}
        return {what: f"{delay:.2f} > {allowed:.2f} + {self.held:.2f} s"}

    def skipped(self, period: float) -> int:
        """What a schedule of ``period`` that skips what it missed would skip in the same pauses
        (a health record every 0.25 s: none in a pause shorter than that)."""
        return sum(math.floor(x / period) for x in self.late)

    def own_excess(self, own: OwnLateness) -> dict[str, str]:
        """Where hil's own lateness exceeds the witness's plus ``OWN_SLACK``: the controller's
        wake-ups over Ts/2 beyond ``half``, the plant's beyond ``periods``, the overruns beyond
        ``missed`` (``{"plant": "100 > 2 + 3"}``). A loop of hil's that wakes late by itself is
        named here, whatever else the run lost; a test asserts it empty."""
        bounds = {"controller": self.half, "plant": self.periods, "overruns": self.missed}
        got = {name: getattr(own, name) for name in bounds}
        return {
            name: f"{got[name]} > {bound} + {OWN_SLACK}"
            for name, bound in bounds.items()
            if got[name] is not None and got[name] > bound + OWN_SLACK
        }

    def loss_excess(self, skipped: int, safe: int, unfed: int) -> dict[str, str]:
        """What a controller's real-time run lost beyond what these pauses excuse, by name
        (``{"states skipped": "99 > 2"}``); a test asserts it empty.

        A plant step woken over half a period late lands two states in one period (one
        skipped), as does a controller cycle that late: a pause of x s costs the plant's loop,
        which runs every period it missed, ``periods`` such steps and the controller one
        (``half``); 2 more for the phase tracker's catching up with a drifting plant clock. One
        held back over 2 Ts can leave the newest state older than the 3 Ts age limit: its
        cycles and recover_cycles (5) in SAFE, 6 per ``long``. A cycle without a fresh state
        (``unfed``) is one whose state came early (counted as skipped), one in SAFE, the first,
        or a rare lost datagram (5). A stale-command bug (SAFE for good) or a schedule lost
        for good (hundreds skipped) stays outside however many pauses the machine had."""
        bounds = (
            ("states skipped", skipped, self.periods + self.half + 2),
            ("cycles in SAFE", safe, 6 * self.long),
            ("cycles without a fresh state", unfed, skipped + safe + 5),
        )
        return {what: f"{n} > {bound}" for what, n, bound in bounds if n > bound}

    def __str__(self) -> str:
        return (
            f"witness ({self.policy}): {self.wakes} wake-ups at Ts {self.ts:g} s, {self.half} over Ts/2 "
            f"({self.periods} periods, {self.missed} missed), {self.long} over 2 Ts, max {self.worst * 1e3:.2f} ms"
        )


class Witness:
    """``with Witness(ts) as w: <the run>``; then ``w.pauses`` (a ``Pauses``)."""

    def __init__(self, ts: float, realtime: bool = False):
        self.ts = ts
        self.realtime = realtime
        self.pauses: Pauses | None = None
        self._proc: subprocess.Popen[str] | None = None

    def __enter__(self) -> Witness:
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _LOOP, repr(self.ts), "1" if self.realtime else "0", str(PRIORITY)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self._proc.stdout is not None and self._proc.stdout.readline().strip() == "ready"
        return self

    def __exit__(self, *exc: object) -> None:
        proc = self._proc
        assert proc is not None
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
        data = json.loads(out.strip().splitlines()[-1])
        self.pauses = Pauses(self.ts, data["wakes"], data["late"], data["worst"], data["policy"])


# --------------------------------------------------------------------------------------
# what hil says of its own loops: figures to bound by the witness, never an excuse


@dataclass
class OwnLateness:
    """hil's own count of its late wake-ups (over Ts/2) and of its overruns; None: not reported."""

    controller: int | None = None
    plant: int | None = None
    overruns: int | None = None


_LATE = r"wake lateness: p50 [\d.]+ +p99 [\d.]+ +max [\d.]+ ms; (\d+) over Ts/2"
CONTROLLER_LATE = re.compile(r"^" + _LATE, re.M)
PLANT_LATE = re.compile(r"^plant: " + _LATE, re.M)
OVERRUNS = re.compile(r"(\d+) overrun \(skipped\)")


def own_lateness(stdout: str, stderr: str = "", plant: str = "") -> OwnLateness:
    """The figures of a ``hil run`` (controller on stdout, its plant child's ``plant: wake
    lateness`` on stderr) or of a ``hil control``, and of a ``hil plant`` run on its own
    (``plant``: its summary, whose wake lateness has no prefix): each that was printed."""
    text = stdout + "\n" + stderr
    late = CONTROLLER_LATE.search(text)
    plant_late = PLANT_LATE.search(text) or CONTROLLER_LATE.search(plant)
    overruns = OVERRUNS.search(text)
    own = OwnLateness(*(m and int(m.group(1)) for m in (late, plant_late, overruns)))
    assert own != OwnLateness(), "no wake lateness in:\n" + text + plant
    return own
