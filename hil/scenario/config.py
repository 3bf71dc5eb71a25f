"""Scenario files (TOML): load, validate, and turn into plant, fault and controllers.

Every user mistake becomes one ``ConfigError`` line naming the file, the key and what
was expected; nothing half-valid gets through to a run.
"""

from __future__ import annotations

import importlib
import math
import sys
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

from firmware_model import BUILTIN_MODELS, CONTROLLERS, Controller, NominalModel, make_controller
from firmware_model.params import Field, ParamError, non_negative, positive, read_table
from hil.errors import ConfigError
from hil.links.can.profiles import CONFIGS_DIR, DEFAULT_PROFILE, PROFILES
from hil.links.can.timebase import DEFAULT_MODE as BUS_TIMESTAMPS_DEFAULT
from hil.links.can.timebase import MODES as BUS_TIMESTAMPS
from hil.links.checks.babble import BabbleSettings
from hil.links.checks.e2e import E2ESettings
from hil.links.checks.plausibility import RATE_KEYS, PlausibilitySettings
from hil.nodes.options import PLANT_STARTS, ControllerOptions, PlantOptions
from hil.scenario.faults import FaultProfile, profile_from_table
from hil.sim.realism import Realism

if TYPE_CHECKING:
    from hil.links.can.dbcmap import DbcMapping
    from hil.links.can.layout import FrameIds

#: Computed from the trace over a window ``[start, end)`` that every criterion must give.
TRACE_METRICS = (
    "max_abs_y",
    "rms_y",
    "max_abs_x2",
    "max_abs_fault_error",
    "rms_fault_error",
    "total_variation_u",
)
#: Figures of the loop and the bus, so only a HIL run has them; the window is optional
#: (default: the whole run) and taken over the cycle records (s for the last two).
CYCLE_METRICS = ("safe_cycles", "wake_lateness_p99", "max_state_age")
#: Counts of the whole run (the node and the decoder keep no per-cycle record of them): no window.
COUNT_METRICS = ("overruns", "lost_frames", "rejected_frames")
RUN_METRICS = CYCLE_METRICS + COUNT_METRICS
METRICS = TRACE_METRICS + RUN_METRICS

# Sizes a scenario may ask for: beyond them a run would hang or exhaust memory, so they are
# refused before it starts, one line naming the key, the value and the limit. (The RBF
# centres' limit is the firmware's, firmware_model.rbf.MAX_CENTRES; a sweep's number of
# runs is hil.campaign.grid.MAX_RUNS.)
#: Samples of a run, duration / ts. ``hil sim`` keeps every sample in memory (~600 B each
#: while the trace is built) and steps ~40 us a sample: 10 M samples are ~6 GB and ~7 min.
#: That admits a day at Ts = 0.01 s (8.64 M), the longest recording a scenario's own duration
#: plausibly asks for; ``hil control`` without --duration runs until stopped, unbounded.
MAX_SAMPLES = 10_000_000
#: RK4 steps of the plant per sample (10 is the paper's), ~2.3 us each: 10000 already cost
#: 23 ms of integration per sample, more than most sample periods, so a plant emulator
#: could not keep real time with more.
MAX_SUBSTEPS = 10_000
#: RK4 steps of a whole run, samples x substeps: at ~2.3 us a step 1e9 is ~40 min of plant
#: integration, the most an offline run should take before it is a mistake.
MAX_PLANT_STEPS = 1_000_000_000

