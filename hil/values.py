"""The values a loop passes between its plant and its controller, whatever the transport.

Both transports (``hil.links.can``, ``hil.links.mavlink``) encode and decode these, and both
nodes (``hil.nodes``) produce and consume them; nothing here knows a frame, a bus or a
setting, so no node depends on a transport and no transport on a node.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

KINDS: Final = ("plant_state", "actuator_command", "fault_truth", "controller_status")
"""Value kinds: the field names of ``hil.links.can.layout.FrameIds``, the keys of every
per-kind count and the ``kind`` of each decoded value."""

ALIVE_WINDOW: Final = 3
"""The largest step of a 4-bit alive counter a real-time receiver takes by default
(``[hil.e2e] max_delta``: a few frames may be lost between two accepted ones), and so the
largest gap of plant periods the controller differences over before it restarts."""

MODES: Final = ("INIT", "RUN", "SAFE", "STOPPED")
"""Controller modes (``hil.nodes.supervisor``), in the order of their raw numbers on the bus
(the built-in DBC's ``Mode`` value table and a user DBC without one)."""

@dataclass(frozen=True, slots=True)
class PlantState:
    """Sampled plant state; ``safe`` = the plant is applying its safe command."""

    x1: float
    x2: float
    safe: bool = False


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """Control input answering the PlantState with Alive ``ack_alive`` (0..15)."""

    u: float
    ack_alive: int
    cycle: int
    safe: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.ack_alive <= 15:
            raise ValueError(f"ack_alive = {self.ack_alive} is not a 4-bit alive counter (0..15)")
        if self.cycle < 0:
            raise ValueError(f"cycle = {self.cycle} must be >= 0")


@dataclass(frozen=True, slots=True)
class FaultTruth:
    """True fault value at plant sample ``step`` (for logs and evaluation only)."""

    f: float
    step: int

    def __post_init__(self) -> None:
        if self.step < 0:
            raise ValueError(f"step = {self.step} must be >= 0")


@dataclass(frozen=True, slots=True)
class ControllerStatus:
    """Controller mode (one of ``MODES``), fault estimate, surface value and overrun count."""

    mode: str
    fault_estimate: float
    s: float
    overruns: int

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode = {self.mode!r} is not one of {', '.join(MODES)}")
        if self.overruns < 0:
            raise ValueError(f"overruns = {self.overruns} must be >= 0")


FrameValue = PlantState | ActuatorCommand | FaultTruth | ControllerStatus
