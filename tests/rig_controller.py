"""``hil control`` altered the ways an outside controller may differ, for ``hil plant``'s tests
(tests/test_plant_rig_verdicts.py, tests/test_plant_log_tools.py)::

    python tests/rig_controller.py [--no-status] [--bad-crc-at N] control CONFIG ...

``--no-status``: no ``ControllerStatus`` frame at all (a controller that sends its commands
only). ``--bad-crc-at N``: the command of cycle N goes out, then once more with its CRC byte
inverted (a frame corrupted on the way, which the plant must refuse as ``bad_crc``). The rest
of the command line is hil's.
"""

from __future__ import annotations

import dataclasses
import sys

from hil.cli import main
from hil.links.can.port import CanPort
from hil.values import ActuatorCommand, ControllerStatus


def alter(no_status: bool, bad_crc_at: int | None) -> None:
    send = CanPort.send

    def altered(self: CanPort, value: object):
        if no_status and isinstance(value, ControllerStatus):
            return None
        frame = send(self, value)
        if frame is not None and isinstance(value, ActuatorCommand) and value.cycle == bad_crc_at:
            self.resend(dataclasses.replace(frame, data=bytes([frame.data[0] ^ 0xFF]) + frame.data[1:]))
        return frame

    CanPort.send = altered  # type: ignore[method-assign]


def split(argv: list[str]) -> tuple[bool, int | None, list[str]]:
    no_status, bad_crc_at = False, None
    while argv and argv[0].startswith("--"):
        if argv[0] == "--no-status":
            no_status, argv = True, argv[1:]
        elif argv[0] == "--bad-crc-at":
            bad_crc_at, argv = int(argv[1]), argv[2:]
        else:
            raise SystemExit(f"rig_controller: unknown option {argv[0]}")
    return no_status, bad_crc_at, argv


if __name__ == "__main__":
    no_status, bad_crc_at, rest = split(sys.argv[1:])
    alter(no_status, bad_crc_at)
    sys.exit(main(rest))