_RUN_FIELDS = {
    "duration": Field("float", positive, "a duration in s > 0"),
    "ts": Field("float", positive, "a sample period in s > 0"),
    "substeps": Field(
        "int", lambda v: 1 <= v <= MAX_SUBSTEPS, f"a whole number from 1 to {MAX_SUBSTEPS} (MAX_SUBSTEPS)", default=10
    ),
    "x0": Field("vector", None, "a list of 2 numbers [x1, x2]", length=2),
    "controller": Field("str", lambda v: v in CONTROLLERS, f"one of {', '.join(CONTROLLERS)}"),
}
_PLANT_FIELDS = {
    "model": Field("str", None, "a built-in model name or 'module:attribute'", default=""),
    "g": Field("str", None, "'module:function' computing G(x1, x2)", default=""),
    "q": Field("str", None, "'module:function' computing Q(x1, x2)", default=""),
    "realism": Field("table", None, "a table of plant-realism settings (hil.sim.realism)", default=None),
}
_NON_NEGATIVE = "a number >= 0"
# [plant.realism]: how the true plant, its actuator and its sensor differ from the ideal.
_REALISM_FIELDS = {
    "model": Field("str", None, "a built-in model name or 'module:attribute' (the true plant)", default=""),
    "input_gain": Field("float", positive, "a factor > 0 on Q (1: nominal)", default=Realism.input_gain),
    "g_scale": Field("float", None, "a factor on G (1: nominal)", default=Realism.g_scale),
    "noise_std": Field("float", non_negative, _NON_NEGATIVE, default=0.0),
    "noise_std_x1": Field("optional_float", non_negative, f"{_NON_NEGATIVE} (default noise_std)", default=None),
    "noise_std_x2": Field("optional_float", non_negative, f"{_NON_NEGATIVE} (default noise_std)", default=None),
    "seed": Field("int", lambda v: v >= 0, "a whole number >= 0", default=Realism.seed),
    "delay": Field("int", lambda v: 0 <= v <= 1000, "a whole number of samples 0..1000", default=Realism.delay),
    "u_limit": Field("optional_float", positive, "a command limit |u| > 0", default=Realism.u_limit),
    "du_limit": Field("optional_float", positive, "a rate limit |du/dt| > 0, per second", default=Realism.du_limit),
}
_CRITERION_FIELDS = {
    "metric": Field("str", lambda v: v in METRICS, f"one of {', '.join(METRICS)}"),
    "start": Field("optional_float", lambda v: v >= 0, "a time in s >= 0", default=None),
    "end": Field("optional_float", positive, "a time in s > start", default=None),
    "max": Field("optional_float", None, "a number", default=None),
    "min": Field("optional_float", None, "a number", default=None),
    "controller": Field("str", lambda v: v in CONTROLLERS, f"one of {', '.join(CONTROLLERS)}", default=""),
}
_E2E_FIELDS = {
    "max_delta": Field("int", lambda v: 1 <= v <= 14, "a whole number 1..14", default=E2ESettings.max_delta),
    "max_delta_lockstep": Field(
        "int", lambda v: 1 <= v <= 14, "a whole number 1..14", default=E2ESettings.max_delta_lockstep
    ),
    "sync_frames": Field("int", lambda v: v >= 1, "a whole number >= 1", default=E2ESettings.sync_frames),
}
_RANGE = "a list [low, high] of numbers, low < high"
_PLAUSIBILITY_FIELDS = {
    "x1": Field("vector", None, _RANGE, default=PlausibilitySettings.x1, length=2),
    "x2": Field("vector", None, _RANGE, default=PlausibilitySettings.x2, length=2),
    "dx1_rate": Field("float", positive, "a rate of change per s > 0", default=PlausibilitySettings.dx1_rate),
    "dx2_rate": Field("float", positive, "a rate of change per s > 0", default=PlausibilitySettings.dx2_rate),
    "u": Field("vector", None, _RANGE, default=PlausibilitySettings.u, length=2),
    "du_rate": Field("float", positive, "a rate of change per s > 0", default=PlausibilitySettings.du_rate),
    "max_skipped_cycles": Field(
        "int", lambda v: v >= 0, "a whole number >= 0", default=PlausibilitySettings.max_skipped_cycles
    ),
}
_BABBLING_FIELDS = {
    "window": Field("int", lambda v: v >= 1, "a whole number >= 1", default=BabbleSettings.window),
    "factor": Field("float", lambda v: v >= 1.0, "a number >= 1", default=BabbleSettings.factor),
}
_ID_KEYS = ("plant_state", "actuator_command", "fault_truth", "controller_status")
_SECTIONS = ("run", "plant", "fault", "controller", "criteria", "hil", "mavlink")


