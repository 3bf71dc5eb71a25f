"""``hil run CONFIG --firmware sil``: the C firmware as a host program, hil's plant emulator as the rig.

The firmware node (``firmware/node`` around ``firmware/core``, the host port
``firmware/port/host``) runs as its own process, an SLCAN device on a free loopback port; the
plant is ``hil plant``'s run (``hil.nodes.plantrun.run_plant_rig``) over python-can's slcan
interface on ``socket://127.0.0.1:PORT``, so the run is logged, summarised, judged and ends with
the exit codes of ``hil plant``. The firmware is stopped on every way out (the end, an error,
SIGINT): it exits by itself when the plant closes the bus, is terminated after a grace period
otherwise, and dies with this process (``--parent-pid``: PR_SET_PDEATHSIG on Linux).
"""

from __future__ import annotations

import argparse
import os
import selectors
import signal
import subprocess
import sys
from types import TracebackType
from typing import IO

from hil.errors import UserError
from hil.exitcodes import ALL_SKIPPED, FAILED, OK
from hil.firmware.program import builtin_name, ensure_program
from hil.links.can.bus import BusSpec
from hil.scenario.config import Scenario

START_TIMEOUT = 10.0  # s for the program to say where it listens
STOP_GRACE = 5.0  # s for it to end by itself once the plant has closed the bus
KILL_GRACE = 2.0  # s after SIGTERM before SIGKILL
LISTENING = "slcan device listening on 127.0.0.1:"


class SilFirmware:
    """The SIL program running (``with SilFirmware(...) as fw``): its process and its bus."""

    def __init__(self, scenario: str, lockstep: bool, program: os.PathLike[str] | str) -> None:
        self.scenario = scenario
        self.lockstep = lockstep
        self.argv = [str(program), "--slcan-listen", "0", "--scenario", scenario]
        self.argv += ["--lockstep"] if lockstep else []
        self.argv += ["--parent-pid", str(os.getpid())]
        self.proc: subprocess.Popen[str] | None = None
        self.port = 0
        self.returncode: int | None = None

    def __enter__(self) -> SilFirmware:
        # A session of its own: a Ctrl-C at the terminal reaches hil, which ends the plant's run
        # first; the firmware then sees the bus close, not the signal.
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, text=True, start_new_session=True)
        try:
            self.port = self._listening(self.proc.stdout)  # type: ignore[arg-type]
        except BaseException:
            self.stop()
            raise
        mode = "lockstep" if self.lockstep else "real time"
        print(
            f"hil: firmware sil: pid {self.proc.pid}, {self.scenario} ({mode}), slcan on 127.0.0.1:{self.port}",
            file=sys.stderr,
        )
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        # After an error the plant may never have connected: nothing would end the program.
        self.stop(grace=STOP_GRACE if kind is None else 0.0)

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

    @property
    def spec(self) -> BusSpec:
        """The plant's bus: python-can's slcan on the program's socket, without python-can's 2 s
        wait after opening a serial port (``sleep_after_open``: a socket needs none)."""
        text = f"slcan:socket://127.0.0.1:{self.port}"
        return BusSpec(
            "slcan", f"socket://127.0.0.1:{self.port}", origin=text, settings={"sleep_after_open": 0}
        )

    def describe(self) -> str:
        pid = self.proc.pid if self.proc is not None else None
        return f"{self.spec} (firmware sil: {self.argv[0]}, pid {pid}, scenario {self.scenario})"

    def stop(self, grace: float = STOP_GRACE) -> int | None:
        """End the program (it ends by itself once the bus is closed; SIGTERM after ``grace`` s,
        SIGKILL after ``KILL_GRACE`` more) and reap it; its exit code."""
        proc = self.proc
        if proc is None or self.returncode is not None:
            return self.returncode
        if proc.stdout is not None and not proc.stdout.closed:
            proc.stdout.close()
        for sig, wait in ((None, grace), (signal.SIGTERM, KILL_GRACE), (signal.SIGKILL, None)):
            if sig is not None:
                proc.send_signal(sig)
            try:
                self.returncode = proc.wait(wait)
                break
            except subprocess.TimeoutExpired:
                continue
        return self.returncode

    def checked(self, code: int) -> int:
        """The run's exit code; a firmware that failed is said in one line, and makes a run that
        passed FAILED (a crash mid-run shows first as the plant's bus going down: exit 4)."""
        rc = self.returncode
        if rc in (0, None):
            return code
        how = f"was killed by {signal.Signals(-rc).name}" if rc < 0 else f"exited with code {rc}"
        pid = self.proc.pid if self.proc is not None else "?"
        print(f"hil: error: the firmware (pid {pid}) {how}", file=sys.stderr)
        return FAILED if code in (OK, ALL_SKIPPED) else code


def check_options(args: argparse.Namespace) -> None:
    """What ``--firmware`` cannot go with: one line each, before anything runs."""
    if args.firmware == "pil":
        raise UserError(
            "--firmware pil (the firmware on an emulated Cortex-M7) is not there yet; "
            "--firmware sil runs it on this host"
        )
    given = {
        "--bus": args.bus != "auto",
        "--bitrate": args.bitrate is not None,
        "--fd": args.fd,
        "--data-bitrate": args.data_bitrate is not None,
        "--no-filter": args.no_filter,
        "--log-split": args.log_split is not None,
    }
    for flag, on in given.items():
        if on:
            raise UserError(
                f"--firmware sil: {flag} does not apply (the bus is the firmware's SLCAN socket on loopback; "
                "the log is the plant's, as hil plant writes it)"
            )


def run(args: argparse.Namespace, sc: Scenario) -> int:
    """``hil run`` with ``--firmware sil``: build, start, run the rig, stop; ``hil plant``'s exit code."""
    from hil.cli.common import finish_run, live_session, logged, open_log, start_live
    from hil.nodes.plantrun import evaluate_plant, run_plant_rig, summarize_plant
    from hil.nodes.runner import steps_for

    name = builtin_name(sc)
    program = ensure_program()
    steps = steps_for(sc, args.duration)
    with SilFirmware(name, args.lockstep, program) as fw:
        server = start_live(args, plant=True)
        rec = open_log(
            args, sc, "sil", bus=fw.describe(), lockstep=str(args.lockstep), node="plant", firmware="sil"
        )
        live = live_session(args, sc, rec, server, node="plant")
        outcome = logged(
            rec,
            sc,
            lambda hooks: run_plant_rig(sc, fw.spec, args.lockstep, steps, args.realtime, args.cpu, hooks),
            live=live,
            plant=True,
        )
        fw.stop()  # the plant closed the bus: the firmware's summary line comes before the run's
    code = finish_run(
        sc, outcome, rec, args.allow_skip, fw.spec, live, judge=(evaluate_plant, summarize_plant)
    )
    return fw.checked(code)
