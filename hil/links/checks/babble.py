"""Babbling-idiot detection: more frames on an id than its genuine sender's period allows.

Counting per time would misjudge lockstep, where the genuine sender runs as fast as the
loop (25x real time and more); counting per *genuine* frame works in both modes: a sender
period holds one new frame of that id. The monitor looks at blocks of ``window`` accepted
frames; when more than ``factor * window`` other frames arrive on the id before the block
is complete, the id is babbling (a babbling-idiot node, a masquerading one, or a flood).

**Re-sends are not babbling.** A lockstep plant re-sends a state it has no answer for,
byte for byte, every ``resend_interval``, at most ``max_resends`` times, and the controller
answers each such repeat with a byte-identical copy of its last command (the first frame of
each also goes out twice). On real controllers, whose transmit queues hold frames back, the
copies come late and in bursts: after the plant has taken the original and moved on, each
is refused (``unexpected``: it does not answer the new state; or ``stale``), and a burst of
30 made a clean run end with a babbling onset. So a byte-identical copy of one of the last
``RECENT`` accepted frames is not counted, up to ``repeats`` copies of each
(``max_resends + 1``: what the re-send rules can produce); copies beyond that count like
any other frame, as do frames that copy nothing accepted. A flood of random frames, or one
frame replayed far beyond the re-send rules, is still babbling.
"""

from __future__ import annotations

from dataclasses import dataclass

RESEND_COPIES = 41
"""Copies of one accepted frame the lockstep re-send rules can produce at a receiver:
``hil.nodes.options.PlantOptions.max_resends`` (40) re-sends, plus the first frame's copy."""

RECENT = 2
"""Accepted frames per id whose copies may be re-sends (the last, and the one before it:
a late copy of the previous answer may cross the new one)."""


@dataclass(frozen=True)
class BabbleSettings:
    window: int = 10  # accepted frames per block
    factor: float = 2.0  # frames per sender period above which an id is babbling
    repeats: int = RESEND_COPIES  # byte-identical copies of an accepted frame not counted

    def __post_init__(self) -> None:
        if self.window < 1 or not self.factor >= 1.0:
            raise ValueError(f"babbling window {self.window} / factor {self.factor}: expected >= 1 / >= 1")
        if self.repeats < 0:
            raise ValueError(f"babbling repeats {self.repeats}: expected >= 0")


class BabbleMonitor:
    """Counts one id's frames per genuine frame; says when babbling starts and ends."""

    __slots__ = ("_accepted", "_copies", "_first", "_frames", "babbling", "onsets", "rate", "resends", "settings")

    def __init__(self, settings: BabbleSettings = BabbleSettings()) -> None:
        self.settings = settings
        self.babbling = False
        self.onsets = 0
        self.rate = 0.0  # frames/s over the block that gave the last verdict
        self.resends = 0  # copies of accepted frames taken as re-sends (not counted)
        self._frames = 0
        self._accepted = 0
        self._first = 0.0
        self._copies: dict[bytes, int] = {}  # the last RECENT accepted payloads: copies seen

    def _resend(self, accepted: bool, data: bytes | None) -> bool:
        """Whether this frame is a re-send of a recently accepted one (and so not counted)."""
        if data is None:
            return False
        copies = self._copies
        if accepted:
            if data not in copies:
                if len(copies) >= RECENT:
                    del copies[next(iter(copies))]  # the oldest
                copies[data] = 0
            return False
        seen = copies.get(data)
        if seen is None or seen >= self.settings.repeats:
            return False
        copies[data] = seen + 1
        self.resends += 1
        return True

    def frame(self, now: float, accepted: bool, data: bytes | None = None) -> str | None:
        """Count a frame arriving at ``now``; return "start" or "end" when the verdict changes.

        ``data`` (the payload) lets byte-identical copies of recently accepted frames pass as
        re-sends, within ``settings.repeats`` copies each; without it every frame counts.
        """
        if self._resend(accepted, data):
            return None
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
