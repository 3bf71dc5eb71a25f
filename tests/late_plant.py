"""hil whose plant wakes 7 ms late every 20th step, a defect of hil's own loop (issue 26):
``python tests/late_plant.py run CONFIG ...`` or ``... plant CONFIG ...``.

The plant node's real-time loop sleeps ``LATE`` s after its wait for the deadline, just before
it reads the clock for its wake-up, on every ``EVERY``-th step: 5 % of its periods 70 % late at
Ts 0.01, counted by the plant itself as late wake-ups. ``hil run`` forks its plant child from
this process, which takes the patch with it. The real-time tests must fail against it: the
plant's late wake-ups are hil's, not the machine's, and no pause of the witness excuses them.
"""

from __future__ import annotations

import sys
import time

from hil.cli import main
from hil.nodes.plant import PlantNode

LATE = 0.007  # s
EVERY = 20  # steps

_receive_until = PlantNode._receive_until


def _late_receive_until(self: PlantNode, deadline: float) -> None:
    _receive_until(self, deadline)
    calls = self.__dict__["_late_calls"] = self.__dict__.get("_late_calls", 0) + 1
    if calls % EVERY == 0:
        time.sleep(LATE)


PlantNode._receive_until = _late_receive_until  # type: ignore[method-assign]

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
