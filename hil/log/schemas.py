"""The channels of a run's log and their JSON Schemas (draft 2020-12): topics, schema names,
the fields of each record (``*_FIELDS``: name -> (JSON type, description)), the fields every
record has (``REQUIRED``), the event levels, and the attachments. ``hil.log.recorder`` writes
them (and re-exports these names), ``hil.log.reader`` and ``hil.live`` read them.
"""

from __future__ import annotations

import json
from typing import Any, Final

__all__ = [
    "CAN_FRAME_FIELDS",
    "CONFIG_ATTACHMENT",
    "CYCLE_FIELDS",
    "DBC_ATTACHMENT",
    "DEFAULT_EVENT_LEVEL",
    "EVENT_FIELDS",
    "EVENT_LEVELS",
    "FAULT_TRUTH_FIELDS",
    "FOXGLOVE_LOG_SCHEMA",
    "HEALTH_FIELDS",
    "LEGACY_SCHEMA_NAMES",
    "LOG_LEVELS",
    "MAVLINK_FRAME_FIELDS",
    "PLANT_STEP_FIELDS",
    "REQUIRED",
    "SCHEMA_NAMES",
    "TOPICS",
    "TOPIC_CYCLE",
    "TOPIC_EVENTS",
    "TOPIC_FAULT_TRUTH",
    "TOPIC_FRAMES",
    "TOPIC_HEALTH",
    "TOPIC_MAVLINK",
    "TOPIC_PLANT_STEP",
    "TOPIC_SUMMARY",
    "schema_bytes",
    "schema_of",
]


TOPIC_FRAMES: Final = "/can/frames"
TOPIC_MAVLINK: Final = "/mavlink/frames"
TOPIC_CYCLE: Final = "/hil/cycle"
TOPIC_FAULT_TRUTH: Final = "/hil/fault_truth"
TOPIC_EVENTS: Final = "/hil/events"
TOPIC_SUMMARY: Final = "/hil/summary"
TOPIC_HEALTH: Final = "/hil/health"
TOPIC_PLANT_STEP: Final = "/hil/plant_step"

# The attachments of a run's log: what a replay rebuilds the run from.
CONFIG_ATTACHMENT: Final = "config.toml"  # the scenario file, as it was read
DBC_ATTACHMENT: Final = "hil.dbc"  # the DBC of the run's frame layout, whichever file that is
TOPICS: Final = (
    TOPIC_FRAMES, TOPIC_MAVLINK, TOPIC_CYCLE, TOPIC_FAULT_TRUTH, TOPIC_EVENTS, TOPIC_SUMMARY, TOPIC_HEALTH,
    TOPIC_PLANT_STEP,
)  # fmt: skip

SCHEMA_NAMES: Final = {
    TOPIC_FRAMES: "hil.CanFrame",
    TOPIC_MAVLINK: "hil.MavlinkFrame",
    TOPIC_CYCLE: "hil.Cycle",
    TOPIC_FAULT_TRUTH: "hil.FaultTruth",
    TOPIC_EVENTS: "foxglove.Log",
    TOPIC_SUMMARY: "hil.Summary",
    TOPIC_HEALTH: "hil.Health",
    TOPIC_PLANT_STEP: "hil.PlantStep",
}
"""Schema name of each topic; the reader skips messages whose schema name differs (and
takes ``LEGACY_SCHEMA_NAMES`` of older logs)."""
LEGACY_SCHEMA_NAMES: Final = {TOPIC_EVENTS: "hil.Event"}
"""Schema names older logs used for a topic: their events predate ``foxglove.Log``."""

_ABSENT: Final = "; absent if none"
_NON_FINITE: Final = "; absent if none or not finite (JSON has no NaN/inf)"
_T: Final = (
    "number",
    "run time, s: of the cycle the record belongs to (the latest cycle before it; 0 before the "
    "first). Lockstep and simulated logs: logTime = log start + t",
)
_WALL: Final = ("number", "wall clock (UNIX time) at the record, s")
# What both transports' frame records say alike.
_KIND: Final = ("string", "value kind (plant_state, actuator_command, ...); absent if unknown")
_REJECT: Final = ("string", "why the receiver refused it; absent if accepted or sent")
_MONO: Final = (
    "number",
    "the node's monotonic clock when its port read (rx) or sent (tx) it, s: which cycle's "
    "decision it entered (hil replay --frames)",
)