@dataclass(frozen=True)
class HilSettings:
    """The ``[hil]`` table: watchdogs, lockstep recovery and CAN ids of the bridge."""

    # A node's defaults are written with its options (hil.nodes.options), here taken by name.
    max_state_age: float | None = ControllerOptions.max_state_age
    recover_cycles: int = ControllerOptions.recover_cycles
    command_timeout: float | None = PlantOptions.command_timeout
    safe_command: float = ControllerOptions.safe_command
    start_timeout: float = ControllerOptions.start_timeout
    ready_timeout: float = 120.0
    plant_clock_ppm: float = PlantOptions.plant_clock_ppm  # the plant emulator's clock error (real time), for testing
    peer_timeout: float = ControllerOptions.peer_timeout
    bus_down_timeout: float = ControllerOptions.bus_down_timeout  # s with nothing sent or received before a run gives up
    bus_timestamps: str = BUS_TIMESTAMPS_DEFAULT  # CAN arrivals: "auto", "host" (read time), "bus" (hil.links.can.timebase)
    resend_interval: float = PlantOptions.resend_interval
    plant_start: str = PlantOptions.plant_start  # real time: "wait" for the controller, or "immediate"
    max_resends: int = PlantOptions.max_resends
    e2e_profile: str = DEFAULT_PROFILE
    ids: Mapping[str, int] = field(default_factory=dict)
    e2e: E2ESettings = field(default_factory=E2ESettings)
    plausibility: PlausibilitySettings = field(default_factory=PlausibilitySettings)
    babbling: BabbleSettings = field(default_factory=BabbleSettings)
    dbc: DbcMapping | None = None  # [hil.dbc]: a user DBC replaces the profile's

    @property
    def dbc_path(self) -> Path:
        """The DBC file of the frame layout (the user's, else ``e2e_profile``'s): attached to the log."""
        return self.dbc.file if self.dbc is not None else PROFILES[self.e2e_profile]

    @property
    def layout(self) -> Path | DbcMapping:
        """What ``hil.links.can.codec.frame_layout`` (and so ``Encoder``, ``Decoder``, ``CanPort``) reads."""
        return self.dbc if self.dbc is not None else PROFILES[self.e2e_profile]

    def frame_ids(self) -> FrameIds:
        """The CAN ids of the frames: the user DBC's, else the profile's moved by ``[hil.ids]``."""
        from hil.links.can.codec import frame_layout
        from hil.links.can.layout import FrameIds

        return frame_layout(self.dbc).ids if self.dbc is not None else FrameIds(**self.ids)

    def check_lockstep(self, path: Path) -> None:
        """Raise ``ConfigError`` when the frame layout cannot run in lockstep (hil.links.can.dbcmap)."""
        from hil.links.can.codec import frame_layout

        problem = frame_layout(self.layout).lockstep_problem
        if problem:
            raise ConfigError(path, "[hil.dbc] e2e", problem)


