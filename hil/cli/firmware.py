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

from hil.errors import UserError
from hil.firmware.program import TARGETS, builtin_name
from hil.firmware.rig import firmware_for, lockstep_for, with_firmware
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


def run(args: argparse.Namespace, sc: Scenario) -> int:
    """``hil run`` with ``--firmware``: build, start, run the rig, stop; ``hil plant``'s exit code."""
    from hil.cli.common import finish_run, live_session, logged, open_log, start_live
    from hil.nodes.plantrun import evaluate_plant, run_plant_rig, summarize_plant
    from hil.nodes.runner import steps_for

    target = args.firmware
    lockstep = lockstep_for(target, args.lockstep)
    args.lockstep = lockstep  # the log's and the live view's run kind
    name = builtin_name(sc, TARGETS[target])
    steps = steps_for(sc, args.duration)
    with firmware_for(target, name, lockstep) as fw:
        server = start_live(args, plant=True)
        rec = open_log(
            args, sc, target, offload=lockstep and server is None,  # a live view reads the log's bytes here
            bus=fw.describe(), lockstep=str(lockstep), node="plant", firmware=target,
        )  # fmt: skip
        live = live_session(args, sc, rec, server, node="plant")
        outcome = logged(
            rec,
            sc,
            lambda hooks: run_plant_rig(
                sc, fw.spec, lockstep, steps, args.realtime, args.cpu, hooks, fault_truth=fw.takes_fault_truth
            ),
            live=live,
            plant=True,
        )
        fw.stop()  # the plant closed the bus: the firmware's summary line comes before the run's
    code = finish_run(
        sc, outcome, rec, args.allow_skip, fw.spec, live, judge=(evaluate_plant, with_firmware(summarize_plant, fw))
    )
    return fw.checked(code)
