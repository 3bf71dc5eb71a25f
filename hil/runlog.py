"""One MCAP log per run: where it goes, what is attached, which hooks feed it."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from hil.codec import DEFAULT_DBC
from hil.config import Scenario
from hil.recorder import Recorder, run_metadata
from hil.replay import CONFIG_ATTACHMENT

DBC_ATTACHMENT = "hil.dbc"


def default_log_path(scenario: Scenario, kind: str) -> Path:
    return Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario.path.stem}-{kind}.mcap"


def open_run_log(scenario: Scenario, path: Path, **extra: object) -> Recorder:
    """A recorder with the config and DBC attached and the run's metadata."""
    controller = str(extra.get("controller") or scenario.controller)
    seed = scenario.controller_tables.get(controller, {}).get("seed", "")
    meta = run_metadata({"scenario": str(scenario.path), "seed": seed, **extra})
    return Recorder(
        path,
        attachments={CONFIG_ATTACHMENT: scenario.text, DBC_ATTACHMENT: DEFAULT_DBC.read_bytes()},
        metadata=meta,
    )


def recorder_hooks(rec: Recorder, frames: bool = True) -> dict[str, Any]:
    hooks: dict[str, Any] = {
        "on_cycle": rec.cycle,
        "on_event": rec.event,
        "on_fault_truth": rec.fault_truth,
        "on_busy": rec.loop_busy,
    }
    if frames:
        hooks["on_frame"] = rec.frame
    return hooks