# Defaults come from HilSettings: the one place they are written.
_HIL_FIELDS = {
    "max_state_age": Field("optional_float", positive, "a time in s > 0 (default 3 Ts)", default=HilSettings.max_state_age),
    "recover_cycles": Field("int", lambda v: v >= 1, "a whole number >= 1", default=HilSettings.recover_cycles),
    "command_timeout": Field("optional_float", positive, "a time in s > 0 (default 3 Ts)", default=HilSettings.command_timeout),
    "safe_command": Field("float", None, "a number", default=HilSettings.safe_command),
    "start_timeout": Field("float", positive, "a time in s > 0", default=HilSettings.start_timeout),
    "ready_timeout": Field("float", positive, "a time in s > 0", default=HilSettings.ready_timeout),
    "plant_clock_ppm": Field(
        "float", lambda v: abs(v) <= 10_000, "a clock error in ppm, -10000..10000", default=HilSettings.plant_clock_ppm
    ),
    "peer_timeout": Field("float", positive, "a time in s > 0", default=HilSettings.peer_timeout),
    "bus_down_timeout": Field("float", positive, "a time in s > 0", default=HilSettings.bus_down_timeout),
    "bus_timestamps": Field(
        "str", lambda v: v in BUS_TIMESTAMPS, f"one of {', '.join(BUS_TIMESTAMPS)}", default=HilSettings.bus_timestamps
    ),
    "resend_interval": Field("float", positive, "a time in s > 0", default=HilSettings.resend_interval),
    "plant_start": Field(
        "str", lambda v: v in PLANT_STARTS, f"one of {', '.join(PLANT_STARTS)}", default=HilSettings.plant_start
    ),
    "max_resends": Field("int", lambda v: v >= 1, "a whole number >= 1", default=HilSettings.max_resends),
    "e2e_profile": Field(
        "str", lambda v: v in PROFILES, f"one of {', '.join(PROFILES)}", default=HilSettings.e2e_profile
    ),
    "ids": Field("table", None, "a table of CAN ids", default=None),
    "e2e": Field("table", None, "a table of counter settings", default=None),
    "plausibility": Field("table", None, "a table of limits", default=None),
    "babbling": Field("table", None, "a table of babbling-detection settings", default=None),
    "dbc": Field("table", None, "a table mapping the loop's values onto a DBC (hil.links.can.dbcmap)", default=None),
}


