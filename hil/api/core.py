"""Runs from Python: ``run`` (the HIL run of ``hil run``), ``sim`` (``hil sim``), ``replay``.

``execute`` is the one implementation of a HIL run below the command line: ``hil.run`` and
``hil test`` (``hil.campaign.suite.run_scenario``) both call it. It runs the machinery of
``hil run`` (``hil.nodes.runner.run_hil``, ``evaluate_run``, ``summarize``, the MCAP log of
``hil.log.runlog``) and returns a ``Run``: the verdict, the criteria, the figures and counts
of the summary, the log's path and the cycles as numpy arrays (``hil.api.trace.RunTrace``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.api.scenario import Scenario
from hil.api.trace import Check, Figure, RunTrace
from hil.errors import UserError
from hil.exitcodes import ALL_SKIPPED, BUS_DOWN, FAILED, INTERRUPTED, OK, criteria_exit_code
from hil.scenario.criteria import CriteriaCounts, CriterionResult


@dataclass(frozen=True)
class CriterionOutcome:
    """One pass criterion of a run: ``name`` (what over which window), ``value``, ``limit``, ``verdict``.

    :ivar name: e.g. ``max_abs_y over [8, 10) s``
    :ivar value: the measured value (nan when skipped)
    :ivar limit: e.g. ``<= 0.05``
    :ivar verdict: ``PASS``, ``FAIL`` or ``SKIP`` (not judged: the run could not measure it)
    :ivar reason: why it was not judged ("" otherwise)
    """

    name: str
    value: float
    limit: str
    verdict: str
    metric: str
    start: float | None
    end: float | None
    reason: str = ""

    @property
    def judged(self) -> bool:
        """The run measured it (``PASS`` or ``FAIL``); a ``SKIP`` was not judged."""
        return self.verdict != "SKIP"

    @property
    def passed(self) -> bool:
        """Judged and held: a skipped criterion is neither passed nor failed."""
        return self.verdict == "PASS"

    @property
    def failed(self) -> bool:
        """Judged and did not hold."""
        return self.verdict == "FAIL"

    def __repr__(self) -> str:
        got = self.reason if self.verdict == "SKIP" else f"measured {self.value:.5g}"
        return f"{self.verdict} {self.name} {self.limit}: {got}"

    @classmethod
    def of(cls, r: Any) -> CriterionOutcome:
        c = r.criterion
        return cls(c.subject(), float(r.value), c.limit(), r.status, c.metric, c.start, c.end, r.reason)


@dataclass
class Run:
    """What a run leaves: verdict, criteria, figures, counts, log and trace.

    :ivar scenario: the scenario run
    :ivar passed: the verdict: at least one criterion was judged and every judged one held, the
        run produced samples and ended normally (not interrupted, bus not down, the plant exited
        cleanly, no ``failures``). A run that judged nothing (every criterion skipped, or none) has
        not passed, though ``exit_code`` may be 3 or 0 (see ``criteria_counts``)
    :ivar criteria: the scenario's criteria for its controller, one ``CriterionOutcome`` each
    :ivar figures: the per-fault-phase table of the summary and of ``hil report``: per phase
        ``start``, ``end``, ``max_abs_y``, ``rms_y``, ``rms_fault_error``, ``total_variation_u``
    :ivar counts: the counts of the summary: cycles, stepped, overruns, safe_cycles,
        resent_commands, command_faults, skipped_states, frames_sent, frames_received,
        frames_accepted, frames_lost, frames_rejected, ...
    :ivar summary: the run's summary as the log keeps it (``/hil/summary``)
    :ivar text: the printed summary, as ``hil run`` prints it
    :ivar log: the MCAP log written, None without one
    :ivar trace: every cycle as numpy arrays (None when not kept; a firmware run keeps none: its
        log is the plant's)
    :ivar firmware: a firmware run's (``firmware="sil"|"pil"``): the target, the program's exit
        code, its summary line, on PIL ``instructions`` (min, median, max, steps), ``stack_used``,
        ``size`` (flash, RAM)
    :ivar failures: why the run failed whatever its criteria (no samples, no controller, a
        diverging plant, the plant emulator's exit code, a firmware that crashed), each in one line
    """

    scenario: Scenario
    passed: bool
    criteria: list[CriterionOutcome]
    figures: list[dict[str, float]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    text: str = ""
    log: Path | None = None
    trace: RunTrace | None = None
    bus: str = ""
    lockstep: bool = True
    interrupted: bool = False
    bus_down: str | None = None
    plant_code: int = 0
    seconds: float = 0.0
    results: list[Any] = field(default_factory=list, repr=False)  # hil.scenario.criteria.CriterionResult
    firmware: dict[str, Any] | None = None  # a firmware run's: target, exit, report, PIL's cost
    failures: list[str] = field(default_factory=list)  # why it failed whatever its criteria

    @property
    def exit_code(self) -> int:
        """The exit code ``hil run`` would give this run (0, 1, 3, 4, 130)."""
        if self.interrupted:
            return INTERRUPTED
        if self.bus_down:
            return BUS_DOWN
        if self.failures:
            return FAILED
        return criteria_exit_code(self.results)

    @property
    def criteria_counts(self) -> CriteriaCounts:
        """How many criteria were judged, passed, failed and not judged; ``.line()`` is the
        summary's ``6 criteria: 3 judged, 3 passed, 0 failed, 3 not judged``."""
        return CriteriaCounts.of_statuses(c.verdict for c in self.criteria)

    @property
    def all_skipped(self) -> bool:
        """Every criterion was skipped (``hil run`` exits 3)."""
        return self.exit_code == ALL_SKIPPED

    def criterion(self, name: str) -> CriterionOutcome:
        """The criterion whose name (``max_abs_y over [8, 10) s``) or metric is ``name``."""
        for c in self.criteria:
            if name in (c.name, c.metric):
                return c
        raise KeyError(f"no criterion {name!r}; the run has {[c.name for c in self.criteria]}")

    def _trace(self) -> RunTrace:
        if self.trace is None:
            raise UserError("this run kept no trace (trace=False)")
        return self.trace

    def max_abs(self, name: str = "y", start: float | None = None, end: float | None = None) -> Figure:
        """``RunTrace.max_abs`` of this run's trace."""
        return self._trace().max_abs(name, start, end)

    def rms(self, name: str = "y", start: float | None = None, end: float | None = None) -> Figure:
        """``RunTrace.rms`` of this run's trace."""
        return self._trace().rms(name, start, end)

    def time_in(self, mode: str, start: float | None = None, end: float | None = None) -> Figure:
        """``RunTrace.time_in`` of this run's trace."""
        return self._trace().time_in(mode, start, end)

    def never(self, mode: str, start: float | None = None, end: float | None = None) -> Check:
        """``RunTrace.never`` of this run's trace."""
        return self._trace().never(mode, start, end)

    def settles(
        self, within: float, band: float, after: float = 0.0, name: str = "y", end: float | None = None
    ) -> Check:
        """``RunTrace.settles`` of this run's trace."""
        return self._trace().settles(within, band, after, name, end)

    def __repr__(self) -> str:
        failed = [c.name for c in self.criteria if c.failed]
        if self.passed:
            verdict = "passed"
        elif failed:
            verdict = f"FAILED {failed}"
        elif self.failures or self.interrupted or self.bus_down:
            verdict = "FAILED"
        else:
            verdict = "nothing judged"
        log = f", log {self.log}" if self.log else ""
        return f"Run({self.scenario.name}, {self.bus}, {verdict}, {self.criteria_counts.line()}{log})"


def link_spec(bus: Any) -> Any:
    """A ``hil.links.open.LinkSpec`` for a ``--bus`` value (``virtual``, ``udp``, ``auto``,
    ``vcan0``, ``pcan:PCAN_USBBUS1``, ``mavlink``, ...); a spec is returned as is."""
    if not isinstance(bus, str):
        return bus
    from hil.links.can.busopts import add_bus_arguments
    from hil.links.open import link_spec_from_args

    p = argparse.ArgumentParser(add_help=False)
    add_bus_arguments(p, "virtual")
    return link_spec_from_args(p.parse_args(["--bus", bus]))


@contextmanager
def _naming_file(config: Any):
    """An error of the scenario's [plant] model names the file (as ``hil run`` says it)."""
    from firmware_model import ModelError
    from hil.sim.plant import PlantModelError

    try:
        yield
    except (ModelError, PlantModelError) as exc:
        raise UserError(f"{config.path}: [plant]: {exc}") from exc


def _check(config: Any, spec: Any, lockstep: bool, duration: float | None) -> None:
    """The checks ``hil run`` makes before it starts (``hil.cli.common.bus_scenario``)."""
    from hil.nodes.runner import steps_for

    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise UserError(f"--duration must be > 0 s and finite, got {duration:g}")
        if steps_for(config, duration) < 1:
            raise UserError(
                f"--duration {duration:g}: shorter than one sample period (Ts = {config.ts:g} s in {config.path})"
            )
    if lockstep and str(spec).partition(":")[0] != "mavlink":
        config.hil.check_lockstep(config.path)


def _counts(data: dict[str, Any]) -> dict[str, int]:
    timing = {k: v for k, v in data.get("timing", {}).items() if isinstance(v, int)}
    frames = {f"frames_{k}": v for k, v in data.get("frames", {}).items() if isinstance(v, int)}
    from hil.scenario.criteria import rejected_count

    decoder = {k: v for k, v in data.get("frames", {}).items() if k not in ("sent", "received", "babbling_onsets")}
    return {**timing, **frames, "frames_rejected": rejected_count(decoder)}


def execute(
    scenario: Scenario | Any,
    spec: Any,
    lockstep: bool = True,
    duration: float | None = None,
    log: Path | None = None,
    *,
    realtime: bool = False,
    cpu: int | None = None,
    trace: bool = True,
    bus_label: str | None = None,
    firmware: str | None = None,
    quiet: bool = False,
) -> Run:
    """One HIL run as ``hil run`` makes it; raises what ``hil run`` reports as an error.

    ``spec`` is a ``LinkSpec`` (see ``link_spec``). ``trace``: keep every cycle record
    (memory grows with the run; ``hil test`` does without). ``bus_label``: the log's ``bus``
    metadata (default ``spec.describe()``, as ``hil run``). ``firmware``: ``"sil"`` or ``"pil"``,
    the C firmware in the controller's place as ``hil run --firmware`` runs it (``spec`` is
    then unused: the bus is the firmware's SLCAN socket); ``quiet``: the firmware's lines are kept in
    ``Run.firmware`` but not echoed on stderr.
    """
    if firmware is not None:
        return _execute_firmware(Scenario.of(scenario), firmware, lockstep, duration, log, quiet)
    from hil.links.open import preflight
    from hil.log.runlog import close_run_log, logged_run, open_run_log
    from hil.nodes.runner import evaluate_run, run_hil, summarize

    sc = Scenario.of(scenario)
    config = sc.config
    _check(config, spec, lockstep, duration)
    preflight(spec)
    records: list[dict[str, Any]] | None = [] if trace else None
    rec = None
    if log is not None:
        log = Path(log)
        log.parent.mkdir(parents=True, exist_ok=True)
        rec = open_run_log(
            config,
            log,
            run_kind="lockstep" if lockstep else "realtime",
            bus=bus_label or spec.describe(),
            lockstep=str(lockstep),
        )
    start = time.monotonic()
    with _plant_view(sc, spec) as plant_config, _naming_file(config):
        outcome, plant_code = logged_run(
            rec,
            lambda hooks: run_hil(plant_config, spec, lockstep, duration, realtime, cpu, hooks=hooks),
            records.append if records is not None else None,
        )
    seconds = time.monotonic() - start
    results = evaluate_run(config, outcome)
    text, passed, data = summarize(config, outcome, results)
    if rec is not None:
        close_run_log(rec, data)
    failures = list(outcome.failures)
    if plant_code not in (0, -15):  # -15: the plant ended by our SIGTERM after the run
        failures.append(f"the plant emulator exited with code {plant_code}")
    trace = RunTrace.from_records(records, outcome.label, str(log) if log else None) if records is not None else None
    return _loop_run(sc, outcome, results, (text, passed, data), log, str(spec), lockstep, seconds, failures,
                     trace=trace, plant_code=plant_code)  # fmt: skip


def _execute_firmware(
    sc: Scenario, target: str, lockstep: bool, duration: float | None, log: Path | None, quiet: bool = False
) -> Run:
    """``execute`` with the firmware (``hil.firmware.rig``) against hil's plant, as ``hil run
    --firmware`` runs it: the plant's log, criteria and summary."""
    from hil.firmware.program import TARGETS, builtin_name
    from hil.firmware.rig import check_target, firmware_for, with_firmware
    from hil.log.runlog import close_run_log, logged_run, open_run_log
    from hil.nodes.plantrun import evaluate_plant, run_plant_rig, summarize_plant
    from hil.nodes.runner import steps_for

    check_target(target)
    config = sc.config
    _check(config, "firmware", lockstep, duration)
    name = builtin_name(config, TARGETS[target])
    steps = steps_for(config, duration)
    rec = None
    start = time.monotonic()
    with firmware_for(target, name, lockstep, quiet) as fw:
        if log is not None:
            log = Path(log)
            log.parent.mkdir(parents=True, exist_ok=True)
            rec = open_run_log(config, log, run_kind="lockstep" if lockstep else "realtime", bus=fw.describe(),
                               offload=lockstep, lockstep=str(lockstep), node="plant", firmware=target)  # fmt: skip
        with _naming_file(config):
            def rig(hooks: dict[str, Any]) -> Any:
                return run_plant_rig(config, fw.spec, lockstep, steps, hooks=hooks, fault_truth=fw.takes_fault_truth)

            outcome = logged_run(rec, rig, plant=True)
        fw.stop()
    seconds = time.monotonic() - start
    results = evaluate_plant(config, outcome)
    text, passed, data = with_firmware(summarize_plant, fw)(config, outcome, results)
    if rec is not None:
        close_run_log(rec, data)
    failures = list(outcome.failures)
    if (how := fw.failure()) is not None:
        failures.append(f"the firmware {how}")
    return _loop_run(sc, outcome, results, (text, passed, data), log, str(fw.spec), lockstep, seconds, failures,
                     firmware=data["firmware"])  # fmt: skip


def _loop_run(
    sc: Scenario,
    outcome: Any,
    results: Sequence[CriterionResult],
    summarized: tuple[str, bool, dict[str, Any]],
    log: Path | None,
    bus: str,
    lockstep: bool,
    seconds: float,
    failures: list[str],
    **extra: Any,
) -> Run:
    """The ``Run`` of a run in the loop (hil's controller or a firmware against the plant):
    ``summarized`` is the summary's (text, passed, data); it passed only when nothing failed
    and it was neither interrupted nor ended by a bus down."""
    text, passed, data = summarized
    return Run(
        scenario=sc,
        passed=passed and not failures and not outcome.interrupted and not outcome.bus_down,
        criteria=[CriterionOutcome.of(r) for r in results],
        figures=list(data["phases"]),
        counts=_counts(data),
        summary=data,
        text=text,
        log=log,
        bus=bus,
        lockstep=lockstep,
        interrupted=outcome.interrupted,
        bus_down=outcome.bus_down,
        seconds=seconds,
        results=list(results),
        failures=failures,
        **extra,
    )


@contextmanager
def _plant_view(sc: Scenario, spec: Any):
    """The scenario as the plant child must read it: with overrides on a bus where the plant
    is a process of its own (``hil plant FILE``), the changed document in a file of its own."""
    config = sc.config
    if not sc.overrides or spec.in_process:
        yield config
        return
    with tempfile.TemporaryDirectory(prefix="hil-scenario-") as tmp:
        path = Path(tmp) / config.path.name
        path.write_bytes(config.text)
        yield dataclasses.replace(config, path=path)


def run(
    scenario: Scenario | str | Path,
    bus: Any = "virtual",
    lockstep: bool = True,
    duration: float | None = None,
    log: str | Path | None = None,
    *,
    realtime: bool = False,
    cpu: int | None = None,
    trace: bool = True,
    firmware: str | None = None,
) -> Run:
    """Run a scenario in the loop, as ``hil run SCENARIO --bus BUS [--lockstep]`` does.

    The plant emulator runs as a child process (a thread on the in-process virtual bus),
    the controller here; the same checks, criteria and summary as ``hil run``. In lockstep the
    run is deterministic: its u trace is bit-identical to ``hil run --lockstep``'s.

    :param scenario: a ``Scenario``, a scenario file or a built-in name
    :param bus: a ``--bus`` value: ``virtual`` (default), ``auto``, ``udp``, ``vcan0``,
        ``pcan:PCAN_USBBUS1``, ``mavlink``, ...
    :param lockstep: the plant waits for the command answering each state (deterministic);
        False: real time
    :param duration: run length in s (default: the scenario's)
    :param log: write the MCAP log of the run here (default: no log)
    :param realtime: ask for SCHED_FIFO and mlockall, as ``--realtime``
    :param cpu: with ``realtime``: pin the loop to this CPU
    :param trace: keep every cycle as numpy arrays (``Run.trace``)
    :param firmware: ``"sil"`` or ``"pil"``: the C firmware in the controller's place, hil's plant
        against it, as ``hil run --firmware`` (``bus`` unused; the built-in scenarios' parameters)
    :returns: the ``Run``; a failed criterion is ``run.passed == False``, not an exception
    :raises hil.errors.UserError: what ``hil run`` prints as its one-line error (a bad bus,
        duration, scenario, a plant that never got ready, a peer lost)
    """
    spec = link_spec(bus) if firmware is None else None
    return execute(
        Scenario.of(scenario), spec, lockstep, duration, Path(log) if log is not None else None,
        realtime=realtime, cpu=cpu, trace=trace, firmware=firmware,
    )  # fmt: skip


def sim(
    scenario: Scenario | str | Path,
    controller: str | None = None,
    codec: str | None = None,
    log: str | Path | None = None,
) -> Run:
    """Simulate a scenario offline, as ``hil sim`` does (no bus: bus and timing criteria are not
    judged, nor criteria whose window lies beyond ``[run] duration``).

    :param scenario: a ``Scenario``, a scenario file or a built-in name
    :param controller: the controller to run (default: the scenario's)
    :param codec: ``can`` or ``mavlink``: states and commands through that codec (``--codec``)
    :param log: write an MCAP log in the layout of a HIL run
    :returns: a ``Run`` with the criteria as ``hil sim`` judges them and the trace
    """
    from hil.scenario.criteria import evaluate_sim, phase_table, sim_summary
    from hil.sim.simulate import simulate

    sc = Scenario.of(scenario)
    config = sc.config
    name = controller or config.controller
    start = time.monotonic()
    with _naming_file(config):
        if log is not None:
            from hil.log.runlog import open_run_log

            log = Path(log)
            log.parent.mkdir(parents=True, exist_ok=True)
            rec = open_run_log(
                config, log, controller=name, run_kind="sim", bus="none (simulation)", codec=str(codec or False)
            )
            try:
                tr = simulate(config, name, codec=codec, on_cycle=rec.cycle, on_frame=rec.frame if codec else None)
            finally:
                rec.close({"simulation": True, "controller": name})
        else:
            tr = simulate(config, name, codec=codec)
    results = evaluate_sim(config, name, tr)
    counts = CriteriaCounts.of(results)
    phases = [row.__dict__ for row in phase_table(tr, config.fault.phases(config.duration), end=len(tr) * config.ts)]
    passed = counts.passes and len(tr) > 0
    return Run(
        scenario=sc,
        passed=passed,
        criteria=[CriterionOutcome.of(r) for r in results],
        figures=phases,
        counts={"cycles": len(tr), "stepped": len(tr)},
        text=sim_summary(config, tr, results),
        summary={
            "criteria": [r.as_dict() for r in results],
            "criteria_counts": counts.as_dict(),
            "passed": passed,
            "phases": phases,
            "simulation": True,
        },
        log=Path(log) if log is not None else None,
        trace=RunTrace.from_trace(tr, str(log) if log is not None else None),
        bus="none (simulation)",
        seconds=time.monotonic() - start,
        results=list(results),
    )


@dataclass(frozen=True)
class Replay:
    """The outcome of ``replay``: ``ok`` when every cycle (or command frame) is identical.

    :ivar text: the line ``hil replay`` prints (``N/N cycles bit-identical``, or the first difference)
    :ivar cycles: cycles replayed
    :ivar identical: cycles (with ``frames``: commands) identical before the first difference
    """

    ok: bool
    text: str
    cycles: int
    identical: int
    frames: bool
    result: Any = field(repr=False, default=None)

    def __bool__(self) -> bool:
        return self.ok


def replay(log: str | Path, frames: bool = True, overrides: Sequence[str] = ()) -> Replay:
    """Replay a run's log, as ``hil replay LOG [--frames]`` does (one file).

    :param log: the MCAP log of a run (``run(..., log=...)``, ``hil run``, ``hil sim --log``)
    :param frames: replay the whole decision chain from the recorded frames (``--frames``);
        False: the firmware model alone from the cycle records
    :param overrides: ``KEY=VALUE`` changes, as ``--set``
    :raises hil.errors.UserError: an unreadable log, or one that cannot be replayed so
    """
    from hil.diagnose.framereplay import frame_replay
    from hil.diagnose.replay import replay as replay_cycles
    from hil.diagnose.replay import scenario_from_log
    from hil.log.reader import read_log

    path = Path(log)
    contents = read_log(path)
    if frames:
        r = frame_replay(
            contents.cycles, contents.frames, contents.mavlink, contents.attachments, contents.metadata, path,
            overrides, complete=contents.complete, summary=contents.summary,
        )  # fmt: skip
        return Replay(r.ok, r.describe(), r.cycles, r.identical, True, r)
    sc = scenario_from_log(contents.attachments, path, overrides)
    with _naming_file(sc):
        r = replay_cycles(sc, contents.cycles, contents.metadata.get("controller") or None)
    if r.divergence is not None:
        text = f"{r.identical}/{r.cycles} cycles bit-identical, then {r.divergence.describe()}"
    else:
        text = f"{r.identical}/{r.cycles} cycles bit-identical"
    return Replay(r.ok, text, r.cycles, r.identical, False, r)


__all__ = ["OK", "CriteriaCounts", "CriterionOutcome", "Replay", "Run", "execute", "link_spec", "replay", "run", "sim"]
