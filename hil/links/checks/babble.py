"""Babbling-idiot detection: more frames on an id than its genuine sender's period allows.

Counting per time would misjudge lockstep, where the genuine sender runs as fast as the
loop (25x real time and more); counting per *genuine* frame works in both modes: a sender
period holds one new frame of that id. The monitor looks at blocks of ``window`` accepted
frames; when more than ``factor * window`` other frames arrive on the id before the block
is complete, the id is babbling (a babbling-idiot node, a masquerading one, or a flood).
Exact re-sends of the last accepted frame do not count: a lockstep sender re-sends on
purpose, slowly, and a copy changes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BabbleSettings:
    window: int = 10  # accepted frames per block
    factor: float = 2.0  # frames per sender period above which an id is babbling

    def __post_init__(self) -> None:
        if self.window < 1 or not self.factor >= 1.0:
            raise ValueError(f"babbling window {self.window} / factor {self.factor}: expected >= 1 / >= 1")


class BabbleMonitor:
    """Counts one id's frames per genuine frame; says when babbling starts and ends."""

    __slots__ = ("_accepted", "_first", "_frames", "babbling", "onsets", "rate", "settings")

    def __init__(self, settings: BabbleSettings = BabbleSettings()) -> None:
        self.settings = settings
        self.babbling = False
        self.onsets = 0
        self.rate = 0.0  # frames/s over the block that gave the last verdict
        self._frames = 0
        self._accepted = 0
        self._first = 0.0

    def frame(self, now: float, accepted: bool) -> str | None:
        """Count a frame arriving at ``now``; return "start" or "end" when the verdict changes."""
        s = self.settings
        if self._frames == 0:
            self._first = now
        self._frames += 1
        self._accepted += accepted
        if self._frames > s.factor * s.window:
            verdict = True
        elif self._accepted >= s.window:
            verdict = False
        else:
            return None
        self.rate = self._frames / max(now - self._first, 1e-9)
        self._frames = self._accepted = 0
        if verdict == self.babbling:
            return None
        self.babbling = verdict
        if verdict:
            self.onsets += 1
            return "start"
        return "end"
