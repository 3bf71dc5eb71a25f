"""How each node runs: the options of the controller node and of the plant emulator.

Pure dataclasses, apart from the nodes so that a scenario's ``[hil]`` table
(``hil.scenario.config.HilSettings``) can take its defaults from them without importing a
node: the defaults of a node's behaviour are written here, next to what they mean, and
nowhere else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.values import ALIVE_WINDOW


@dataclass(frozen=True)
class ControllerOptions:
    """How the controller node runs. The defaults of the fields named as in ``[hil]`` are
    written here once: ``HilSettings`` takes them from here, and ``hil.nodes.runner`` fills
    them from the scenario by name."""

    ts: float
    cycles: int | None = None  # None: run until stopped
    lockstep: bool = False
    max_state_age: float | None = None  # None: 3 Ts
    recover_cycles: int = 5
    start_timeout: float = 10.0  # s to wait for the first state
    peer_timeout: float = 5.0  # s without a state before a lockstep run gives up
    bus_down_timeout: float = 5.0  # s with nothing through the bus before the run ends
    phase: float = 0.5  # real time: cycles run this fraction of Ts after the plant's states
    safe_command: float = 0.0
    command_limits: tuple[float, float] = (-math.inf, math.inf)  # a computed u outside is a fault
    # Largest gap (alive-counter delta) the firmware differences over; beyond it, restart.
    max_periods: int = ALIVE_WINDOW

    @property
    def state_age_limit(self) -> float:
        return self.max_state_age if self.max_state_age is not None else 3.0 * self.ts


PLANT_STARTS = ("wait", "immediate")
"""``[hil] plant_start``: how a real-time plant begins (``hil.nodes.plant``)."""


@dataclass(frozen=True)
class PlantOptions:
    """How the emulator runs; the defaults of the fields named as in ``[hil]`` are written here
    once (``HilSettings`` takes them from here)."""

    ts: float
    steps: int
    lockstep: bool = False
    command_timeout: float | None = None  # None: 3 Ts
    safe_command: float = ControllerOptions.safe_command  # the same [hil] keys, one default
    resend_interval: float = 0.05
    max_resends: int = 40
    start_timeout: float = ControllerOptions.start_timeout
    parent_pid: int | None = None  # stop when this process is gone
    # Real time: this plant's clock runs fast (+) or slow (-) by this much.
    plant_clock_ppm: float = 0.0
    bus_down_timeout: float | None = ControllerOptions.bus_down_timeout  # s with nothing through the bus: end
    # Real time: "wait" holds x0 (published every Ts, the clock at 0) until a controller
    # answers, within start_timeout; "immediate" integrates from the first period.
    plant_start: str = "wait"
    # A FaultTruth frame before each state, for a controller that logs the truth (hil's own);
    # False where the controller takes none (the firmware rigs, ``hil.firmware.process``).
    fault_truth: bool = True

    def __post_init__(self) -> None:
        if self.plant_start not in PLANT_STARTS:
            raise ValueError(f"plant_start = {self.plant_start!r}: expected one of {', '.join(PLANT_STARTS)}")

    @property
    def period(self) -> float:
        """The wall-clock period of this plant's samples (Ts on its own, possibly wrong, clock)."""
        return self.ts * (1.0 + self.plant_clock_ppm * 1e-6)

    @property
    def command_age_limit(self) -> float:
        return self.command_timeout if self.command_timeout is not None else 3.0 * self.ts
