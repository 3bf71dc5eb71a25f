"""``hil plant`` as the rig for a controller hil did not write: the plant's run, judged on its truth.

The controller under test is a black box on the bus (an ECU on ``can0``, firmware on a board):
all the rig knows of it is what it sends. So the plant's side of a run is judged on the
plant's own true state (y = x1, x2), with the fault estimate taken from the controller's
``ControllerStatus`` frames where they come (the criteria on it are skipped, with the reason,
when none do). Each step is one record (``hil.nodes.plant``'s ``on_step``): it goes to the
log (``/hil/plant_step``) and, as a cycle-like record (``window_record``), to the same
windows ``hil run`` judges the controller's cycles on, so both sides use one set of metrics.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hil.errors import BusDown
from hil.links.base import Port
from hil.links.open import Link, LinkSpec, open_link
from hil.log.windows import CycleWindows
from hil.nodes.clock import die_with_parent, enable_realtime
from hil.nodes.plant import ControllerAbsent, PlantNode, PlantStats
from hil.nodes.plantproc import signal_ready, wait_go
from hil.nodes.runner import frames_line
from hil.scenario.config import Scenario
from hil.scenario.criteria import (
    CriteriaCounts,
    CriterionResult,
    RunFigures,
    criteria_lines,
    evaluate,
    format_phase_table,
    judged_windows,
    phase_table,
    rejected_by_reason,
)
from hil.sim.plant import PlantDiverged
from hil.sim.simulate import build_plant

Hook = Callable[[dict[str, Any]], None]


def window_record(step: dict[str, Any]) -> dict[str, Any]:
    """A plant step as the windows read a cycle: the true state as y and x2, the applied u,
    the controller's estimate (absent: none), SAFE when the plant applied its safe command."""
    return {
        "t": step["t"],
        "x1": step["x1"],
        "x2": step["x2"],
        "f": step["f"],
        "u": step["u"],
        "fault_estimate": step.get("fault_estimate"),
        "s": step.get("s"),
        "lateness": step["lateness"],
        "state_age": step.get("command_age"),
        "mode": "SAFE" if step["safe"] else "RUN",
        "stepped": True,
    }


@dataclass
class PlantOutcome:
    """What a plant run leaves for its summary (bounded in size, as ``ControlOutcome``)."""

    stats: PlantStats
    windows: CycleWindows
    port: Port
    label: str
    ts: float
    lockstep: bool
    interrupted: bool = False
    diverged: str | None = None  # the plant ran away: when, from which state, on which command
    absent: str | None = None  # no controller answered within start_timeout
    bus_down: str | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def ended(self) -> str | None:
        """Why the run ended before its time, or None."""
        return self.diverged or self.absent or self.bus_down

    @property
    def failures(self) -> list[str]:
        """Why the run failed whatever its criteria: no controller, a diverging plant, no step
        at all (nothing to judge on; a run that never started for one of the others says that)."""
        out = [why for why in (self.absent, self.diverged) if why]
        if not out and self.stats.steps == 0 and not self.bus_down:
            out.append("the plant ran no step")
        return out


def run_plant_rig(
    scenario: Scenario,
    spec: LinkSpec,
    lockstep: bool,
    steps: int,
    realtime: bool = False,
    cpu: int | None = None,
    hooks: dict[str, Any] | None = None,
    parent_pid: int | None = None,
    ready_fd: int | None = None,
    go_fd: int | None = None,
    stop: threading.Event | None = None,
    fault_truth: bool = True,
) -> PlantOutcome:
    """Open the bus, run the plant node, judge nothing yet: the outcome for ``summarize_plant``.
    ``fault_truth``: ``PlantOptions.fault_truth`` (False against a firmware).

    ``hooks``: ``on_frame``, ``on_event``, ``on_port`` as for ``hil.nodes.runner.plant_node``,
    and ``on_step`` (each plant step's record, e.g. the recorder's ``plant_step``). The
    plant's divergence, a controller that never answers and a bus down for good end the run
    with the outcome saying so (the log and the summary are still written).
    """
    from hil.nodes.runner import install_stop_signals, plant_node, restore_signals

    if parent_pid is not None:
        die_with_parent()
    warnings = [f"hil plant: warning: {w}" for w in (enable_realtime(cpu) if realtime else [])]
    for w in warnings:
        print(w, file=sys.stderr)
    stop = stop or threading.Event()
    previous = install_stop_signals(stop)
    hooks = dict(hooks or {})
    on_step = hooks.pop("on_step", None)
    windows = CycleWindows(*judged_windows(scenario, scenario.controller))

    def step(rec: dict[str, Any]) -> None:
        windows.add(window_record(rec))
        if on_step is not None:
            on_step(rec)

    _check_model(scenario)
    link: Link = open_link(spec, "plant", scenario)
    try:
        node: PlantNode = plant_node(scenario, link, lockstep, steps, parent_pid, stop, hooks, fault_truth)
        node.on_step = step
        outcome = PlantOutcome(node.stats, windows, node.port, _label(scenario, lockstep), scenario.ts, lockstep)
        signal_ready(ready_fd)
        if not wait_go(go_fd, stop):
            return outcome  # the parent stopped before the run began: nothing was sent
        try:
            node.run()
        except PlantDiverged as exc:
            x = node.last_state
            outcome.diverged = f"{exc}; the step began at x1 = {x[0]:.6g}, x2 = {x[1]:.6g}" if x else str(exc)
        except ControllerAbsent as exc:
            outcome.absent = str(exc)
        except BusDown as exc:
            outcome.bus_down = str(exc).removeprefix("plant: bus ")  # "down for 5.1 s (...)", as a controller's
        outcome.interrupted = stop.is_set() and outcome.ended is None and node.stats.steps < steps
    finally:
        restore_signals(previous)
        link.shutdown()
    windows.flush()
    return outcome


