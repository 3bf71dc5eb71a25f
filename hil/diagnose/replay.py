"""Bit-exact replay: rebuild the controller from a log's attached config, feed it the
recorded inputs cycle by cycle, and compare with what was recorded.

A cycle's inputs are the state the controller used (x1, x2) and what the node asked of
the firmware model (restart the derivative history? adapt? over how many plant periods
to difference: ``periods``, 1 where a log predates the field, as its runs always used 1). Its outputs are the
firmware diagnostics (u1, u2, s, fhat, fault estimate) and the command sent, which
the node derives from the mode: the firmware command in RUN, the held last command on a
RUN cycle without a fresh state, the safe command in SAFE. Equal to the bit on every
cycle means the run is explained by the firmware model alone.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import UserError
from hil.log.recorder import CONFIG_ATTACHMENT
from hil.scenario.config import Scenario
from hil.scenario.overrides import apply_overrides

COMPARED = ("u1", "u2", "s", "fhat", "fault_estimate")
#: Cycle-record fields replay reads: of every cycle, and of a cycle that used a state.
NEEDS = ("cycle", "stepped", "mode", "u")
NEEDS_WHEN_STEPPED = ("x1", "x2", "restart", "adapt", *COMPARED)


@dataclass(frozen=True)
class Divergence:
    cycle: int
    field: str
    recorded: float
    replayed: float
    inputs: dict[str, Any]

    def describe(self) -> str:
        ins = ", ".join(f"{k}={v!r}" for k, v in self.inputs.items())
        return (
            f"first divergence at cycle {self.cycle}: {self.field} recorded {self.recorded!r}, "
            f"replayed {self.replayed!r} (inputs: {ins})"
        )


@dataclass(frozen=True)
class ReplayResult:
    cycles: int
    identical: int
    divergence: Divergence | None

    @property
    def ok(self) -> bool:
        return self.divergence is None and self.cycles > 0


def scenario_from_log(
    attachments: Mapping[str, bytes],
    log_path: Path,
    overrides: Sequence[str] = (),
    *,
    controller: str | None = None,
    closed_loop: bool = False,
) -> Scenario:
    """The scenario attached to a log, with ``--set KEY=VALUE`` overrides applied.

    The overrides are checked as a replay of the recorded run needs (``hil.scenario.overrides``):
    ``controller`` is the run's (default: the attached config's ``[run] controller``), and
    keys that change what the recorded inputs mean pass only with ``closed_loop``.
    """
    text = attachments.get(CONFIG_ATTACHMENT)
    if text is None:
        raise UserError(
            f"{log_path}: the log has no '{CONFIG_ATTACHMENT}' attachment; cannot rebuild the controller"
        )
    try:
        doc = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{log_path}: attached config is not valid TOML ({exc})") from None
    path = Path(f"{log_path}:{CONFIG_ATTACHMENT}")
    recorded = controller or _recorded_controller(doc)
    return apply_overrides(doc, overrides, path, text, replay_of=recorded, closed_loop=closed_loop)


def _recorded_controller(doc: Mapping[str, Any]) -> str:
    """The ``[run] controller`` of a parsed config, "" when it has none (validation says so)."""
    run = doc.get("run")
    value = run.get("controller") if isinstance(run, Mapping) else None
    return value if isinstance(value, str) else ""


def _same(a: float | None, b: float) -> bool:
    """Equal to the bit, with NaN equal to NaN (left out of the log; null in older logs)."""
    if a == b:
        return True
    a = math.nan if a is None else float(a)
    return math.isnan(a) and math.isnan(b)


def _inputs(rec: Mapping[str, Any]) -> dict[str, Any]:
    return {k: rec.get(k) for k in ("x1", "x2", "mode", "adapt", "restart", "periods")}


class Replayer:
    """The controller rebuilt from a config, fed recorded cycles batch after batch.

    Its state carries from one ``feed`` to the next: the files of a split log replay as
    one run. Counts and the first divergence add up over all batches.
    """

    def __init__(self, scenario: Scenario, controller: str | None = None):
        self.scenario = scenario
        self.ctrl = scenario.build_controller(controller)
        self.safe = scenario.hil.safe_command
        self.last_u = self.safe
        self.cycles = 0
        self.identical = 0
        self.divergence: Divergence | None = None

    @property
    def result(self) -> ReplayResult:
        return ReplayResult(self.cycles, self.identical, self.divergence)

    def feed(
        self, cycles: Sequence[Mapping[str, Any]], progress: Callable[[int, int], None] | None = None
    ) -> bool:
        """Replay ``cycles``; False once a cycle diverged (the later ones are not compared)."""
        n = len(cycles)
        self.cycles += n
        if self.divergence is not None:
            return False
        for i, rec in enumerate(cycles):
            found = self._cycle(rec)
            if found is not None:
                self.divergence = found
                return False
            self.identical += 1
            if progress is not None:
                progress(i + 1, n)
        return True

    def _cycle(self, rec: Mapping[str, Any]) -> Divergence | None:
        ctrl = self.ctrl
        if rec["stepped"]:
            if rec["restart"]:
                ctrl.restart_history()
            before = ctrl.state
            try:
                u_ctrl = ctrl.step(rec.get("x1"), rec.get("x2"), rec["adapt"], rec.get("periods") or 1)
            except Exception:
                if not rec.get("command_fault"):
                    raise  # the replayed model fails where the recorded one did not
                u_ctrl = math.nan  # the node caught it the same way: a command fault
            d = ctrl.diagnostics
            for name in COMPARED:
                # absent (null in older logs): NaN, which a strict log cannot hold
                if not _same(rec.get(name), getattr(d, name)):
                    return Divergence(rec["cycle"], name, rec.get(name), getattr(d, name), _inputs(rec))
            if rec.get("command_fault"):
                ctrl.state = before  # as the node did: the faulty step is undone
            elif rec["adapt"]:
                self.last_u = u_ctrl
        expected = self.safe if rec["mode"] in ("SAFE", "STOPPED") else self.last_u
        if not _same(rec.get("u"), expected):
            return Divergence(rec["cycle"], "u", rec.get("u"), expected, _inputs(rec))
        return None


def replay(
    scenario: Scenario,
    cycles: Sequence[Mapping[str, Any]],
    controller: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ReplayResult:
    """Replay one log's cycles (see ``Replayer`` for several files)."""
    r = Replayer(scenario, controller)
    r.feed(cycles, progress)
    return r.result
