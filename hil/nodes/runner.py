"""Wiring for ``hil plant``, ``hil control`` and ``hil run``: buses, nodes, processes, summary."""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hil.errors import UserError
from hil.links.base import Port
from hil.links.open import Link, LinkSpec, open_link
from hil.log.windows import CycleWindows
from hil.nodes.clock import MonotonicClock, die_with_parent, enable_realtime, realtime_section
from hil.nodes.controller import ControllerNode, ControllerStats, PeerLost
from hil.nodes.options import ControllerOptions, PlantOptions
from hil.nodes.plant import PlantNode
from hil.nodes.plantproc import PlantProcess, plant_cpu, signal_ready, wait_go
from hil.scenario.config import HilSettings, Scenario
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
    rejected_count,
)
from hil.sim.simulate import build_plant
from hil.trace import Trace

Hook = Callable[[dict[str, Any]], None]


def _warn_event(who: str) -> Hook:
    """Events of a node that has no log, on stderr; the first sequence adoption of each frame
    kind is routine."""
    started: set[str] = set()

    def warn(event: dict[str, Any]) -> None:
        if event["kind"] == "e2e_sync":
            kind = str(event["message"]).partition(":")[0]
            if kind not in started:
                started.add(kind)
                return
        if event["kind"] == "bus_clock":  # the bus-timestamp figures: in the summary, not a warning
            return
        print(f"{who}: warning: {event['message']}", file=sys.stderr)

    return warn


def _bus_warnings(on_event: Hook | None) -> Hook:
    """The controller's port events, with the bus going down and coming up said on stderr as
    they happen (the log and the summary have them too): an operator watching a run on a real
    bus sees a pulled cable at once."""

    def event(e: dict[str, Any]) -> None:
        if e["kind"] in ("bus_down", "bus_up"):
            print(f"hil: warning: {e['message']}", file=sys.stderr)
        if on_event is not None:
            on_event(e)

    return event


def from_settings(h: HilSettings, options: type) -> dict[str, Any]:
    """The ``[hil]`` settings a node's options dataclass names, by name: nothing copied by hand."""
    return {f.name: getattr(h, f.name) for f in dataclasses.fields(options) if hasattr(h, f.name)}


def controller_options(scenario: Scenario, lockstep: bool, cycles: int | None) -> ControllerOptions:
    """The controller node's options from the scenario: the node of a run and of a frame replay."""
    h = scenario.hil
    return ControllerOptions(
        ts=scenario.ts,
        cycles=cycles,
        lockstep=lockstep,
        command_limits=h.plausibility.u,
        max_periods=h.e2e.max_delta_lockstep if lockstep else h.e2e.max_delta,
        **from_settings(h, ControllerOptions),
    )


def steps_for(scenario: Scenario, duration: float | None) -> int:
    return round((duration if duration is not None else scenario.duration) / scenario.ts)


PARENT_BUS_GRACE = 2.0
"""s a plant under ``hil run`` waits on a down bus beyond ``bus_down_timeout``: the
controller's limit ends the run (with its summary and log), then the plant."""


def plant_node(
    scenario: Scenario,
    link: Link,
    lockstep: bool,
    steps: int,
    parent_pid: int | None = None,
    stop: threading.Event | None = None,
    hooks: dict[str, Any] | None = None,
    fault_truth: bool = True,
) -> PlantNode:
    """``hooks`` (``hil plant --live``): ``on_frame``, ``on_event`` (after the warning), ``on_port``,
    ``on_busy`` (the log's, ``PlantNode.on_busy``);
    ``fault_truth``: ``PlantOptions.fault_truth``."""
    h = scenario.hil
    plant = build_plant(scenario)  # as hil sim's, [plant.realism] included
    hooks = hooks or {}
    warn, on_event = _warn_event("hil plant"), hooks.get("on_event")

    def event(e: dict[str, Any]) -> None:
        warn(e)
        if on_event is not None:
            on_event(e)

    port = link.port(scenario, "plant", lockstep, on_frame=hooks.get("on_frame"), on_event=event)
    if hooks.get("on_port") is not None:
        hooks["on_port"](port)
    opts = PlantOptions(
        ts=scenario.ts,
        steps=steps,
        lockstep=lockstep,
        parent_pid=parent_pid,
        fault_truth=fault_truth,
        **{
            **from_settings(h, PlantOptions),
            # A child of hil run waits longer, so the controller's limit ends the run first.
            "bus_down_timeout": h.bus_down_timeout + (PARENT_BUS_GRACE if parent_pid is not None else 0.0),
        },
    )
    return PlantNode(plant, port, opts, stop=stop, on_busy=hooks.get("on_busy"))


