"""``hil plant`` whose loop stalls 3 Ts after every 200th state: ``python tests/stalled_plant.py
plant CONFIG ...`` (tests/test_plant_rig.py: the real-time case of the late wake)."""

from __future__ import annotations

import sys
import time

from hil.cli import main
from hil.nodes.plant import PlantNode
from tests.test_plant_rig import stalled_publish

_init = PlantNode.__init__


def _stalling_init(self: PlantNode, *args: object, **kwargs: object) -> None:
    _init(self, *args, **kwargs)  # type: ignore[arg-type]
    stalled_publish(self, time.sleep)


PlantNode.__init__ = _stalling_init  # type: ignore[method-assign]

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
