"""One MCAP log per run: where it goes, what is attached, which hooks feed it."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from hil.errors import UserError
from hil.log.offload import OffloadedRecorder
from hil.log.recorder import CONFIG_ATTACHMENT, DBC_ATTACHMENT, Recorder, RecordSink, run_metadata
from hil.log.sets import LogSplit
from hil.scenario.config import Scenario

T = TypeVar("T")


def default_log_path(scenario: Scenario, kind: str) -> Path:
    return Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario.path.stem}-{kind}.mcap"


RUN_KINDS: dict[str, str] = {"sim": "run", "lockstep": "run", "realtime": "wall"}
"""Run kind -> the recorder's ``time_base``: a lockstep run or a simulation runs faster
(or slower) than its own clock, so its log's timeline is the run time, not the wall clock."""


def open_run_log(
    scenario: Scenario,
    path: Path,
    split: LogSplit | None = None,
    *,
    run_kind: str,
    offload: bool = False,
    **extra: object,
) -> Recorder | OffloadedRecorder:
    """A recorder with the config and DBC attached and the run's metadata.

    ``run_kind`` (a key of ``RUN_KINDS``: ``sim``, ``lockstep``, ``realtime``) sets the log's
    time base, and is kept in the metadata (``run_kind``). ``split`` (``--log-split``): a set
    of files; a duration counts the scenario's cycles. ``offload``: written by a process of its
    own (``hil.log.offload``: a lockstep loop bound by its own interpreter, with no live view).
    """
    if run_kind not in RUN_KINDS:
        raise ValueError(f"run_kind must be one of {sorted(RUN_KINDS)}, not {run_kind!r}")
    controller = str(extra.get("controller") or scenario.controller)
    seed = scenario.controller_tables.get(controller, {}).get("seed", "")
    if split is not None:
        extra = {**extra, "log_split": split.text}
    meta = run_metadata({"scenario": str(scenario.path), "seed": seed, "run_kind": run_kind, **extra})
    args: dict[str, Any] = {
        "attachments": {CONFIG_ATTACHMENT: scenario.text, DBC_ATTACHMENT: scenario.hil.dbc_path.read_bytes()},
        "metadata": meta,
        "split_cycles": split.cycles(scenario.ts) if split is not None else None,
        "split_bytes": split.size if split is not None else None,
        "time_base": RUN_KINDS[run_kind],
        "ts": scenario.ts,
    }
    if offload:
        return OffloadedRecorder(path, **args)
    return Recorder(path, inline=RUN_KINDS[run_kind] == "run", **args)  # inline: no deadline, written in its waits


def recorder_hooks(rec: RecordSink, frames: bool = True, plant: bool = False) -> dict[str, Any]:
    """The hooks that feed ``rec``: a controller's run's, or (``plant``) a plant's (``hil plant``:
    its steps, frames and events)."""
    if plant:
        return {"on_frame": rec.frame, "on_event": rec.event, "on_step": rec.plant_step, "on_busy": rec.loop_busy}
    hooks: dict[str, Any] = {
        "on_cycle": rec.cycle,
        "on_event": rec.event,
        "on_fault_truth": rec.fault_truth,
        "on_busy": rec.loop_busy,
    }
    if frames:
        hooks["on_frame"] = rec.frame
    return hooks


def logged_run(
    rec: RecordSink | None,
    work: Callable[[dict[str, Any]], T],
    on_cycle: Callable[[dict[str, Any]], None] | None = None,
    plant: bool = False,
) -> T:
    """Run ``work(hooks)`` feeding ``rec`` (and ``on_cycle``, e.g. a progress bar; ``plant``: a
    plant's run, see ``recorder_hooks``).

    A run that raises still leaves a finished log, closed with the error.
    """
    hooks = recorder_hooks(rec, plant=plant) if rec is not None else {}
    if on_cycle is not None:
        log_cycle = hooks.get("on_cycle")

        def both(record: dict[str, Any]) -> None:
            if log_cycle is not None:
                log_cycle(record)
            on_cycle(record)

        hooks["on_cycle"] = both
    if rec is None:
        return work(hooks)
    try:
        return work(hooks)
    except BaseException as exc:
        rec.close({"error": f"{type(exc).__name__}: {exc}"})
        if isinstance(exc, UserError):  # still one line, now naming the log too
            raise UserError(f"{exc} (log of the failed run: {rec.describe()})") from exc
        print(f"log: {rec.describe()} (run failed)", file=sys.stderr)
        raise


def close_run_log(rec: Recorder | OffloadedRecorder, summary: dict[str, Any]) -> None:
    """Close the log with the run's summary; dropped records are said loudly."""
    rec.close(summary)
    if rec.dropped:
        print(f"hil: WARNING: {rec.dropped} log records were dropped (queue full)", file=sys.stderr)