def install_stop_signals(stop: threading.Event) -> dict[int, Any]:
    """SIGINT/SIGTERM end the loop at the next cycle (the loop then sends the safe command).

    Returns the previous handlers (for ``restore_signals``); does nothing off the main thread.
    """

    def handler(signum, frame):
        stop.set()

    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}


def restore_signals(previous: dict[int, Any]) -> None:
    for sig, h in previous.items():
        signal.signal(sig, h)


def run_plant_process(
    scenario: Scenario,
    spec: LinkSpec,
    lockstep: bool,
    duration: float | None,
    parent_pid: int | None,
    realtime: bool = False,
    cpu: int | None = None,
    ready_fd: int | None = None,
    hooks: dict[str, Any] | None = None,
    go_fd: int | None = None,
) -> int:
    """``hil plant``: the plant emulator as a standalone process (``hooks``: see ``plant_node``)."""
    if parent_pid is not None:
        die_with_parent()
    for w in enable_realtime(cpu) if realtime else []:
        print(f"hil plant: warning: {w}", file=sys.stderr)
    stop = threading.Event()
    install_stop_signals(stop)
    link = open_link(spec, "plant", scenario)
    try:
        node = plant_node(scenario, link, lockstep, steps_for(scenario, duration), parent_pid, stop, hooks)
        signal_ready(ready_fd)
        if not wait_go(go_fd, stop):
            return 0  # the parent stopped before the run began: nothing was sent
        stats = node.run()
    finally:
        link.shutdown()
    print(
        f"plant: {stats.steps} steps, {stats.commands} commands, {stats.safe_steps} safe steps "
        f"({stats.safe_after_start} after the start), {stats.late_steps} decided late, {stats.queued_taken} "
        f"commands taken from the queue on a late wake, {stats.resends} re-sends, "
        f"{rejected_count(node.port.stats)} frames rejected, {sum(node.port.babbling.values())} babbling onsets",
        file=sys.stderr,
    )
    if stats.lateness.count:
        print(f"plant: wake lateness: {stats.lateness.describe_wakes(scenario.ts)}", file=sys.stderr)
    timebase = getattr(node.port, "timebase", None)
    if timebase is not None:
        print(f"plant: {timebase.describe()}", file=sys.stderr)
    return 0


@dataclass
class ControlOutcome:
    """What a run leaves for its summary: bounded in size however long it ran.

    ``trace`` (every cycle that used a state) is kept only when asked for (``keep_trace``):
    the summary and the criteria need nothing but ``windows``.
    """

    stats: ControllerStats
    windows: CycleWindows
    port: Port
    label: str
    trace: Trace | None = None
    interrupted: bool = False
    warnings: list[str] = field(default_factory=list)
    bus_down: str | None = None  # the run ended on a bus down too long: why (ControllerNode.bus_down)

    @property
    def failures(self) -> list[str]:
        """Why the run failed whatever its criteria: it never used a state (nothing to judge on)."""
        return [] if self.stats.stepped > 0 else ["the run produced no samples"]


