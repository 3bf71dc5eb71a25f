"""``hil run CONFIG --firmware sil``: the C firmware as a host program, hil's plant emulator as the rig.

The firmware node (``firmware/node`` around ``firmware/core``, the host port
``firmware/port/host``) runs as its own process, an SLCAN device on a free loopback port; it
exits by itself when the plant closes the bus, and dies with this process (``--parent-pid``:
PR_SET_PDEATHSIG on Linux).
"""

from __future__ import annotations

import os
import selectors
import subprocess
from typing import IO

from hil.errors import UserError
from hil.firmware.process import FirmwareProcess

START_TIMEOUT = 10.0  # s for the program to say where it listens
LISTENING = "slcan device listening on 127.0.0.1:"


class SilFirmware(FirmwareProcess):
    """The SIL program running (``with SilFirmware(...) as fw``): its process and its bus."""

    target = "sil"
    prog = "hil-fw-sil"

    def __init__(self, scenario: str, lockstep: bool, program: os.PathLike[str] | str, quiet: bool = False) -> None:
        argv = [str(program), "--slcan-listen", "0", "--scenario", scenario]
        argv += ["--lockstep"] if lockstep else []
        argv += ["--parent-pid", str(os.getpid())]
        super().__init__(scenario, lockstep, argv, quiet)

    def start(self) -> None:
        # A session of its own: a Ctrl-C at the terminal reaches hil, which ends the plant's run
        # first; the firmware then sees the bus close, not the signal. Its summary line is
        # echoed as it says it.
        self.proc = subprocess.Popen(
            self.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
        )
        self.read_lines(self.proc.stderr)
        self.port = self._listening(self.proc.stdout)  # type: ignore[arg-type]

    def _listening(self, out: IO[str]) -> int:
        """The port from the program's first line, within ``START_TIMEOUT``."""
        with selectors.DefaultSelector() as sel:
            sel.register(out, selectors.EVENT_READ)
            line = out.readline() if sel.select(START_TIMEOUT) else ""
        _, found, port = line.partition(LISTENING)
        if not found or not port.strip().isdigit():
            code = self.proc.poll() if self.proc is not None else None
            said = f"exit {code}" if code is not None else f"nothing within {START_TIMEOUT:g} s"
            raise UserError(
                f"--firmware sil: {self.argv[0]} did not start ({said}; its own words, if any, are above)"
            )
        out.close()  # it says nothing more there
        return int(port)