# Field name -> (JSON type, description). Foxglove's JSON-schema parser accepts only a
# single type string per field (a ["number", "null"] union makes it reject the schema),
# so a field that may have no value is left out of the record and says so in its
# description; ``REQUIRED`` lists the fields every record of a topic has.
CAN_FRAME_FIELDS: Final = {
    "t": _T,
    "wall_time": ("number", "wall clock (UNIX time) of the frame: the kernel's receive time, or when sent, s"),
    "id": ("integer", "11-bit CAN identifier"),
    "dlc": ("integer", "data length code"),
    "data": ("string", "payload as lowercase hex"),
    "direction": ("string", "rx (seen on the bus) or tx (sent by the bridge)"),
    "kind": _KIND,
    "reject": _REJECT,
    "extended": ("boolean", "29-bit identifier (else 11-bit)"),
    "mono": _MONO,
    "arrival": (
        "number",
        "rx: the monotonic arrival time the port's checks used (kernel timestamp when sane), s",
    ),
    "detail": (
        "string",
        "rx, refused as implausible: the signal, its value, its change over the samples between "
        "and the limit it broke" + _ABSENT,
    ),
}
MAVLINK_FRAME_FIELDS: Final = {
    "t": _T,
    "wall_time": ("number", "wall clock (UNIX time) the packet was read or written, s"),
    "msgid": ("integer", "MAVLink message id; absent for bytes that are no packet"),
    "name": ("string", "MAVLink message name (HIL_STATE_QUATERNION, ...)" + _ABSENT),
    "sysid": ("integer", "system id of the sender" + _ABSENT),
    "compid": ("integer", "component id of the sender" + _ABSENT),
    "data": ("string", "the whole packet (header, payload, checksum, signature) as lowercase hex"),
    "direction": ("string", "rx (received) or tx (sent by the bridge)"),
    "kind": _KIND,
    "reject": _REJECT,
    "mono": _MONO,
    "arrival": ("number", "rx: the monotonic time the port read the packet's datagram, s"),
}
CYCLE_FIELDS: Final = {
    "cycle": ("integer", "control cycle number"),
    "t": ("number", "run time of the cycle (plant step answered x Ts), s"),
    "plant_step": ("integer", "plant step of the state used; absent if none yet"),
    "deadline": ("number", "scheduled wake-up, monotonic clock, s"),
    "wake": ("number", "actual wake-up, monotonic clock, s"),
    "lateness": ("number", "wake - deadline, s"),
    "compute": ("number", "time spent computing the control, s"),
    "state_age": ("number", "age of the plant state used, s; absent if none"),
    "x1": ("number", "plant state x1 used by the controller; absent if none (SAFE, INIT)"),
    "x2": ("number", "plant state x2 used by the controller; absent if none (SAFE, INIT)"),
    "f": ("number", "true fault of the plant step, if known" + _NON_FINITE),
    "u": ("number", "actuator command sent"),
    "u1": ("number", "nominal control part" + _NON_FINITE),
    "u2": ("number", "compensating control part" + _NON_FINITE),
    "s": ("number", "sliding variable" + _NON_FINITE),
    "fhat": ("number", "fault estimate of the observer/network" + _NON_FINITE),
    "fault_estimate": ("number", "fault estimate reported in the status frame" + _NON_FINITE),
    "mode": ("string", "controller mode (INIT, RUN, SAFE, STOPPED)"),
    "stepped": ("boolean", "the controller stepped this cycle"),
    "adapt": ("boolean", "adaptation was enabled this cycle"),
    "restart": ("boolean", "the controller was restarted this cycle"),
    "command_fault": ("boolean", "the computed command failed its checks: step undone, SAFE"),
    "periods": (
        "integer",
        "plant periods the firmware's differences spanned (1, or more after lost states); "
        "absent if no state was used or the log predates the field (read as 1)",
    ),
    "now": (
        "number",
        "the node's monotonic clock at the start of the cycle, s: the time the state age is "
        "measured at (hil replay --frames)",
    ),
    "wall_time": _WALL,
}
FAULT_TRUTH_FIELDS: Final = {
    "step": ("integer", "plant step"),
    "f": ("number", "true actuator fault"),
    "t": ("number", "run time of the plant step (step x Ts), s"),
    "mono_time": ("number", "monotonic clock when the sample arrived, s"),
    "wall_time": _WALL,
}
EVENT_FIELDS: Final = {
    "kind": ("string", "event kind: mode, skipped_state, overrun, command_fault, bus_down, ... (= name)"),
    "t": _T,
    "mono_time": ("number", "monotonic clock at the event, s"),
    "wall_time": _WALL,
}
"""hil's own fields of an event, next to ``foxglove.Log``'s (not declared in its schema,
which is Foxglove's verbatim and allows further fields)."""

