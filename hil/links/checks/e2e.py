"""The receive side of the alive counter, in the manner of AUTOSAR E2E profiles 1 and 2.

Each frame kind carries a 4-bit alive counter that its sender increments on every new
frame. For a frame that passed its CRC, the delta to the reference (the counter of the
last accepted frame) decides, with AUTOSAR's status names:

* ``OK``: delta 1; ``OKSOMELOST``: 1 < delta <= ``max_delta``, delta - 1 frames lost;
* ``REPEATED``: delta 0 with the very same bytes: a re-send of the last accepted frame;
* ``WRONGSEQUENCE``: anything else: delta beyond ``max_delta`` (reordered, replayed, or
  another sender), or delta 0 with other bytes (not what the sender sent).

Only accepted frames move the reference: a refused frame never shifts the window, so a
foreign or replayed frame cannot make the genuine stream look out of sequence.

**(Re-)synchronisation.** Frames out of sequence with the reference build a *candidate*
sequence: each frame that follows the candidate's latest (delta 1..``max_delta``) or
repeats it byte for byte confirms it; any other restarts it. The candidate is adopted,
and the confirming frame accepted, once ``sync_frames`` frames belong to it and the
reference has been silent for ``silence`` s (its sender would have sent by then); an
accepted reference frame discards the candidate. At start there is no reference, so the
first sequence needs only its confirmations, ``initial_sync`` of them (``SYNC`` is the
status of the frames that build it). A genuine sender that restarted (new counter) is thus followed again after a
few frames, while foreign frames interleaved with a live genuine stream never are.

A byte-identical repeat of the reference also refreshes its time: its sender is alive (a
lockstep sender re-sends while it waits), so a flood cannot use those waits to get a
sequence adopted. With ``by_repeat`` only a byte-identical copy of the candidate's latest
frame confirms it: a lockstep sender sends its first frame twice and re-sends while it
waits, so a genuine sequence always repeats, while random frames (a flood) never do.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from hil.values import ALIVE_WINDOW

OK: Final = "OK"
OKSOMELOST: Final = "OKSOMELOST"
REPEATED: Final = "REPEATED"
WRONGSEQUENCE: Final = "WRONGSEQUENCE"
SYNC: Final = "SYNC"
ADOPTED: Final = "ADOPTED"  # a confirmed candidate sequence became the reference

ACCEPTING: Final = frozenset((OK, OKSOMELOST, ADOPTED))
"""Statuses whose frame may be used (after the value checks)."""

COUNTER_MODULO: Final = 16


LOCKSTEP_SILENCE_PERIODS = 20
"""Re-send intervals (1 s at the default 0.05 s) a lockstep reference must be silent before
another sequence of a control frame is adopted (see ``E2ESettings.sequence``)."""


@dataclass(frozen=True)
class SequenceSettings:
    """How one receiver judges one frame kind's alive counter."""

    max_delta: int = 1  # largest accepted counter step (1: no frame may be lost)
    sync_frames: int = 2  # frames of a new sequence before it is used
    silence: float = 0.0  # s the reference must be silent before another sequence is adopted
    initial_sync: int | None = None  # frames of the very first sequence (default sync_frames)
    by_repeat: bool = False  # only a byte-identical copy confirms a candidate (lockstep)

    def __post_init__(self) -> None:
        if not 1 <= self.max_delta < COUNTER_MODULO - 1:
            raise ValueError(f"max_delta = {self.max_delta}: expected 1..{COUNTER_MODULO - 2}")
        if self.sync_frames < 1:
            raise ValueError(f"sync_frames = {self.sync_frames}: expected >= 1")
        if self.silence < 0:
            raise ValueError(f"silence = {self.silence}: expected >= 0")
        if self.initial_sync is not None and self.initial_sync < 1:
            raise ValueError(f"initial_sync = {self.initial_sync}: expected >= 1")


@dataclass(frozen=True, slots=True)
class Verdict:
    status: str
    lost: int = 0  # frames skipped by an OKSOMELOST (or ADOPTED: unknown, 0)


