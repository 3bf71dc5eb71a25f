"""A firmware program running beside a run: its process, the plant's bus to it, its end.

``SilFirmware`` (``hil.firmware.sil``) is the node as a host program; ``PilFirmware``
(``hil.firmware.pil``) the node on QEMU's emulated Cortex-M7. Both are SLCAN devices on a
loopback TCP socket, which the plant reaches through python-can's slcan interface; both are
stopped on every way out of a run (the end, an error, SIGINT) and die with the process that
started them.
"""

from __future__ import annotations

import abc
import os
import signal
import subprocess
import sys
import threading
from types import TracebackType
from typing import Any

from hil.exitcodes import ALL_SKIPPED, FAILED, OK
from hil.links.can.bus import BusSpec

STOP_GRACE = 5.0  # s for it to end by itself once the plant has closed the bus
KILL_GRACE = 2.0  # s after SIGTERM before SIGKILL


class FirmwareProcess(abc.ABC):
    """A firmware program running (``with ...Firmware(...) as fw``); subclasses start it."""

    target = "?"  # "sil" or "pil"

    prog = "?"  # the program's name, which starts each of its lines

    #: The firmware takes no FaultTruth (it counts each as ignored; the plant's log has the
    #: truth): the rig leaves them out. On the emulated board they were half of the bytes its
    #: UART takes, one byte an interrupt: PIL lockstep 14 s -> 7-10 s on a host at load 4.
    takes_fault_truth = False

    def __init__(self, scenario: str, lockstep: bool, argv: list[str], quiet: bool = False) -> None:
        self.scenario = scenario
        self.lockstep = lockstep
        self.argv = argv
        self.quiet = quiet  # its lines kept, not echoed (a sweep's many runs)
        self.said: list[str] = []  # its lines other than its summary
        self._reader: threading.Thread | None = None
        self.proc: subprocess.Popen[str] | None = None
        self.port = 0
        self.returncode: int | None = None
        #: The firmware's own summary line (its counters; PIL: the cost on the target), once it ended.
        self.report: str | None = None

    @abc.abstractmethod
    def start(self) -> None:
        """Start the program; ``port`` is its SLCAN socket's once this returns."""

    def __enter__(self) -> FirmwareProcess:
        try:
            self.start()
        except BaseException:
            self.stop(grace=0.0)
            raise
        mode = "lockstep" if self.lockstep else "real time"
        pid = self.proc.pid if self.proc is not None else None
        if not self.quiet:
            print(
                f"hil: firmware {self.target}: pid {pid}, {self.scenario} ({mode}), slcan on 127.0.0.1:{self.port}",
                file=sys.stderr,
            )
        return self

    def read_lines(self, stream: Any) -> None:
        """A reader thread on the program's stderr: each line echoed (unless ``quiet``), its
        summary line kept as ``report``."""

        def read() -> None:
            for line in iter(stream.readline, ""):
                line = line.rstrip("\n")
                if not self.heard(line):
                    continue
                if line.startswith(f"{self.prog}: {self.scenario} ("):
                    self.report = line
                else:
                    self.said.append(line)
                if not self.quiet:
                    print(line, file=sys.stderr)
            self.heard(None)

        self._reader = threading.Thread(target=read, daemon=True)
        self._reader.start()

    def heard(self, line: str | None) -> bool:
        """A line of the program's before it is kept (False: not one to keep); None: it ended."""
        return line is not None

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        # After an error the plant may never have connected: nothing would end the program.
        self.stop(grace=STOP_GRACE if kind is None else 0.0)

    @property
    def spec(self) -> BusSpec:
        """The plant's bus: python-can's slcan on the firmware's socket (``bus_keywords``: without
        python-can's 2 s wait after opening a serial port)."""
        return BusSpec("slcan", f"socket://127.0.0.1:{self.port}", origin=f"slcan:socket://127.0.0.1:{self.port}")

    def describe(self) -> str:
        pid = self.proc.pid if self.proc is not None else None
        return f"{self.spec} (firmware {self.target}: {self.argv[0]}, pid {pid}, scenario {self.scenario})"

    def ask_to_end(self) -> None:  # noqa: B027 - a hook: most programs need nothing (they see EOF)
        """Before the grace period: what makes the program end by itself (nothing: it sees EOF)."""

    def reaped(self) -> None:
        """After the program ended: collect what it said."""
        if self._reader is not None:
            self._reader.join(5.0)

    def stop(self, grace: float = STOP_GRACE) -> int | None:
        """End the program (by itself, ``ask_to_end``; SIGTERM after ``grace`` s, SIGKILL after
        ``KILL_GRACE`` more) and reap it; its exit code."""
        proc = self.proc
        if proc is None or self.returncode is not None:
            return self.returncode
        if grace > 0:
            self.ask_to_end()
        for sig, wait in ((None, grace), (signal.SIGTERM, KILL_GRACE), (signal.SIGKILL, None)):
            if sig is not None:
                proc.send_signal(sig)
            try:
                self.returncode = proc.wait(wait)
                break
            except subprocess.TimeoutExpired:
                continue
        self.reaped()
        return self.returncode

    def failure(self) -> str | None:
        """How the program failed, in words (None: it exited 0 or was never started)."""
        rc = self.returncode
        if rc in (0, None):
            return None
        return f"was killed by {signal.Signals(-rc).name}" if rc < 0 else f"exited with code {rc}"

    def checked(self, code: int) -> int:
        """The run's exit code; a firmware that failed is said in one line, and makes a run that
        passed FAILED (a crash mid-run shows first as the plant's bus going down: exit 4)."""
        how = self.failure()
        if how is None:
            return code
        pid = self.proc.pid if self.proc is not None else "?"
        print(f"hil: error: the firmware (pid {pid}) {how}", file=sys.stderr)
        return FAILED if code in (OK, ALL_SKIPPED) else code

    def summary_data(self) -> dict[str, Any]:
        """What the run's summary and log carry about the firmware."""
        return {"target": self.target, "program": self.argv[0], "exit": self.returncode, "report": self.report}


def die_with_us() -> None:
    """A child's ``preexec_fn``: SIGTERM when this process dies (Linux), a session of its own."""
    os.setsid()
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
