"""A long run with a log keeps nothing per cycle, per frame or per split file (issue 16).

The controller node runs its loop with the garbage collector off (``hil.nodes.controller``),
so whatever the recorder drops inside a reference cycle stays for good: a split log once
kept three ~300 kB histograms per file that way (~0.95 MB a minute with ``--log-split 1m``),
and an unsplit log's MCAP writer ~550 B of index objects per chunk. Here the real node (fake
clock, scripted plant) feeds the real recorder, frames too, and ``tracemalloc`` counts what
all threads still hold between two points late in the run. The bound is a fraction of what
100 B kept per cycle would add, and the last test checks that such a leak does fail it.
"""

from __future__ import annotations

import math
import time
import tracemalloc
from pathlib import Path

import pytest

from hil.links.base import Received
from hil.links.can.codec import Encoder
from hil.log.recorder import TOPIC_SUMMARY, Recorder
from hil.log.runlog import recorder_hooks
from hil.nodes.controller import ControllerNode
from hil.nodes.options import ControllerOptions
from hil.scenario.config import load_scenario
from tests.conftest import CONFIGS
from tests.fakes import FakeClock, ScriptedPlantPort

SEC52 = CONFIGS / "paper_sec5_2.toml"
TS = 0.01
# Memory measured after these cycles: warm-up done, 1800 cycles apart, each the middle of a file
# when split every 300 (the same point of a file's life, far from a rollover, which the writer
# thread does in its own time: marks at different points, or at a file's end, let a file's
# buffers, finished or not, hide 100 B a cycle).
MARKS = (1649, 3449)
BYTES_PER_CYCLE = 20  # the bound: a fifth of the 100 B a cycle the test must catch
# A small chunk makes the unsplit file's per-chunk index show: a chunk every ~16 cycles.
CHUNK_SIZE = 16 * 1024


class LoggingPlantPort(ScriptedPlantPort):
    """The scripted plant, logging every frame as a CAN port does (rx and tx), keeping none."""

    encoder = Encoder()

    def __init__(self, clock: FakeClock, on_frame):
        super().__init__(clock, TS, lambda k: (0.5 * math.exp(-k / 500), 0.0))
        self.on_frame = on_frame

    def _frame(self, msg, direction: str, kind: str) -> None:
        now = self.clock.t
        self.on_frame({
            "timestamp": 1.7e9 + now, "id": msg.arbitration_id, "dlc": len(msg.data), "data": msg.data.hex(),
            "direction": direction, "kind": kind, "extended": False, "mono": now, "arrival": now,
        })  # fmt: skip

    def receive(self, timeout: float) -> Received | None:
        r = super().receive(timeout)
        if r is not None and r.kind == "plant_state":
            self._frame(self.encoder.encode(r.value), "rx", "plant_state")
        return r

    def send(self, value):
        msg = self.encoder.encode(value)
        self._frame(msg, "tx", msg.kind)
        return msg

    def resend(self, frame) -> None:
        """Dropped."""


def held_bytes_at_marks(tmp_path: Path, keep_per_cycle: int = 0, **recorder) -> dict[int, int]:
    """Bytes held by Python (all threads) after each of ``MARKS``, the log written up to there."""
    sc = load_scenario(SEC52)
    rec = Recorder(tmp_path / "mem.mcap", attachments={"config.toml": sc.text}, metadata={"test": "memory"},
                   chunk_size=CHUNK_SIZE, ts=TS, **recorder)  # fmt: skip
    hooks = recorder_hooks(rec)
    enqueued = [0]

    def counted(hook):
        def call(record):
            enqueued[0] += 1
            hook(record)

        return call

    clock = FakeClock()
    port = LoggingPlantPort(clock, counted(hooks["on_frame"]))
    node = ControllerNode(
        sc.build_controller(), port, ControllerOptions(ts=TS, cycles=None), clock=clock,
        on_event=counted(hooks["on_event"]), on_fault_truth=counted(hooks["on_fault_truth"]),
        on_busy=hooks["on_busy"],
    )  # fmt: skip
    sizes: dict[int, int] = {}
    kept: list[bytes] = []  # the deliberate leak of the last test

    def records() -> int:
        """Records written (a split file's summary is the recorder's own)."""
        return sum(n for topic, n in rec.counts.items() if topic != TOPIC_SUMMARY) + rec.encode_errors

    def written() -> None:
        """Wait until the writer thread has written every record enqueued so far."""
        rec.loop_busy(False)  # the writer defers to a loop inside a cycle
        deadline = time.monotonic() + 60
        while records() < enqueued[0] and time.monotonic() < deadline:
            time.sleep(0.002)
        assert records() == enqueued[0], "the log writer fell behind"
        rec.loop_busy(True)

    def on_cycle(record):
        enqueued[0] += 1
        hooks["on_cycle"](record)
        if keep_per_cycle:
            kept.append(bytes(keep_per_cycle - 33))  # 33: a bytes object's own header
        k = record["cycle"]
        if k in MARKS:
            written()
            sizes[k] = sum(s.size for s in tracemalloc.take_snapshot().traces)
        if k == MARKS[-1]:
            node.stop.set()

    node.on_cycle = on_cycle
    tracemalloc.start()
    try:
        stats = node.run()  # the collector off, as in a real run
    finally:
        tracemalloc.stop()
        rec.close({})
    assert stats.cycles == MARKS[-1] + 1 and rec.dropped == 0 and rec.encode_errors == 0
    assert rec.counts["/can/frames"] > 2 * stats.cycles  # a state in, a command and a status out
    return sizes


def growth_per_cycle(sizes: dict[int, int]) -> float:
    return (sizes[MARKS[1]] - sizes[MARKS[0]]) / (MARKS[1] - MARKS[0])


@pytest.mark.parametrize(
    ("what", "recorder"),
    [("one log file", {}), ("a log split every 300 cycles", {"split_cycles": 300})],
)
def test_a_long_logged_run_keeps_nothing_per_cycle_frame_or_file(tmp_path, what, recorder):
    sizes = held_bytes_at_marks(tmp_path, **recorder)
    assert growth_per_cycle(sizes) < BYTES_PER_CYCLE, (what, sizes)


@pytest.mark.parametrize(
    ("what", "recorder"),
    [("one log file", {}), ("a log split every 300 cycles", {"split_cycles": 300})],
)
def test_the_bound_catches_100_bytes_kept_per_cycle(tmp_path, what, recorder):
    sizes = held_bytes_at_marks(tmp_path, keep_per_cycle=100, **recorder)
    assert growth_per_cycle(sizes) > 4 * BYTES_PER_CYCLE, (what, sizes)