REQUIRED: Final = {
    TOPIC_FRAMES: ("t", "wall_time", "id", "dlc", "data", "direction"),
    TOPIC_MAVLINK: ("t", "wall_time", "data", "direction"),
    TOPIC_CYCLE: (
        "cycle", "t", "deadline", "wake", "lateness", "compute", "u", "mode", "stepped", "adapt",
        "restart", "command_fault", "wall_time",
    ),
    TOPIC_FAULT_TRUTH: ("step", "f", "t", "mono_time", "wall_time"),
    TOPIC_HEALTH: ("t", "wall_time", "node", "frames_accepted", "frames_rejected", "frames_lost", "rejected"),
    TOPIC_PLANT_STEP: (
        "step", "t", "x1", "x2", "x1_measured", "x2_measured", "f", "u", "safe", "late", "deadline", "wake",
        "lateness", "compute", "wall_time",
    ),
}  # fmt: skip
"""Fields every record of a topic has (the schema's ``required``); the others may be absent."""

#: ``foxglove.Log`` levels by event kind (Foxglove colours and filters the Log panel by them).
LOG_LEVELS: Final = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}
EVENT_LEVELS: Final = {
    "mode": 2, "e2e_sync": 2, "mavlink_sync": 2, "bus_up": 2, "peer_back": 2, "restarted": 2,
    "skipped_state": 3, "babbling": 3, "overrun": 3, "queue_overflow": 3, "error_passive": 3,
    "error_frame": 3, "watchdog": 3,
    "command_fault": 4, "bus_down": 4, "bus_down_timeout": 4, "bus_off": 4, "peer_lost": 4,
}  # fmt: skip
"""Kinds not listed are WARNING: something a run's reader should look at."""
DEFAULT_EVENT_LEVEL: Final = LOG_LEVELS["WARNING"]

FOXGLOVE_LOG_SCHEMA: Final = {
    "$comment": "Generated from Log by @foxglove/message-schemas",
    "title": "Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "Time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of log message",
        },
        "level": {
            "title": "LogLevel: Log level",
            "description": "Log level",
            "oneOf": [{"title": name, "const": n} for name, n in LOG_LEVELS.items()],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}
"""``foxglove.Log`` as foxglove/schemas publishes it (schemas/jsonschema/Log.json), verbatim."""

_LAST_S: Final = ", over the cycles of the last second (the window), s"
HEALTH_FIELDS: Final = {
    "t": _T,
    "wall_time": _WALL,
    "node": ("string", "controller or plant"),
    "mode": ("string", "controller mode of the latest cycle (INIT, RUN, SAFE, STOPPED)" + _ABSENT),
    "cycle": ("integer", "number of the latest cycle" + _ABSENT),
    "cycles": ("integer", "cycles run so far" + _ABSENT),
    "overruns": ("integer", "cycles skipped because the loop woke a period or more late" + _ABSENT),
    "safe_cycles": ("integer", "cycles in SAFE so far" + _ABSENT),
    "frames_accepted": ("integer", "frames the receiver accepted so far"),
    "frames_rejected": ("integer", "frames the receiver refused so far, all reasons"),
    "frames_lost": ("integer", "frames missing by the alive counters so far"),
    "rejected": ("object", "frames refused so far by reason (crc, alive, implausible, ...): counts"),
    "window": ("number", "s of run time the window covers (up to 1); absent if no cycle in it"),
    "lateness_p50": ("number", "median wake lateness" + _LAST_S + _ABSENT),
    "lateness_p99": ("number", "99th percentile of the wake lateness" + _LAST_S + _ABSENT),
    "lateness_max": ("number", "largest wake lateness" + _LAST_S + _ABSENT),
    "compute_p99": ("number", "99th percentile of the compute time" + _LAST_S + _ABSENT),
    "state_age_p50": ("number", "median age of the state used" + _LAST_S + _ABSENT),
    "state_age_max": ("number", "largest age of the state used" + _LAST_S + _ABSENT),
    "live_dropped": ("integer", "records the live server's queue dropped so far (the loop never waits)"),
}
"""``/hil/health``: what ``hil.live`` says of the run a few times a second."""