def control(
    scenario: Scenario,
    link: Link,
    lockstep: bool,
    cycles: int | None,
    stop: threading.Event,
    realtime: bool = False,
    cpu: int | None = None,
    on_cycle: Hook | None = None,
    on_event: Hook | None = None,
    on_frame: Hook | None = None,
    on_fault_truth: Hook | None = None,
    on_busy: Callable[..., None] | None = None,
    on_ready: Callable[[], None] | None = None,
    keep_trace: bool = False,
    on_port: Callable[[Port], None] | None = None,
) -> ControlOutcome:
    """Run the controller node on ``bus`` and collect what the summary needs.

    ``on_ready`` is called once the node is set up and about to wait for its first state.
    The figures are streamed into the scenario's windows; ``keep_trace`` also keeps every
    cycle record for ``outcome.trace`` (memory grows with the run: tests and short runs).
    """
    with realtime_section(cpu) if realtime else contextlib.nullcontext([]) as warnings:
        return _control(
            scenario, link, lockstep, cycles, stop, warnings, on_cycle, on_event, on_frame, on_fault_truth,
            on_busy, on_ready, keep_trace, on_port,
        )  # fmt: skip


def _control(
    scenario: Scenario,
    link: Link,
    lockstep: bool,
    cycles: int | None,
    stop: threading.Event,
    warnings: list[str],
    on_cycle: Hook | None,
    on_event: Hook | None,
    on_frame: Hook | None,
    on_fault_truth: Hook | None,
    on_busy: Callable[..., None] | None,
    on_ready: Callable[[], None] | None,
    keep_trace: bool,
    on_port: Callable[[Port], None] | None,
) -> ControlOutcome:
    for w in warnings:
        print(f"hil: warning: {w}", file=sys.stderr)
    port = link.port(scenario, "controller", lockstep, on_frame=on_frame, on_event=_bus_warnings(on_event))
    if on_port is not None:  # hil.live's health reads the port's counters
        on_port(port)
    opts = controller_options(scenario, lockstep, cycles)
    windows = CycleWindows(*judged_windows(scenario, scenario.controller))
    records: list[dict[str, Any]] | None = [] if keep_trace else None

    def keep(rec: dict[str, Any]) -> None:
        windows.add(rec)
        if records is not None:
            records.append(rec)
        if on_cycle is not None:
            on_cycle(rec)

    node = ControllerNode(
        scenario.build_controller(),
        port,
        opts,
        clock=MonotonicClock(spin=min(0.0005, scenario.ts / 5)),
        on_cycle=keep,
        on_event=on_event,
        on_fault_truth=on_fault_truth,
        stop=stop,
        on_busy=on_busy,
    )
    # A log writer thread must hand the interpreter back well within the loop's spin margin.
    switch = sys.getswitchinterval()
    sys.setswitchinterval(min(switch, 0.0002))
    try:
        stats = node.run(on_ready)
    except PeerLost as exc:
        hint = getattr(port, "silence_hint", lambda: "")()  # e.g. every packet had a bad signature
        if hint:
            raise PeerLost(f"{exc} {hint}") from None
        raise
    finally:
        sys.setswitchinterval(switch)
    windows.flush()
    label = f"{scenario.controller} (HIL, {'lockstep' if lockstep else 'real time'})"
    trace = Trace.from_cycle_records(records, label) if records is not None else None
    return ControlOutcome(
        stats, windows, port, label, trace, interrupted=stop.is_set(), warnings=warnings, bus_down=node.bus_down
    )


def frames_line(port: Port) -> str:
    """``frames: sent N, received M (accepted, lost, rejected by reason; held back while synchronising)``."""
    dec = port.stats
    rejected = {k: v for k, v in rejected_by_reason(dec).items() if v}
    return (
        f"frames: sent {port.sent}, received {port.received} "
        f"(accepted {dec['accepted']}, lost {dec['lost']}, rejected "
        + (", ".join(f"{k} {v}" for k, v in rejected.items()) or "0")
        + (f"; {dec['sync']} held back while synchronising" if "sync" in dec else "")
        + ")"
    )


def timing_summary(stats: ControllerStats) -> dict[str, Any]:
    return {
        "cycles": stats.cycles,
        "stepped": stats.stepped,
        "overruns": stats.overruns,
        "safe_cycles": stats.safe_cycles,
        "resent_commands": stats.resent_commands,
        "command_faults": stats.command_faults,
        "skipped_states": stats.skipped_states,
        "lateness_s": stats.lateness.summary(),
        "compute_s": stats.compute.summary(),
        "state_age_s": stats.state_age.summary(),
    }


