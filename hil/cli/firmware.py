"""``hil run CONFIG --firmware sil|pil``: the C firmware in hil's place, hil's plant emulator as the rig.

The firmware runs as a host program (SIL, ``hil.firmware.sil``) or on QEMU's emulated
Cortex-M7 (PIL, ``hil.firmware.pil``), an SLCAN device on loopback; the plant is ``hil plant``'s
run (``hil.nodes.plantrun.run_plant_rig``) over python-can's slcan interface, so the run is
logged, summarised, judged and ends with the exit codes of ``hil plant``. The firmware's own
summary line comes before the run's; PIL adds its cost on the target to the summary and the
log. PIL runs in lockstep unless ``--no-lockstep`` (the plant is the clock master: the board
steps on each state it receives).
"""

from __future__ import annotations

import argparse
from typing import Any

from hil.errors import UserError
from hil.firmware.process import FirmwareProcess
from hil.firmware.program import PIL, TARGETS, builtin_name, ensure_program
from hil.scenario.config import Scenario


def check_options(args: argparse.Namespace) -> None:
    """What ``--firmware`` cannot go with: one line each, before anything runs."""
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
                f"--firmware {args.firmware}: {flag} does not apply (the bus is the firmware's SLCAN socket on "
                "loopback; the log is the plant's, as hil plant writes it)"
            )


def lockstep_of(args: argparse.Namespace) -> bool:
    """``--lockstep``/``--no-lockstep``; unsaid: lockstep for PIL, real time for SIL."""
    return args.firmware == "pil" if args.lockstep is None else bool(args.lockstep)


def firmware_for(target: str, name: str, lockstep: bool) -> FirmwareProcess:
    """The firmware of ``target`` for the built-in scenario ``name``, built first when stale."""
    program = ensure_program(target=TARGETS[target])
    if target == PIL.name:
        from hil.firmware.pil import PilFirmware

        return PilFirmware(name, lockstep, program)
    from hil.firmware.sil import SilFirmware

    return SilFirmware(name, lockstep, program)


def with_firmware(summarize: Any, fw: FirmwareProcess) -> Any:
    """``summarize`` with the firmware in the summary: PIL's cost lines, and ``data["firmware"]``."""

    def summary(sc: Scenario, outcome: Any, results: Any) -> tuple[str, bool, dict[str, Any]]:
        text, passed, data = summarize(sc, outcome, results)
        data["firmware"] = fw.summary_data()
        if fw.target == PIL.name:
            from hil.firmware.pil import cost_lines

            text = "\n".join([text, *cost_lines(data["firmware"])])
        return text, passed, data

    return summary


def run(args: argparse.Namespace, sc: Scenario) -> int:
    """``hil run`` with ``--firmware``: build, start, run the rig, stop; ``hil plant``'s exit code."""
    from hil.cli.common import finish_run, live_session, logged, open_log, start_live
    from hil.nodes.plantrun import evaluate_plant, run_plant_rig, summarize_plant
    from hil.nodes.runner import steps_for

    target = args.firmware
    lockstep = lockstep_of(args)
    args.lockstep = lockstep  # the log's and the live view's run kind
    name = builtin_name(sc, TARGETS[target])
    steps = steps_for(sc, args.duration)
    with firmware_for(target, name, lockstep) as fw:
        server = start_live(args, plant=True)
        rec = open_log(
            args, sc, target, bus=fw.describe(), lockstep=str(lockstep), node="plant", firmware=target
        )
        live = live_session(args, sc, rec, server, node="plant")
        outcome = logged(
            rec,
            sc,
            lambda hooks: run_plant_rig(sc, fw.spec, lockstep, steps, args.realtime, args.cpu, hooks),
            live=live,
            plant=True,
        )
        fw.stop()  # the plant closed the bus: the firmware's summary line comes before the run's
    code = finish_run(
        sc, outcome, rec, args.allow_skip, fw.spec, live, judge=(evaluate_plant, with_firmware(summarize_plant, fw))
    )
    return fw.checked(code)
