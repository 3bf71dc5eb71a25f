"""The firmware in the loop, as ``hil run --firmware``, ``hil test --firmware``, ``hil.run(...,
firmware=...)`` and the pytest plugin's ``--hil-firmware`` all run it: which program, which
mode, and the firmware in the run's summary."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from hil.firmware.process import FirmwareProcess
from hil.firmware.program import PIL, TARGETS, ensure_program
from hil.scenario.config import Scenario

Summarize = Callable[[Scenario, Any, Any], tuple[str, bool, dict[str, Any]]]


def check_target(target: str) -> None:
    if target not in TARGETS:
        from hil.errors import UserError

        raise UserError(f"firmware {target!r}: one of {', '.join(TARGETS)}")


def lockstep_for(target: str, lockstep: bool | None) -> bool:
    """The mode of a firmware run: as said; unsaid, lockstep for PIL (the plant is the clock
    master of an emulated board), real time for SIL."""
    return target == PIL.name if lockstep is None else bool(lockstep)


def firmware_for(target: str, name: str, lockstep: bool, quiet: bool = False) -> FirmwareProcess:
    """The firmware of ``target`` for the built-in scenario ``name``, built first when stale;
    ``quiet``: its lines kept, not echoed."""
    check_target(target)
    program = ensure_program(target=TARGETS[target])
    if target == PIL.name:
        from hil.firmware.pil import PilFirmware

        return PilFirmware(name, lockstep, program, quiet=quiet)
    from hil.firmware.sil import SilFirmware

    return SilFirmware(name, lockstep, program, quiet=quiet)


def with_firmware(summarize: Summarize, fw: FirmwareProcess) -> Summarize:
    """``summarize`` with the firmware in the summary: PIL's cost lines, and ``data["firmware"]``."""

    def summary(sc: Scenario, outcome: Any, results: Any) -> tuple[str, bool, dict[str, Any]]:
        text, passed, data = summarize(sc, outcome, results)
        data["firmware"] = fw.summary_data()
        if fw.target == PIL.name:
            from hil.firmware.pil import cost_lines

            text = "\n".join([text, *cost_lines(data["firmware"])])
        return text, passed, data

    return summary