_CMD: Final = "; absent if the step had no fresh command (the safe command)"
_STATUS: Final = "; absent until the first ControllerStatus"
PLANT_STEP_FIELDS: Final = {
    "step": ("integer", "plant step k: the interval [t_k, t_k+1) this record decides"),
    "t": ("number", "run time of the step, k x Ts, s"),
    "x1": ("number", "true plant state x1 at t_k (what the plant's criteria judge)"),
    "x2": ("number", "true plant state x2 at t_k"),
    "x1_measured": ("number", "x1 as the state frame of step k carried it (the sensor: noisy, delayed)"),
    "x2_measured": ("number", "x2 as the state frame of step k carried it"),
    "f": ("number", "true actuator fault at t_k"),
    "u": ("number", "command held over the interval (the safe command when safe)"),
    "u_applied": ("number", "[plant.realism]: what the actuator applied after its limits" + _ABSENT),
    "safe": ("boolean", "the plant applied its safe command (no fresh command, or one flagged safe)"),
    "late": ("boolean", "the step was decided more than half a period after its deadline"),
    "deadline": ("number", "the step's deadline t_k+1, the node's monotonic clock, s"),
    "wake": ("number", "when the step was decided, monotonic, s"),
    "lateness": ("number", "wake - deadline (0 if early), s"),
    "compute": ("number", "time from the wake to the end of the step's integration, s"),
    "published": ("number", "when state k was published, monotonic, s" + _ABSENT),
    "alive": ("integer", "alive counter of state k's frame" + _ABSENT),
    "command_cycle": ("integer", "the Cycle field of the command applied" + _CMD),
    "command_ack": ("integer", "the AckAlive of the command applied" + _CMD),
    "command_age": ("number", "deadline - the command's arrival, s" + _CMD),
    "command_u": ("number", "the u the command carried" + _CMD),
    "command_safe": ("boolean", "the command carried the safe flag" + _CMD),
    "fault_estimate": ("number", "controller's fault estimate (the ControllerStatus after the command)" + _STATUS),
    "s": ("number", "controller's sliding variable, from the same ControllerStatus" + _STATUS),
    "controller_mode": ("string", "controller mode from the same ControllerStatus" + _STATUS),
    "wall_time": _WALL,
}
"""``/hil/plant_step``: one plant step as ``hil plant`` logs it (``hil.nodes.plant``)."""

_FIELDS: Final = {
    TOPIC_PLANT_STEP: PLANT_STEP_FIELDS,
    TOPIC_FRAMES: CAN_FRAME_FIELDS,
    TOPIC_MAVLINK: MAVLINK_FRAME_FIELDS,
    TOPIC_CYCLE: CYCLE_FIELDS,
    TOPIC_FAULT_TRUTH: FAULT_TRUTH_FIELDS,
    TOPIC_HEALTH: HEALTH_FIELDS,
    TOPIC_SUMMARY: {
        "log_dropped": ("integer", "records the recorder dropped because its queue was full"),
        "passed": (
            "boolean",
            "the run's verdict: at least one criterion judged and every judged one held, and the run "
            "went through; absent in a simulation's log",
        ),
        "criteria_counts": (
            "object",
            "total, judged, passed, failed, not_judged: of the criteria results (a skipped one is not "
            "judged, so neither passed nor failed); absent in a simulation's log",
        ),
    },
}


def schema_of(topic: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of ``topic``'s messages, as written into the log."""
    if topic == TOPIC_EVENTS:
        return json.loads(json.dumps(FOXGLOVE_LOG_SCHEMA))  # a copy: callers may change it
    props = {name: {"type": typ, "description": desc} for name, (typ, desc) in _FIELDS[topic].items()}
    doc: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_NAMES[topic],
        "type": "object",
        "properties": props,
    }
    required = [name for name in REQUIRED.get(topic, ()) if name in props]
    if required:
        doc["required"] = required
    if topic == TOPIC_SUMMARY:
        doc["additionalProperties"] = True
    return doc


def schema_bytes(topic: str) -> bytes:
    """Compact: the schemas are written twice per file (data and summary section), and a
    split log's files should stay near their size limit."""
    return json.dumps(schema_of(topic), separators=(",", ":")).encode()
