"""``hil replay LOG`` of a firmware run (``hil run --firmware sil|pil``): the model against the firmware.

A firmware run's log is the plant's: the frames it sent (the states the firmware received, in
the order it received them: one stream, one TCP socket) and the frames it received (everything
the firmware sent, in the order it sent them). The replay gives the first stream to hil's own
controller node (``ControllerNode`` behind its CAN port, with ``firmware_model``: the decoder,
E2E checks, supervisor, lockstep re-sends and the model, the code ``hil run`` uses) in lockstep
over an in-process bus, and compares what it sends with the second stream frame for frame:
``N/N commands byte-identical`` with the largest |delta u| over them, or the first cycle whose
command differs, with both values.

Lockstep logs only. In lockstep both nodes are functions of the order of their input alone, so
the byte streams must match; in real time the firmware's watchdog read its own clock, which no
log holds.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import can

from hil.errors import UserError
from hil.links.can.bus import BusSpec
from hil.links.can.codec import Decoder
from hil.links.open import open_link
from hil.nodes.runner import control
from hil.scenario.config import Scenario

COMMAND, STATUS = "actuator_command", "controller_status"
_channels = itertools.count()


def _show(u: float | None) -> str:
    return "not decodable" if u is None else f"{u:.10g}"


@dataclass
class FirmwareDifference:
    cycle: int | None  # the command's Cycle field (the cycle it answered)
    index: int  # which command of the run (0: the first)
    firmware: str  # its bytes, hex
    model: str
    firmware_u: float | None
    model_u: float | None

    def describe(self) -> str:
        return (
            f"first difference at cycle {self.cycle} (command {self.index}): firmware {self.firmware} "
            f"(u {_show(self.firmware_u)}), model {self.model} (u {_show(self.model_u)})"
        )


@dataclass
class FirmwareReplayResult:
    target: str  # "sil" or "pil"
    commands: int = 0  # the firmware's commands in the log
    identical: int = 0  # of them, byte-identical to the model's, before a difference
    statuses: int = 0
    statuses_identical: int = 0
    frames_in: int = 0
    max_du: float = 0.0  # the largest |u firmware - u model| over the commands compared
    difference: FirmwareDifference | None = None
    other: str | None = None  # a difference in a frame other than a command (a status), or in count

    @property
    def ok(self) -> bool:
        return self.difference is None and self.other is None and self.commands > 0

    def describe(self) -> str:
        head = (
            f"{self.identical}/{self.commands} commands byte-identical to firmware_model "
            f"(largest |delta u| {self.max_du:.6g}), statuses {self.statuses_identical}/{self.statuses}"
        )
        tail = f"; {self.frames_in} frames the firmware received replayed in lockstep, firmware {self.target}"
        if self.difference is not None:
            return f"{head}, then {self.difference.describe()}"
        if self.other is not None:
            return f"{head}; {self.other}"
        return head + tail


def firmware_replay(scenario: Scenario, frames: Sequence[Mapping[str, Any]], metadata: Mapping[str, str]) -> FirmwareReplayResult:
    """Replay a firmware run's plant log (its ``/can/frames``) through hil's controller node."""
    target = metadata.get("firmware", "?")
    if metadata.get("lockstep") != "True":
        raise UserError(
            f"a real-time firmware {target} log: the firmware's watchdog read its own clock, which the log does "
            "not hold, so its decisions cannot be replayed; replay a lockstep run (hil run --firmware "
            f"{target} --lockstep)"
        )
    sent = [f for f in frames if f["direction"] == "tx"]  # the plant's: what the firmware received
    got = [f for f in frames if f["direction"] == "rx"]  # what the firmware sent
    model = _model_frames(scenario, sent)
    result = FirmwareReplayResult(target, frames_in=len(sent))
    dec = Decoder()
    commands = 0
    for i, fw in enumerate(got):
        kind = fw["kind"]
        mine = model[i] if i < len(model) else None
        if kind == COMMAND:
            result.commands += 1
        elif kind == STATUS:
            result.statuses += 1
        if mine is None:
            result.other = result.other or f"the model sent nothing for the firmware's frame {i} ({kind} {fw['data']})"
            continue
        same = mine["id"] == fw["id"] and mine["data"] == fw["data"]
        if kind == COMMAND:
            u_fw, u_model = _u(dec, fw), _u(dec, mine)
            if u_fw is not None and u_model is not None:
                result.max_du = max(result.max_du, abs(u_fw - u_model))
            if same and result.difference is None:
                result.identical += 1
            elif result.difference is None:
                result.difference = FirmwareDifference(
                    _cycle(dec, fw), commands, fw["data"], mine["data"], u_fw, u_model
                )
            commands += 1
        elif kind == STATUS:
            if same and result.difference is None and result.other is None:
                result.statuses_identical += 1
            elif result.other is None and result.difference is None:
                result.other = f"status {result.statuses - 1} differs: firmware {fw['data']}, model {mine['data']}"
    # The model ends a run with its shutdown (the safe command, STOPPED); the firmware, told the
    # channel is closed, sends nothing more: those two are not the firmware's to match.
    extra = model[len(got) :]
    if len(extra) > 2 and result.other is None:
        result.other = f"the model sent {len(extra) - 2} frame(s) more than the firmware"
    return result


def _u(dec: Decoder, frame: Mapping[str, Any]) -> float | None:
    try:
        return float(dec.decode(frame["id"], bytes.fromhex(frame["data"])).value.u)  # type: ignore[union-attr]
    except Exception:  # a frame the codec refuses shows as its bytes only
        return None


def _cycle(dec: Decoder, frame: Mapping[str, Any]) -> int | None:
    """The Cycle field of a command: the cycle it answered."""
    try:
        return int(dec.decode(frame["id"], bytes.fromhex(frame["data"])).value.cycle)  # type: ignore[union-attr]
    except Exception:
        return None


def _model_frames(scenario: Scenario, inputs: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """What hil's controller node sends, in lockstep, for ``inputs`` (frames in that order)."""
    channel = f"hil-firmware-replay-{next(_channels)}"
    spec = BusSpec("virtual", channel, origin=f"virtual:{channel}")
    link = open_link(spec, "controller", scenario)
    feeder = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    out: list[dict[str, Any]] = []
    taken = 0
    stop = threading.Event()

    def on_frame(rec: Mapping[str, Any]) -> None:
        nonlocal taken
        if rec["direction"] == "tx":
            out.append({"id": rec["id"], "data": rec["data"], "kind": rec["kind"]})
        else:
            taken += 1

    def on_busy(busy: bool, *_: Any) -> None:
        # Waiting for a state with every recorded frame taken: nothing more will come.
        if not busy and taken >= len(inputs):
            stop.set()

    try:
        for f in inputs:
            feeder.send(can.Message(arbitration_id=f["id"], data=bytes.fromhex(f["data"]),
                                    is_extended_id=bool(f.get("extended")), dlc=f["dlc"]))  # fmt: skip
        control(scenario, link, True, None, stop, on_frame=on_frame, on_busy=on_busy)
    finally:
        link.shutdown()
        feeder.shutdown()
    return out