def run_figures(scenario: Scenario, outcome: ControlOutcome) -> RunFigures:
    """The run-level counts (loop, decoder) the count metrics use."""
    return RunFigures.of(outcome.stats, outcome.port.stats, scenario.ts)


def evaluate_run(scenario: Scenario, outcome: ControlOutcome) -> list[CriterionResult]:
    """The scenario's criteria for its controller, checked against this run."""
    criteria = scenario.criteria_for(scenario.controller)
    return evaluate(outcome.windows, criteria, run_figures(scenario, outcome))


def summarize(
    scenario: Scenario, outcome: ControlOutcome, results: list[CriterionResult] | None = None
) -> tuple[str, bool, dict[str, Any]]:
    """The printed summary, the verdict, and the same as data.

    The verdict (``passed``): the run produced samples, at least one criterion was judged and
    every judged one held (``CriteriaCounts.passes``). ``results`` are those of
    ``evaluate_run`` when the caller has them already.
    """
    st = outcome.stats
    end = run_figures(scenario, outcome).end
    phases = phase_table(outcome.windows, scenario.fault.phases(scenario.duration), end=end)
    lines = [format_phase_table(phases, f"== {outcome.label}")]
    if results is None:
        results = evaluate_run(scenario, outcome)
    counts = CriteriaCounts.of(results)
    passed = counts.passes and not outcome.failures
    lines += criteria_lines(results)
    lines += [
        f"cycles: {st.cycles} run, {st.stepped} with a fresh state, {st.overruns} overrun (skipped), "
        f"{st.safe_cycles} in SAFE, {st.resent_commands} commands re-sent, "
        f"{st.skipped_states} states skipped",
        f"wake lateness: {st.lateness.describe_wakes(scenario.ts)}",
        f"compute time:  {st.compute.describe_ms()}",
        f"state age:     {st.state_age.describe_ms()}",
    ]
    dec = outcome.port.stats
    lines.append(frames_line(outcome.port))
    babbling = {k: n for k, n in outcome.port.babbling.items() if n}
    if babbling:
        lines.append(
            "babbling: " + ", ".join(f"{k} {n} onset(s)" for k, n in babbling.items()) + " (see the log's events)"
        )
    if st.command_faults:
        lines.append(f"command faults: {st.command_faults} computed commands withheld (SAFE instead)")
    port = outcome.port
    errors = {k: n for k, n in port.error_frames.items() if n}
    if port.bus_downs or errors:
        lines.append(
            f"bus faults: down {port.bus_downs} time(s), {port.bus_errors} failed sends/receives"
            + "".join(f", {k} {n}" for k, n in errors.items())
            + " (see the log's events)"
        )
    timebase = getattr(port, "timebase", None)  # CAN: the bus stamps against this host's clock
    if timebase is not None:
        lines.append(timebase.describe())
    if outcome.bus_down:
        lines.append(f"run ended: bus {outcome.bus_down}")
    if outcome.interrupted:
        lines.append("run interrupted: safe command sent")
    data = {
        "criteria": [r.as_dict() for r in results],
        "criteria_counts": counts.as_dict(),
        "passed": passed,
        "timing": timing_summary(st),
        "frames": {
            "sent": outcome.port.sent,
            "received": outcome.port.received,
            **dec,
            "babbling_onsets": sum(outcome.port.babbling.values()),
        },
        "bus": {
            "downs": outcome.port.bus_downs,
            "errors": outcome.port.bus_errors,
            "error_frames": dict(outcome.port.error_frames),
            "ended_down": outcome.bus_down,
        },
        "bus_timestamps": timebase.summary() if timebase is not None else None,
        "phases": [row.__dict__ for row in phases],
        "interrupted": outcome.interrupted,
    }
    return "\n".join(lines), passed, data


