"""The controller's lifecycle, INIT -> RUN <-> SAFE -> STOPPED, as a small pure class.

It decides from what it is told each cycle (is there a fresh state, how old is the newest
one, did the computed command fail its checks) and from nothing else: no clock, no bus.
The controller node feeds it; a test or a replay can feed it the same and get the same
modes. Ages are in seconds of whichever time base the caller uses: the monotonic clock
in real time, the plant's logical time (sample index x Ts) in lockstep, where the state a
cycle answers is by construction the newest, so its age is 0 whatever the load.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.values import MODES

__all__ = ["MODES", "Supervisor", "SupervisorSettings"]


@dataclass(frozen=True)
class SupervisorSettings:
    max_state_age: float  # s: an older newest state puts RUN into SAFE
    recover_cycles: int = 5  # fresh cycles in SAFE before RUN again


class Supervisor:
    """Mode logic of one controller; every method returns the reason of a mode change, or None."""

    __slots__ = ("_fresh_count", "mode", "settings")

    def __init__(self, settings: SupervisorSettings) -> None:
        self.settings = settings
        self.mode = "INIT"
        self._fresh_count = 0

    def _enter(self, mode: str, why: str) -> str | None:
        if mode == self.mode:
            return None
        reason = f"{self.mode} -> {mode}: {why}"
        self.mode = mode
        return reason

    def cycle(self, fresh: bool, age: float | None) -> str | None:
        """Start of a cycle: ``fresh`` = a new state arrived; ``age`` of the newest (None: none yet)."""
        stale = age is None or age > self.settings.max_state_age
        if self.mode == "INIT":
            return self._enter("RUN", "first plant state") if fresh else None
        if self.mode == "RUN" and stale:
            self._fresh_count = 0
            shown = age if age is not None else float("inf")
            return self._enter("SAFE", f"watchdog: newest state is {shown:.4f} s old")
        if self.mode == "SAFE":
            self._fresh_count = self._fresh_count + 1 if (fresh and not stale) else 0
            if self._fresh_count >= self.settings.recover_cycles:
                return self._enter("RUN", f"{self._fresh_count} fresh cycles")
        return None

    def command_fault(self, why: str) -> str | None:
        """The command computed this cycle must not be sent: SAFE, and recovery starts over."""
        self._fresh_count = 0
        if self.mode == "SAFE":
            return None
        return self._enter("SAFE", why)

    def stop(self) -> str | None:
        return self._enter("STOPPED", "run ended")