def _check_model(scenario: Scenario) -> None:
    """A plant model that fails at x0 is one line now, not once a controller has answered (a
    waiting plant integrates nothing before): one period of a throw-away copy, on the safe command."""
    probe = build_plant(scenario)
    with contextlib.suppress(PlantDiverged):  # from x0 on the safe command: the run will say it
        probe.advance(scenario.hil.safe_command)


def _label(scenario: Scenario, lockstep: bool) -> str:
    return f"plant ({scenario.path.stem}, {'lockstep' if lockstep else 'real time'}): the plant's true state"


def plant_figures(outcome: PlantOutcome) -> RunFigures:
    """The count metrics from the plant's side: its safe steps, its late decisions, its receiver."""
    dec = outcome.port.stats
    return RunFigures(
        end=outcome.stats.steps * outcome.ts,
        overruns=outcome.stats.late_steps,
        safe_cycles=outcome.stats.safe_steps,
        lost_frames=dec.get("lost", 0),
        rejected_frames=sum(rejected_by_reason(dec).values()),
    )


def evaluate_plant(scenario: Scenario, outcome: PlantOutcome) -> list[CriterionResult]:
    """The scenario's criteria for its controller, judged on the plant's truth."""
    return evaluate(outcome.windows, scenario.criteria_for(scenario.controller), plant_figures(outcome))


def summarize_plant(
    scenario: Scenario, outcome: PlantOutcome, results: list[CriterionResult] | None = None
) -> tuple[str, bool, dict[str, Any]]:
    """The printed summary of a plant run, its verdict (as ``hil.nodes.runner.summarize``'s:
    at least one criterion judged, none failed, and the run went to its end), and the same as data."""
    st = outcome.stats
    phases = phase_table(outcome.windows, scenario.fault.phases(scenario.duration), end=plant_figures(outcome).end)
    if results is None:
        results = evaluate_plant(scenario, outcome)
    counts = CriteriaCounts.of(results)
    passed = counts.passes and not outcome.failures and outcome.ended is None
    lines = [format_phase_table(phases, f"== {outcome.label}")]
    lines += criteria_lines(results)
    if outcome.lockstep:
        lines.append(f"start: lockstep, each state answered before the plant integrated on ({st.resends} re-sends)")
    else:
        answered = "before the first answer" if outcome.absent is None else "and no answer"
        lines.append(
            f"start: waited {st.waited:.3f} s for the controller ({st.start_states} states published at "
            f"t = 0 {answered})"
        )
    fresh = st.steps - st.safe_steps
    lines.append(
        f"steps: {st.steps} run, {fresh} on a fresh command, {st.safe_steps} safe ({st.safe_after_start} after "
        f"the start), {st.late_steps} decided late, {st.queued_taken} commands taken from the queue on a late wake"
    )
    if not outcome.lockstep:
        lines.append(
            f"answers: {st.late_answers} steps driven by an earlier command (the answer to their own state "
            "came after the deadline, or none came)"
        )
    lines.append(f"controller: {st.commands} commands, {st.statuses} status frames received")
    if st.lateness.count:
        lines.append(f"wake lateness: {st.lateness.describe_wakes(outcome.ts)}")
    port = outcome.port
    lines.append(frames_line(port))
    babbling = {k: n for k, n in port.babbling.items() if n}
    if babbling:
        lines.append("babbling: " + ", ".join(f"{k} {n} onset(s)" for k, n in babbling.items()))
    errors = {k: n for k, n in port.error_frames.items() if n}
    if port.bus_downs or errors:
        lines.append(
            f"bus faults: down {port.bus_downs} time(s), {port.bus_errors} failed sends/receives"
            + "".join(f", {k} {n}" for k, n in errors.items())
        )
    timebase = getattr(port, "timebase", None)
    if timebase is not None:
        lines.append(timebase.describe())
    if outcome.diverged:
        lines.append(f"run ended: {outcome.diverged}")
    if outcome.absent:
        lines.append(f"run ended: {outcome.absent}")
    if outcome.bus_down:
        lines.append(f"run ended: bus {outcome.bus_down}")
    if outcome.interrupted:
        lines.append("run interrupted")
    dec = port.stats
    data = {
        "node": "plant",
        "criteria": [r.as_dict() for r in results],
        "criteria_counts": counts.as_dict(),
        "passed": passed,
        "plant": {
            "steps": st.steps,
            "fresh_steps": fresh,
            "safe_steps": st.safe_steps,
            "safe_after_start": st.safe_after_start,
            "start_safe_steps": st.start_safe_steps,
            "late_steps": st.late_steps,
            "queued_taken": st.queued_taken,
            "late_answers": st.late_answers,
            "start_states": st.start_states,
            "waited_s": st.waited,
            "resends": st.resends,
            "commands": st.commands,
            "statuses": st.statuses,
            "lateness_s": st.lateness.summary(),
        },
        "frames": {"sent": port.sent, "received": port.received, **dec, "babbling_onsets": sum(port.babbling.values())},
        "bus": {
            "downs": port.bus_downs,
            "errors": port.bus_errors,
            "error_frames": dict(port.error_frames),
            "ended_down": outcome.bus_down,
        },
        "bus_timestamps": timebase.summary() if timebase is not None else None,
        "phases": [row.__dict__ for row in phases],
        "diverged": outcome.diverged,
        "controller_absent": outcome.absent,
        "interrupted": outcome.interrupted,
    }
    return "\n".join(lines), passed, data