@dataclass(frozen=True)
class Criterion:
    """A pass criterion: ``metric`` over ``[start, end)`` must be <= max and/or >= min.

    ``start``/``end`` are None only for run metrics: from the first / to the last cycle.
    """

    metric: str
    start: float | None
    end: float | None
    max: float | None = None
    min: float | None = None
    controller: str = ""

    def subject(self) -> str:
        """What is measured, e.g. ``max_abs_y over [18, 20) s`` or ``overruns``."""
        if self.start is None and self.end is None:
            return self.metric
        start = f"{self.start:g}" if self.start is not None else "0"
        end = f"{self.end:g}" if self.end is not None else "end"
        return f"{self.metric} over [{start}, {end}) s"

    def limit(self) -> str:
        """The bounds, e.g. ``<= 0.05`` or ``<= 1 and >= 0``."""
        bounds = []
        if self.max is not None:
            bounds.append(f"<= {self.max:g}")
        if self.min is not None:
            bounds.append(f">= {self.min:g}")
        return " and ".join(bounds)

    def describe(self) -> str:
        return f"{self.subject()} {self.limit()}"


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: what plant, which fault, which controllers, what counts as a pass."""

    path: Path
    text: bytes
    duration: float
    ts: float
    substeps: int
    x0: tuple[float, float]
    controller: str
    model_spec: str
    model: NominalModel
    fault: FaultProfile
    controller_tables: Mapping[str, Mapping[str, Any]]
    criteria: tuple[Criterion, ...] = field(default_factory=tuple)
    hil: HilSettings = field(default_factory=HilSettings)
    mavlink: Any = None  # hil.links.mavlink.codec.MavlinkSettings of a [mavlink] table; None: defaults
    realism: Realism = field(default_factory=Realism)  # [plant.realism]; default: the ideal plant

    @property
    def n_samples(self) -> int:
        return round(self.duration / self.ts)

    def build_controller(self, name: str | None = None) -> Controller:
        name = name or self.controller
        if name not in self.controller_tables:
            raise ConfigError(
                self.path, f"[controller.{name}]", f"no parameters for controller '{name}' in this file"
            )
        return make_controller(name, self.controller_tables[name], self.ts, self.model)

    def criteria_for(self, controller: str) -> tuple[Criterion, ...]:
        return tuple(c for c in self.criteria if c.controller in ("", controller))


def _section(path: Path, doc: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    value = doc.get(name)
    if value is None:
        raise ConfigError(path, f"[{name}]", "missing section")
    if not isinstance(value, Mapping):
        raise ConfigError(path, f"[{name}]", f"expected a table, got {value!r}")
    return value


def _checked(path: Path, where: str, fn: Callable[[], Any]) -> Any:
    try:
        return fn()
    except ParamError as exc:
        raise ConfigError(path, where, str(exc)) from None


def resolve_object(spec: str, search_dir: Path | None = None) -> Any:
    """Import ``'package.module:attribute'``; raise ``ValueError`` with the reason.

    A module the normal import does not find is looked for in ``search_dir`` too (the
    scenario file's directory), so a model kept next to its scenario needs no PYTHONPATH.
    """
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"expected 'module:attribute', got {spec!r}")
    try:
        module = _import(module_name, search_dir)
    except ImportError as exc:
        raise ValueError(f"cannot import module '{module_name}' ({exc})") from None
    except Exception as exc:  # the user's module fails while importing: syntax error, its own raise
        raise ValueError(f"cannot import module '{module_name}' ({type(exc).__name__}: {exc})") from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ValueError(f"module '{module_name}' has no attribute '{attr}'") from None


def _import(name: str, search_dir: Path | None) -> ModuleType:
    """``import name``; if that module itself is missing (not one it imports), from ``search_dir``.

    The directory is on ``sys.path`` for this import only, at its end: it adds the user's
    modules without shadowing installed ones, and one scenario's directory never serves a
    later scenario's path lookups (``hil test`` and ``hil sim`` load several). The module
    stays imported, under its name: two directories' models need two module names. A module
    of that directory imported only later (inside a function) is not found, so import the
    neighbours at the top of the file.
    """
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        itself = name == missing or name.startswith(missing + ".")
        if search_dir is None or not itself or str(search_dir) in sys.path:
            raise
    entry = str(search_dir)
    sys.path.append(entry)
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(entry)


def _resolve_model(
    path: Path, plant: Mapping[str, Any], search_dir: Path | None
) -> tuple[str, NominalModel]:
    v = _checked(path, "[plant]", lambda: read_table(plant, _PLANT_FIELDS))
    model, g, q = v["model"], v["g"], v["q"]
    if model and (g or q):
        raise ConfigError(path, "[plant]", "give either 'model' or both 'g' and 'q', not both")
    try:
        if model:
            return model, _model_named(model, search_dir)
        if g and q:
            G, Q = resolve_object(g, search_dir), resolve_object(q, search_dir)
            if not (callable(G) and callable(Q)):
                raise ValueError("'g' and 'q' must name callables taking (x1, x2)")
            return f"g={g};q={q}", NominalModel("custom", G, Q)
    except ValueError as exc:
        raise ConfigError(path, "[plant] model", str(exc)) from None
    raise ConfigError(path, "[plant]", "missing value: expected 'model' or both 'g' and 'q'")


def _model_named(model: str, search_dir: Path | None) -> NominalModel:
    """A built-in model or the ``NominalModel`` (or factory of one) ``'module:attribute'`` names."""
    if model in BUILTIN_MODELS:
        return BUILTIN_MODELS[model]
    if ":" not in model:
        raise ValueError(f"unknown model {model!r}; built-in models: {', '.join(BUILTIN_MODELS)}")
    obj = resolve_object(model, search_dir)
    if not isinstance(obj, NominalModel) and callable(obj):
        try:
            obj = obj()
        except Exception as exc:
            raise ValueError(f"calling {model}() raised {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, NominalModel):
        raise ValueError(f"{model!r} is not a firmware_model.NominalModel nor a factory of one")
    return obj


def _realism(path: Path, plant: Mapping[str, Any], search_dir: Path | None) -> Realism:
    """The ``[plant.realism]`` table (absent: the ideal plant); ``model`` resolved as ``[plant] model``."""
    table = plant.get("realism")
    if table is None:
        return Realism()
    where = "[plant.realism]"
    if not isinstance(table, Mapping):
        raise ConfigError(path, where, f"expected a table, got {table!r}")
    v = _checked(path, where, lambda: read_table(table, _REALISM_FIELDS))
    model = None
    if v["model"]:
        try:
            model = _model_named(v["model"], search_dir)
        except ValueError as exc:
            raise ConfigError(path, f"{where} model", str(exc)) from None
    std = v.pop("noise_std")
    for key in ("noise_std_x1", "noise_std_x2"):
        if v[key] is None:
            v[key] = std
    return Realism(model_spec=v.pop("model"), model=model, **v)


def _criterion(path: Path, where: str, item: Mapping[str, Any]) -> Criterion:
    c = _checked(path, where, lambda: read_table(item, _CRITERION_FIELDS))
    if c["max"] is None and c["min"] is None:
        raise ConfigError(path, where, "missing value: give 'max' and/or 'min'")
    for key in ("start", "end"):
        if c[key] is not None and c["metric"] in COUNT_METRICS:
            raise ConfigError(
                path, f"{where} {key}", f"{c['metric']} counts the whole run: it takes no '{key}'"
            )
        if c[key] is None and c["metric"] in TRACE_METRICS:
            expected = _CRITERION_FIELDS[key].expected
            raise ConfigError(path, where, str(ParamError(key, expected, problem="missing")))
    if c["start"] is not None and c["end"] is not None and c["end"] <= c["start"]:
        raise ConfigError(path, f"{where} end", f"expected a time > start ({c['start']}), got {c['end']}")
    return Criterion(**c)


def _hil_settings(path: Path, table: Any, ts: float | None = None) -> HilSettings:
    if not isinstance(table, Mapping):
        raise ConfigError(path, "[hil]", f"expected a table, got {table!r}")
    v = _checked(path, "[hil]", lambda: read_table(table, _HIL_FIELDS))
    ids = v.pop("ids") or {}
    for key, value in ids.items():
        if key not in _ID_KEYS:
            raise ConfigError(
                path, f"[hil.ids] {key}", f"unknown frame; expected one of {', '.join(_ID_KEYS)}"
            )
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0x7FF:
            raise ConfigError(path, f"[hil.ids] {key}", f"expected a standard CAN id 0..0x7FF, got {value!r}")
    try:
        from hil.links.can.layout import FrameIds

        FrameIds(**ids)
    except ValueError as exc:
        raise ConfigError(path, "[hil.ids]", str(exc)) from None
    e2e = _subtable(path, "e2e", v.pop("e2e"), _E2E_FIELDS, E2ESettings)
    _refuse_per_sample(path, v["plausibility"], ts)
    plausibility = _subtable(
        path, "plausibility", v.pop("plausibility"), _PLAUSIBILITY_FIELDS, PlausibilitySettings
    )
    babbling = _subtable(path, "babbling", v.pop("babbling"), _BABBLING_FIELDS, BabbleSettings)
    dbc = _user_dbc(path, table, v.pop("dbc"), v["safe_command"])
    _check_representable(path, plausibility, v["e2e_profile"], dbc)
    return HilSettings(ids=dict(ids), e2e=e2e, plausibility=plausibility, babbling=babbling, dbc=dbc, **v)


def _user_dbc(
    path: Path, hil: Mapping[str, Any], table: Mapping[str, Any] | None, safe_command: float
) -> DbcMapping | None:
    """The ``[hil.dbc]`` mapping, every name checked against the DBC (``hil.links.can.dbcmap``);
    ``safe_command`` tells safe commands of a layout without a safe flag."""
    if table is None:
        return None
    for key, why in (("e2e_profile", "its protection"), ("ids", "its ids")):
        if key in hil:
            raise ConfigError(path, f"[hil] {key}", f"not with [hil.dbc]: the user DBC gives {why}")
    from hil.links.can.dbcmap import MappingError, mapping_from_table

    try:
        return mapping_from_table(path.resolve().parent, table, safe_command)
    except MappingError as exc:
        raise ConfigError(path, f"[hil.dbc] {exc.key}", str(exc)) from None


def _refuse_per_sample(path: Path, table: Any, ts: float | None) -> None:
    """The per-sample change limits of before (dx1, dx2, du) are refused, with what to write:
    the same limit per second (``hil.links.checks.plausibility.RATE_KEYS``)."""
    if not isinstance(table, Mapping):
        return  # read_table says what is wrong
    for old, new in RATE_KEYS.items():
        if old not in table:
            continue
        value = table[old]
        known = isinstance(value, (int, float)) and not isinstance(value, bool) and ts is not None
        write = f"{new} = {value / ts:g}" if known else f"{new} = {old} / ts"  # type: ignore[operator]
        at = f" at ts = {ts:g}" if ts is not None else ""
        raise ConfigError(
            path,
            f"[hil.plausibility] {old}",
            f"a change per sample is no longer read; write {write} (per second: {old} / ts{at})",
        )


def _check_representable(
    path: Path, plausibility: PlausibilitySettings, profile: str, dbc: DbcMapping | None
) -> None:
    """Refuse limits beyond what the layout's frames can carry.

    A value beyond a signal's range is sent saturated at its edge, so a wider limit could
    never refuse it: such a limit is an error, not clipped, so the file says what is checked.
    """
    from hil.links.can.codec import frame_layout

    layout = frame_layout(dbc if dbc is not None else PROFILES[profile])
    source = f"{dbc.file.name}" if dbc is not None else f"e2e_profile '{profile}'"
    for key, signal in (("x1", layout.x1), ("x2", layout.x2), ("u", layout.u)):
        low, high = getattr(plausibility, key)
        if low < signal.low or high > signal.high:
            span = (
                f"+-{signal.high:g}" if signal.low == -signal.high else f"[{signal.low:g}, {signal.high:g}]"
            )
            raise ConfigError(
                path,
                f"[hil.plausibility] {key}",
                f"[{low:g}, {high:g}] exceeds {span}, the range of {signal.name} in "
                f"{source} (a saturated value would pass the limit)",
            )


def _subtable(path: Path, name: str, table: Any, fields: Mapping[str, Field], cls: Callable[..., Any]) -> Any:
    """A ``[hil.NAME]`` table read against ``fields`` into ``cls`` (whose checks also apply)."""
    where = f"[hil.{name}]"
    values = _checked(path, where, lambda: read_table(table or {}, fields))
    try:
        return cls(**values)
    except ValueError as exc:
        raise ConfigError(path, where, str(exc)) from None


def builtin_scenarios() -> dict[str, Path]:
    """Name -> file of the scenarios shipped with the package (the paper's), sorted by name."""
    return {p.stem: p for p in sorted(CONFIGS_DIR.glob("*.toml"))}


def scenario_description(path: Path) -> str:
    """The first comment line of a scenario file, without its ``#``: what ``hil scenarios`` shows."""
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
    return ""


def scenario_file(config: str | Path) -> Path:
    """The file a CONFIG argument names: an existing path as given (it always wins), else the
    built-in scenario of that bare name (``paper_sec5_2`` or ``paper_sec5_2.toml``), else the
    path as given, which ``load_scenario`` refuses naming it."""
    path = Path(config)
    if path.exists() or str(config) != path.name:  # a path with a directory is never a name
        return path
    return builtin_scenarios().get(path.name.removesuffix(".toml"), path)


def load_scenario(config: str | Path) -> Scenario:
    """Read and validate a scenario file or built-in scenario; raise ``ConfigError`` on any problem."""
    path = scenario_file(config)
    try:
        text = path.read_bytes()
    except OSError as exc:
        known = ""
        if isinstance(exc, FileNotFoundError):
            known = f"; built-in scenarios: {', '.join(builtin_scenarios())} (hil scenarios)"
        raise ConfigError(path, "", f"cannot read file ({exc.strerror or exc}){known}") from None
    try:
        doc = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(path, "", f"not valid TOML ({exc})") from None
    # The file's own directory serves 'module:attribute' models; absolute, so that the entry
    # put on sys.path does not depend on the working directory.
    return scenario_from_dict(path, doc, text, model_dir=path.parent.absolute())


def check_run_size(path: Path, duration: float, ts: float, substeps: int, key: str = "[run] duration") -> None:
    """Refuse a run of more than ``MAX_SAMPLES`` samples or ``MAX_PLANT_STEPS`` plant steps.

    ``key`` names what gave the duration (a command's ``--duration`` may pass its own).
    """
    samples = duration / ts
    if not math.isfinite(samples) or round(samples) > MAX_SAMPLES:
        count = f"{samples:.3g} samples" if math.isfinite(samples) else "a number of samples that overflows"
        raise ConfigError(
            path,
            key,
            f"{duration!r} s is too long for ts = {ts!r} s ({count}); the limit is {MAX_SAMPLES} "
            f"samples (MAX_SAMPLES: a simulation keeps every sample in memory)",
        )
    steps = round(samples) * substeps
    if steps > MAX_PLANT_STEPS:
        raise ConfigError(
            path,
            "[run] substeps",
            f"{substeps} x {round(samples)} samples is {steps:.3g} plant steps; the limit is "
            f"{MAX_PLANT_STEPS:.0e} (MAX_PLANT_STEPS: ~40 min of integration)",
        )


def scenario_from_dict(
    path: Path, doc: Mapping[str, Any], text: bytes = b"", model_dir: Path | None = None
) -> Scenario:
    """Validate a parsed scenario; ``model_dir`` is where a model not importable as is is looked for."""
    for name in doc:
        if name not in _SECTIONS:
            raise ConfigError(path, f"[{name}]", f"unknown section; expected one of {', '.join(_SECTIONS)}")
    run = _checked(path, "[run]", lambda: read_table(_section(path, doc, "run"), _RUN_FIELDS))
    if run["ts"] > run["duration"]:
        raise ConfigError(path, "[run] ts", f"sample period {run['ts']} exceeds duration {run['duration']}")
    check_run_size(path, run["duration"], run["ts"], run["substeps"])
    model_spec, model = _resolve_model(path, _section(path, doc, "plant"), model_dir)
    realism = _realism(path, _section(path, doc, "plant"), model_dir)
    fault = _checked(path, "[fault]", lambda: profile_from_table(_section(path, doc, "fault")))
    tables = _section(path, doc, "controller")
    for name, table in tables.items():
        if name not in CONTROLLERS:
            raise ConfigError(path, f"[controller.{name}]", f"unknown controller; expected {CONTROLLERS}")
        if not isinstance(table, Mapping):
            raise ConfigError(path, f"[controller.{name}]", f"expected a table, got {table!r}")
        build = lambda n=name, t=table: make_controller(n, t, run["ts"], model)  # noqa: E731
        _checked(path, f"[controller.{name}]", build)
    if run["controller"] not in tables:
        raise ConfigError(
            path, "[run] controller", f"'{run['controller']}' has no [controller.{run['controller']}] table"
        )
    raw_criteria = doc.get("criteria", [])
    if not isinstance(raw_criteria, list):
        raise ConfigError(path, "[[criteria]]", "expected an array of tables [[criteria]]")
    criteria = []
    for i, item in enumerate(raw_criteria):
        where = f"[[criteria]] #{i + 1}"
        if not isinstance(item, Mapping):
            raise ConfigError(path, where, f"expected a table, got {item!r}")
        criteria.append(_criterion(path, where, item))
    mavlink = None
    if "mavlink" in doc:
        from hil.links.mavlink.codec import MavlinkSettings  # pymavlink only for scenarios that use it

        table = doc["mavlink"]
        if not isinstance(table, Mapping):
            raise ConfigError(path, "[mavlink]", f"expected a table, got {table!r}")
        try:
            mavlink = MavlinkSettings.from_table(table, path.parent)
        except ValueError as exc:
            raise ConfigError(path, "[mavlink]", str(exc)) from None
    return Scenario(
        realism=realism,
        mavlink=mavlink,
        hil=_hil_settings(path, doc.get("hil", {}), run["ts"]),
        path=path,
        text=text,
        duration=run["duration"],
        ts=run["ts"],
        substeps=run["substeps"],
        x0=run["x0"],
        controller=run["controller"],
        model_spec=model_spec,
        model=model,
        fault=fault,
        controller_tables=dict(tables),
        criteria=tuple(criteria),
    )