class SequenceCheck:
    """Alive-counter state of one frame kind at one receiver.

    ``check`` classifies a frame (and advances a candidate sequence); ``accept`` is called
    once the frame also passed the value checks, and makes it the reference.
    """

    __slots__ = ("_cand_alive", "_cand_data", "_cand_len", "_ref_alive", "_ref_data", "_ref_time", "settings")

    def __init__(self, settings: SequenceSettings = SequenceSettings()) -> None:
        self.settings = settings
        self._ref_alive: int | None = None
        self._ref_data = b""
        self._ref_time = 0.0
        self._cand_alive: int | None = None
        self._cand_data = b""
        self._cand_len = 0

    @property
    def synchronised(self) -> bool:
        return self._ref_alive is not None

    def reset(self) -> None:
        """Forget the reference and any candidate (e.g. the sender is known to restart)."""
        self._ref_alive = None
        self._cand_alive = None
        self._cand_len = 0

    def check(self, alive: int, data: bytes, now: float | None = None) -> Verdict:
        """Classify a frame with counter ``alive`` and payload ``data`` arriving at ``now``."""
        s = self.settings
        ref = self._ref_alive
        if ref is not None:
            delta = (alive - ref) % COUNTER_MODULO
            if delta == 0 and data == self._ref_data:
                if now is not None:
                    self._ref_time = now  # the reference's sender is alive
                return Verdict(REPEATED)
            if 1 <= delta <= s.max_delta:
                return Verdict(OK if delta == 1 else OKSOMELOST, delta - 1)
        # Out of sequence with the reference (or none yet): build or restart a candidate.
        cand = self._cand_alive
        repeat = alive == cand and data == self._cand_data
        confirms = cand is not None and (
            repeat or (not s.by_repeat and 1 <= (alive - cand) % COUNTER_MODULO <= s.max_delta)
        )
        self._cand_len = self._cand_len + 1 if confirms else 1
        self._cand_alive, self._cand_data = alive, data
        if ref is None:
            needed = s.sync_frames if s.initial_sync is None else s.initial_sync
            silent = True
        else:
            needed = s.sync_frames
            silent = now is None or now - self._ref_time >= s.silence
        if self._cand_len >= needed and silent:
            return Verdict(ADOPTED)
        return Verdict(WRONGSEQUENCE if ref is not None else SYNC)

    def accept(self, alive: int, data: bytes, now: float | None = None) -> None:
        """Make this (checked, plausible) frame the reference; drop any candidate."""
        self._ref_alive, self._ref_data = alive, data
        if now is not None:
            self._ref_time = now
        self._cand_alive, self._cand_len = None, 0


CONTROL_KINDS: Final = ("plant_state", "actuator_command")
"""Frame kinds that carry control data; the others (fault truth, status) only inform."""


@dataclass(frozen=True)
class E2ESettings:
    """The ``[hil.e2e]`` table: the counter window per mode and the re-synchronisation length."""

    max_delta: int = ALIVE_WINDOW  # real time: a few frames may be lost between two accepted ones
    max_delta_lockstep: int = 1  # lockstep: the plant waits for each answer; nothing is skipped
    sync_frames: int = 2

    def __post_init__(self) -> None:
        for delta in (self.max_delta, self.max_delta_lockstep):
            SequenceSettings(max_delta=delta, sync_frames=self.sync_frames)  # same checks

    def sequence(self, kinds: tuple[str, ...], lockstep: bool, period: float) -> dict[str, SequenceSettings]:
        """Per-kind rules for a receiver whose senders send every ``period`` s.

        Control frames use the mode's window, need ``sync_frames`` frames of a new sequence,
        and adopt one only once the old has been silent for as long as the window spans; in
        lockstep for ``LOCKSTEP_SILENCE_PERIODS`` re-send intervals: there a silent sender is
        normal (it waits for the other node, for as long as a slow machine makes it), and a
        flood of random frames on the id must not get two forged frames adopted in the waits
        (measured in the emulated guest: a 200 frames/s cangen flood did, in about one run of
        five, at a silence of one interval). Lockstep control frames also confirm a sequence
        only by a byte-identical copy (``by_repeat``): a flood running before the run starts
        must not give the receiver a forged first sequence, which two random frames with
        consecutive counters and valid CRCs would.
        Informative frames (never used for control) accept the real-time window in both
        modes, as lockstep does not re-send them, and their very first frame is used at
        once, so that a log has the fault truth of the first cycle.
        """
        out = {}
        for kind in kinds:
            control = kind in CONTROL_KINDS
            delta = self.max_delta_lockstep if control and lockstep else self.max_delta
            silence = (LOCKSTEP_SILENCE_PERIODS if control and lockstep else delta) * period
            out[kind] = SequenceSettings(
                delta,
                self.sync_frames,
                silence=silence,
                initial_sync=None if control else 1,
                by_repeat=control and lockstep,
            )
        return out