def plant_for_run(
    scenario: Scenario,
    spec: LinkSpec,
    lockstep: bool,
    duration: float | None,
    realtime: bool = False,
    cpu: int | None = None,
) -> PlantProcess:
    """``hil run``'s plant: a child process (with --realtime, the loop's treatment on the next
    CPU), or a thread of this process on an in-process bus."""
    if not spec.in_process:
        return PlantProcess(scenario, spec, lockstep, duration, realtime, plant_cpu(cpu))

    def make_node(stop: threading.Event) -> tuple[PlantNode, Link]:
        link = open_link(spec, "plant", scenario)
        return plant_node(scenario, link, lockstep, steps_for(scenario, duration), stop=stop), link

    return PlantProcess(scenario, spec, lockstep, duration, make_node=make_node)


def watch_plant(plant: PlantProcess, stop: threading.Event, done: threading.Event, grace: float = 1.0) -> None:
    """Stop the controller when the plant process dies before the run is over.

    A plant that exits 0 has sent all its states; the controller still owes the cycle that
    answers the last one, half a period later, which a slow machine may start late. So a
    clean exit ends the run only after ``grace`` s more (a failed one at once): the race made
    a real-time run in the emulated guest end "interrupted" at cycle 399 of 400."""
    while not done.wait(0.2):
        code = plant.exited_early()
        if code is not None:
            if code == 0:
                done.wait(grace)
            if not done.is_set():
                stop.set()
            return


def run_hil(
    scenario: Scenario,
    spec: LinkSpec,
    lockstep: bool,
    duration: float | None,
    realtime: bool = False,
    cpu: int | None = None,
    hooks: dict[str, Hook] | None = None,
    keep_trace: bool = False,
    plant: PlantProcess | None = None,
) -> tuple[ControlOutcome, int]:
    """``hil run``: plant emulator alongside, controller here; returns outcome and plant exit code.

    ``keep_trace``: as for ``control``. ``plant``: ``plant_for_run`` of the same
    arguments, made (and perhaps spawned) earlier; by default it is made here.
    """
    stop = threading.Event()
    link = open_link(spec, "controller", scenario)  # listen before the plant starts talking
    if plant is None:
        plant = plant_for_run(scenario, spec, lockstep, duration, realtime, cpu)
    done = threading.Event()
    previous = install_stop_signals(stop)
    started = threading.Event()

    def start_plant() -> None:
        # Only now: a plant talking while the controller still sets up (a garbage collection
        # of a big heap takes tens of ms) would re-send its first state for nothing.
        plant.start()
        plant.wait_ready(stop)
        started.set()
        threading.Thread(target=watch_plant, args=(plant, stop, done, 1.0 + 5 * scenario.ts), daemon=True).start()

    try:
        try:
            outcome = control(
                scenario,
                link,
                lockstep,
                steps_for(scenario, duration),
                stop,
                realtime,
                cpu,
                on_ready=start_plant,
                keep_trace=keep_trace,
                **(hooks or {}),
            )
        except UserError:
            if not started.is_set():
                raise  # the plant never got ready: that error says why
            early = plant.exited_early()
            if early is not None:
                raise UserError(f"the plant emulator exited with code {early} before the run ended") from None
            if plant.error is not None:  # the plant thread died: its error is the cause, not the silence
                if isinstance(plant.error, UserError):  # e.g. its model failed: says so itself
                    raise plant.error from None
                raise UserError(f"the plant emulator failed: {plant.error!r}") from plant.error
            raise
        done.set()
        early = plant.exited_early()
        if outcome.interrupted and early is not None and early != 0:
            raise UserError(f"the plant emulator exited with code {early} before the run ended")
        if outcome.interrupted or outcome.bus_down:
            plant.terminate()
        code = plant.stop()
    finally:
        restore_signals(previous)
        done.set()
        plant.terminate()
        link.shutdown()
    if plant.error is not None:
        raise plant.error
    return outcome, code


def now_stamp() -> str:
    return time.strftime("%Y%m%d-%H%M%S")
