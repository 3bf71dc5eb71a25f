"""MAVLink 2 contract of the HIL bridge: hil values <-> packed ``common``-dialect packets.

Pure: no sockets, no clocks, no threads. The transport (``hil.links``) hands ``encode``'s
bytes to its socket or serial port and every received chunk to ``feed``. Only MAVLink 2 of
the ``common`` dialect, taken from ``pymavlink.dialects.v20.common`` directly, so that the
process environment (``MAVLINK20``, ``MAVLINK_DIALECT``) that ``mavutil`` reads is never
touched.

Mapping, in the manner of PX4's simulator interface (the plant plays the simulator's
"vehicle", the controller the autopilot's outputs):

=================  ==========================  ==============================================
hil value          MAVLink message             rule
=================  ==========================  ==============================================
PlantState k       HIL_STATE_QUATERNION (115)  ``time_usec`` = k * Ts in us (k = the sample
                                               index; decode: k = time_usec / Ts_us, which
                                               must divide exactly); ``attitude_quaternion``
                                               = [cos(x1/2), sin(x1/2), 0, 0] (roll x1, pitch
                                               = yaw = 0; decode x1 = 2 atan2(q1, q0));
                                               ``rollspeed`` = x2; ``ind_airspeed`` = flags
                                               in cm/s: bit 0 safe, bit 1 x1 saturated
telemetry          ATTITUDE (30)               ``roll`` = x1, ``rollspeed`` = x2,
                                               ``time_boot_ms`` = k * Ts in ms
ActuatorCommand    HIL_ACTUATOR_CONTROLS (93)  ``time_usec`` = that of the state answered
                                               (the ack; ``ack_alive`` = its k mod 16);
                                               ``controls[0]`` = u / u_scale clipped to +-1;
                                               ``controls[15]`` = cycle as a float (exact, mod
                                               2^24); ``mode`` = HIL_ENABLED, + SAFETY_ARMED
                                               unless safe; ``flags`` bit 0 lockstep (common's
                                               HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP), bit 1
                                               u saturated (hil's own)
ControllerStatus   NAMED_VALUE_FLOAT ``fhat``, ``system_status``: INIT STANDBY, RUN ACTIVE,
                   ``s``, then HEARTBEAT of     SAFE CRITICAL, STOPPED POWEROFF; ``custom_mode``
                   the controller               = overruns; NVF ``time_boot_ms`` = the k of the
                                               last command's state, in ms
FaultTruth         NAMED_VALUE_FLOAT ``f_true``  ``time_boot_ms`` = step * Ts in ms (evaluation)
=================  ==========================  ==============================================

Choices and why:

* **Safe flag in ``ind_airspeed``.** Every HIL_STATE_QUATERNION field is physical; the
  least harmful to give a second meaning is the indicated airspeed of a plant that does not
  fly: 1..3 cm/s, below what any ground station shows (0.0 m/s). The sign of the quaternion
  (q and -q are the same attitude) would be invisible too, but it halves the x1 range to
  (-pi, pi]. The vehicle HEARTBEAT says the same (CRITICAL) for ground stations.
* **x1 range.** The half-angle quaternion carries roll in (-2 pi, 2 pi]; x1 is clipped to
  +-``X1_LIMIT`` = 6.28 rad (flag bit 1). Larger states need the CAN transport.
* **Cycle in ``controls[15]``.** PX4 maps outputs to the first channels; the last is never a
  motor. A float32 holds every integer below 2^24 exactly; hil's cycle is already mod 2^16.
* **STOPPED -> MAV_STATE_POWEROFF**, not FLIGHT_TERMINATION: a finished run is a normal
  shut-down, and ground stations alarm on termination.
* **Vehicle heartbeat**: MAV_TYPE_GENERIC (the plant is no aircraft), MAV_AUTOPILOT_GENERIC,
  base_mode HIL_ENABLED + SAFETY_ARMED once states flow, system_status STANDBY before the
  first state, ACTIVE, CRITICAL while the last state was safe. The controller's:
  MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID (it is not an autopilot).
* **ControllerStatus is three packets**, sent fhat, s, HEARTBEAT: the decoder reports a
  ``controller_status`` for a controller HEARTBEAT that follows both values; a HEARTBEAT
  without them (the periodic ``heartbeat()``) is a plain ``heartbeat``.

Receiving (``feed``), in this order: framing (``garbage``: bytes that are no packet, one
reject per discarded run; ``truncated``: a packet cut short, seen when a valid packet starts
inside it or a datagram ends inside it; ``bad_crc``), ``mavlink1`` (a valid MAVLink 1 packet,
refused), signing (``unsigned``, ``bad_signature``, ``replayed``: a correct signature with a
timestamp not newer than the stream's last, which is also what a byte-identical re-send of
a signed packet is), ``other_system`` / ``other_component`` (not the expected peer's sysid /
compid), ``invalid_value`` (a field a hil peer never sends: unknown mode or status, Ts not
dividing ``time_usec``, a non-roll quaternion), ``not_finite``, ``out_of_range`` (|controls[0]|
> 1, or the ``hil.links.checks.plausibility`` limits when given). Packets of messages outside ``common``
cannot be checked (no CRC_EXTRA) and count as garbage.

Framing is done here, not by ``MAVLink.parse_buffer``: pymavlink resumes after a failed
packet's whole claimed length, so a truncated packet also swallows the start of the next
one, and it reports failures only as exception text. Here a failed candidate gives up one
byte and the scan goes on (MAVLink's C parser's resynchronisation); each candidate's CRC
(with CRC_EXTRA) and signature are checked here, then pymavlink's ``MAVLink.decode`` unpacks
it and applies its own checks (replay protection of signed streams). The signature is
checked before pymavlink sees the packet because pymavlink records a stream's timestamp
before it compares the signature: a forged packet with a far-future timestamp would
otherwise lock the genuine stream out.

Precision through the codec (float32 on the wire; measured over a 20001-point sweep each,
``tests/test_mavcodec.py::test_precision_table_figures``):

==========================  ===============  ================
quantity                    sweep            max abs error
==========================  ===============  ================
x1 (quaternion, float32)    |x1| <= 1 rad    5.2e-08 rad
x1                          |x1| <= 3 rad    8.4e-08 rad
x2 (rollspeed, float32)     |x2| <= 10       4.8e-07
u (controls[0], scale 100)  |u| <= 100       3.0e-06
==========================  ===============  ================

Cost (CPython 3.11, timeit median per call): encode a state 8.5 us, a command 6.4 us, a
status (3 packets) 21 us; ``feed`` of one state packet 29 us, of a command 22 us; signed:
encode 9.7 us, feed 32 us.

``round_state`` and ``round_command`` give exactly (bit for bit) what decode(encode(...))
gives, for ``hil sim --codec mavlink``.
"""

from __future__ import annotations

import hashlib
import math
import stat
import struct
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Final, Literal

from pymavlink.dialects.v20 import common as mavlink

from hil.links.checks.plausibility import PlausibilitySettings, within_limits
from hil.values import ActuatorCommand, ControllerStatus, FaultTruth, FrameValue, PlantState

__all__ = [
    "CYCLE_MODULO",
    "REJECT_REASONS",
    "X1_LIMIT",
    "Decoded",
    "MavlinkCodec",
    "MavlinkSettings",
    "SigningKeyWarning",
    "key_file_problem",
    "load_signing_key",
    "passphrase_to_key",
    "round_command",
    "round_state",
]

Role = Literal["plant", "controller"]

REJECT_REASONS: Final = (
    "garbage",
    "truncated",
    "bad_crc",
    "mavlink1",
    "unsigned",
    "bad_signature",
    "replayed",
    "other_system",
    "other_component",
    "invalid_value",
    "not_finite",
    "out_of_range",
)
"""Values of ``Decoded.reject``, in the order ``feed`` checks them."""

X1_LIMIT: Final = 6.28
"""Largest |x1| (rad) the half-angle quaternion carries unambiguously (< 2 pi); larger is clipped."""

CYCLE_MODULO: Final = 1 << 24
"""``controls[15]`` carries the cycle mod 2^24: every such integer is exact in a float32."""

_FLT_MAX: Final = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
_F32: Final = struct.Struct("<f")

# ind_airspeed of HIL_STATE_QUATERNION (cm/s): hil's state flags
_STATE_SAFE: Final = 0x1
_STATE_SATURATED: Final = 0x2
# flags of HIL_ACTUATOR_CONTROLS: bit 0 is common's LOCKSTEP, bit 1 hil's saturation
_CMD_LOCKSTEP: Final = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
_CMD_SATURATED: Final = 0x2
_CYCLE_CHANNEL: Final = 15

_STATUS_OF_MODE: Final = {
    "INIT": mavlink.MAV_STATE_STANDBY,
    "RUN": mavlink.MAV_STATE_ACTIVE,
    "SAFE": mavlink.MAV_STATE_CRITICAL,
    "STOPPED": mavlink.MAV_STATE_POWEROFF,
}
_MODE_OF_STATUS: Final = {v: k for k, v in _STATUS_OF_MODE.items()}

_MSGIDS_OF_KIND: Final = {
    "plant_state": (mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,),
    "actuator_command": (mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,),
    "fault_truth": (mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,),
    "controller_status": (mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, mavlink.MAVLINK_MSG_ID_HEARTBEAT),
}

_NAME_FHAT: Final = "fhat"
_NAME_S: Final = "s"
_NAME_F_TRUE: Final = "f_true"

_V1: Final = 0xFE
_V2: Final = 0xFD
_SIGNATURE_LEN: Final = 13
_SIGNING_EPOCH: Final = 1420070400  # 2015-01-01 UTC: MAVLink signing timestamps count from there
_QUATERNION_NORM_TOLERANCE: Final = 1e-5  # float32 rounding gives ~1e-7


# --------------------------------------------------------------------------- float32 helpers


def _f32(x: float) -> float:
    """``x`` as the float32 a packet carries (how pymavlink packs and unpacks it)."""
    return _F32.unpack(_F32.pack(x))[0]


def _clip_f32(x: float) -> tuple[float, bool]:
    """``x`` clipped into the float32 range (struct refuses larger): value, saturated."""
    if math.isinf(x):
        return x, False
    if x > _FLT_MAX:
        return _FLT_MAX, True
    if x < -_FLT_MAX:
        return -_FLT_MAX, True
    return x, False  # NaN and +-inf pass: the receiver refuses them as not_finite


def _clip_x1(x1: float) -> tuple[float, bool]:
    if x1 > X1_LIMIT:
        return X1_LIMIT, True
    if x1 < -X1_LIMIT:
        return -X1_LIMIT, True
    return x1, False


def _quaternion(x1: float) -> tuple[float, float]:
    """q0, q1 of roll ``x1`` (not yet float32)."""
    half = 0.5 * x1
    return math.cos(half), math.sin(half)


def _roll(q0: float, q1: float) -> float:
    return 2.0 * math.atan2(q1, q0)


def _controls0(u: float, u_scale: float) -> tuple[float, bool]:
    """controls[0] for ``u``: u / u_scale clipped to +-1 (NaN passes), and whether it clipped."""
    c = u / u_scale
    if c > 1.0:
        return 1.0, True
    if c < -1.0:
        return -1.0, True
    return c, False


def round_state(x1: float, x2: float) -> tuple[float, float]:
    """What a receiver decodes for a PlantState (x1, x2): exactly, bit for bit.

    x1 goes through float32 quaternion components and back through atan2, x2 through a
    float32; x1 is clipped to +-``X1_LIMIT`` first.
    """
    x1c, _ = _clip_x1(x1)
    q0, q1 = _quaternion(x1c)
    x2c, _ = _clip_f32(x2)
    return _roll(_f32(q0), _f32(q1)), _f32(x2c)


def round_command(u: float, u_scale: float = 100.0) -> float:
    """What a receiver decodes for an ActuatorCommand's u: exactly, bit for bit."""
    c, _ = _controls0(u, u_scale)
    return _f32(c) * u_scale


# --------------------------------------------------------------------------- X.25 CRC


def _x25_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_X25_TABLE: Final = _x25_table()


def _x25(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX, MAVLink's checksum (pymavlink's pure-Python one is slower)."""
    table = _X25_TABLE
    for byte in data:
        crc = (crc >> 8) ^ table[(crc ^ byte) & 0xFF]
    return crc


try:  # pymavlink's own dependency: the same CRC in native code, ~20x faster per packet
    from fastcrc.crc16 import mcrf4xx as _native_x25
except ImportError:  # pragma: no cover - pymavlink falls back likewise
    _native_x25 = None


def _crc_ok(packet: bytes, header_len: int, payload_len: int, crc_extra: int) -> bool:
    end = header_len + payload_len
    if _native_x25 is not None:
        crc = _native_x25(bytes((crc_extra,)), _native_x25(memoryview(packet)[1:end]))
    else:
        crc = _x25(bytes((crc_extra,)), _x25(memoryview(packet)[1:end]))
    return packet[end] | (packet[end + 1] << 8) == crc


# --------------------------------------------------------------------------- signing keys


class SigningKeyWarning(UserWarning):
    """A signing key file others can read."""


def passphrase_to_key(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase, as MAVProxy's ``signing setup`` derives it: SHA-256
    of its ASCII bytes (``mavproxy_signing.py``'s ``passphrase_to_key``), so that a passphrase
    shared with MAVProxy or ArduPilot gives the same key here."""
    try:
        data = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError("signing passphrase: expected ASCII text (as MAVProxy hashes it)") from None
    return hashlib.sha256(data).digest()


def key_file_problem(path: Path) -> str | None:
    """Why the key file at ``path`` is not private (group or others may read it), or None."""
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        return (
            f"signing key file {path} is readable by group or others (mode {stat.S_IMODE(mode):o}); "
            f"run: chmod 600 {path}"
        )
    return None


def load_signing_key(path: Path | str) -> bytes:
    """The signing key in ``path``: exactly 32 bytes are the key itself (``head -c 32
    /dev/urandom``; also when they happen to be text), anything else is a passphrase
    (its text, stripped) hashed by ``passphrase_to_key``. Warns (``SigningKeyWarning``)
    when the file is readable by group or others; raises ValueError when it cannot be used.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"signing key file {path}: {exc.strerror or exc}") from None
    problem = key_file_problem(path)
    if problem is not None:
        warnings.warn(problem, SigningKeyWarning, stacklevel=2)
    if len(data) == 32:
        return data
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError:
        raise ValueError(
            f"signing key file {path}: {len(data)} bytes, neither a 32-byte key nor an ASCII passphrase"
        ) from None
    if not text:
        raise ValueError(f"signing key file {path}: empty passphrase")
    return passphrase_to_key(text)


# --------------------------------------------------------------------------- settings


def _id(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 255:
        raise ValueError(f"{name} = {value!r}: expected an integer 1..255 (0 is broadcast)")
    return value


@dataclass(frozen=True)
class MavlinkSettings:
    """The ``[mavlink]`` table: who is who on the link, the command scale and the signing key.

    Both ends default to system 1, as a companion computer shares its autopilot's system:
    the vehicle (plant) as MAV_COMP_ID_AUTOPILOT1 (1), the controller as
    MAV_COMP_ID_ONBOARD_COMPUTER (191). ``u_scale``: u = controls[0] * u_scale, so commands
    beyond +-u_scale saturate (default 100.0: hil's usual commands stay inside). ``signing_key``
    is the key itself, for callers that hold one; ``signing_key_file`` is read by the codec.
    Neither key appears in repr().
    """

    vehicle_sysid: int = 1
    vehicle_compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    controller_sysid: int = 1
    controller_compid: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    u_scale: float = 100.0
    signing_key_file: Path | None = None
    link_id: int = 0  # MAVLink signing's link id of this end's outgoing stream
    signing_key: bytes | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("vehicle_sysid", "vehicle_compid", "controller_sysid", "controller_compid"):
            _id(name, getattr(self, name))
        if (self.vehicle_sysid, self.vehicle_compid) == (self.controller_sysid, self.controller_compid):
            raise ValueError("vehicle and controller have the same sysid and compid: each must be told apart")
        if (
            isinstance(self.u_scale, bool)
            or not isinstance(self.u_scale, int | float)
            or not (math.isfinite(self.u_scale) and self.u_scale > 0)
        ):
            raise ValueError(f"u_scale = {self.u_scale!r}: expected a finite number > 0")
        if (
            isinstance(self.link_id, bool)
            or not isinstance(self.link_id, int)
            or not 0 <= self.link_id <= 255
        ):
            raise ValueError(f"link_id = {self.link_id!r}: expected an integer 0..255")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing_key: expected 32 bytes")

    @classmethod
    def from_table(cls, table: Mapping[str, Any], base_dir: Path | str = ".") -> MavlinkSettings:
        """Settings from a scenario's ``[mavlink]`` table; ``signing_key_file`` relative to
        ``base_dir`` (the scenario's directory). Unknown keys raise ValueError naming the key."""
        allowed = {f.name for f in fields(cls)} - {"signing_key"}
        for key in table:
            if key not in allowed:
                raise ValueError(
                    f"[mavlink]: unknown key {key!r}; expected one of {', '.join(sorted(allowed))}"
                )
        values = dict(table)
        key_file = values.get("signing_key_file")
        if key_file is not None:
            if not isinstance(key_file, str | Path) or not str(key_file):
                raise ValueError(f"signing_key_file = {key_file!r}: expected a file name")
            values["signing_key_file"] = Path(base_dir) / Path(key_file).expanduser()
        if (
            "u_scale" in values
            and isinstance(values["u_scale"], int)
            and not isinstance(values["u_scale"], bool)
        ):
            values["u_scale"] = float(values["u_scale"])
        return cls(**values)

    def key(self) -> bytes | None:
        """The signing key: ``signing_key``, else the file's (read now), else None."""
        if self.signing_key is not None:
            return self.signing_key
        if self.signing_key_file is not None:
            return load_signing_key(self.signing_key_file)
        return None


# --------------------------------------------------------------------------- decoded packets


@dataclass(frozen=True, slots=True)
class Decoded:
    """One packet (or one discarded run of bytes) out of ``feed``.

    ``kind``: a hil value kind of ``hil.values.KINDS`` with ``value`` its value (None when
    rejected), or ``heartbeat``, ``attitude``, ``named_value`` (fhat / s, parts of a status),
    ``other`` (a valid packet hil does not use), ``garbage`` (rejected bytes). ``index``: the
    sample index (time_usec / Ts for states and commands, the step for fault truth, the
    k in ms for named values and attitude). ``flags``: ``ind_airspeed`` of a state, ``flags``
    of a command.
    """

    kind: str
    value: FrameValue | None
    index: int | None
    msgid: int | None
    name: str
    raw: bytes = field(repr=False)
    sysid: int | None = None
    compid: int | None = None
    reject: str | None = None
    seq: int | None = None
    signed: bool = False
    flags: int = 0
    saturated: bool = False
    lockstep: bool = False
    message: Any = field(default=None, repr=False, compare=False)  # the pymavlink message

    @property
    def ok(self) -> bool:
        """True for an accepted packet (its value, if any, passed every check)."""
        return self.reject is None

    @property
    def alive(self) -> int | None:
        """The CAN-style 4-bit alive counter of this sample: index mod 16 (an ActuatorCommand's
        ``ack_alive`` answers a state's)."""
        return None if self.index is None else self.index & 0xF


def _field_slices(msgtype: Any) -> tuple[tuple[int, int, bool], ...]:
    """(start, length, whole) in the unpacked wire tuple of each constructor argument of
    ``msgtype``: pymavlink's own ``orders``/``lengths``, worked out once instead of per packet."""
    starts, at = [], 0
    for n in msgtype.lengths:
        starts.append(at)
        at += n
    return tuple(
        (starts[o], msgtype.lengths[o], msgtype.lengths[o] == 1)
        for o in msgtype.orders
    )


_SLICES: dict[int, tuple[tuple[int, int, bool], ...]] = {}


def _unpack(msgtype: Any, packet: bytes) -> Any:
    """The message of an unsigned MAVLink 2 packet whose framing and CRC were checked here.

    What ``MAVLink.decode`` does after its own header, CRC and signature checks (done here
    already): zero-pad the truncated payload, unpack with the dialect's struct, put the fields
    in constructor order, strip strings. Half the cost of a decode, which re-checks the CRC in
    pure Python. Signed packets still go through ``decode``: its replay protection keeps
    each stream's last timestamp.
    """
    unpacker = msgtype.unpacker
    payload = packet[10 : 10 + packet[1]]
    if len(payload) < unpacker.size:
        payload = payload + bytes(unpacker.size - len(payload))
    t = unpacker.unpack(payload)
    slices = _SLICES.get(msgtype.id)
    if slices is None:
        slices = _SLICES[msgtype.id] = _field_slices(msgtype)
    args = []
    for start, n, whole in slices:
        v = t[start] if whole else list(t[start : start + n])
        args.append(v.rstrip(b"\x00") if isinstance(v, bytes) else v)
    return msgtype(*args)


class _Reject(Exception):
    def __init__(self, reason: str) -> None:
        self.reason = reason


class _Run:
    """Bytes discarded since the last packet: one reject when it ends."""

    __slots__ = ("data", "fail", "fail_end")

    def __init__(self) -> None:
        self.data = bytearray()
        self.fail: str | None = None  # first failure: "bad_crc" or "truncated"
        self.fail_end = 0  # stream offset where the first bad_crc candidate claimed to end


# --------------------------------------------------------------------------- codec


class MavlinkCodec:
    """Encodes hil values into MAVLink 2 packets and checks and decodes received bytes.

    One codec per end: ``role`` "plant" sends as the vehicle and expects the controller as
    its peer, "controller" the other way round. ``ts`` is the sample time (s, >= 1 ms: the
    ms fields must tell samples apart). ``plausibility`` adds the limits check of x1, x2, u
    (``out_of_range``); the rate-of-change check is the transport's, which knows the
    sequence. ``lockstep`` sets the lockstep bit of outgoing commands.

    With a signing key every outgoing packet is signed (link id ``settings.link_id``,
    timestamps from the wall clock since 2015 in 10 us, as ``mavutil.setup_signing``) and
    every incoming one must be signed with it. A re-send of a signed packet must be a fresh
    ``encode`` (same value and index, new timestamp): the byte-identical copy is
    ``replayed``. Without a key, signed packets are accepted unchecked.

    ``stats`` counts ``accepted`` (packets), ``saturated`` (encoded values clipped) and
    each of ``REJECT_REASONS``.
    """

    def __init__(
        self,
        settings: MavlinkSettings,
        role: Role,
        ts: float,
        plausibility: PlausibilitySettings | None = None,
        lockstep: bool = False,
        values: tuple[str, ...] | None = None,
    ) -> None:
        if role not in ("plant", "controller"):
            raise ValueError(f"role = {role!r}: expected 'plant' or 'controller'")
        ts_us = round(ts * 1e6)
        if not (math.isfinite(ts) and ts_us >= 1000):
            raise ValueError(f"ts = {ts!r}: expected a sample time of at least 1 ms")
        self.settings = settings
        self.role = role
        self.ts_us = ts_us
        self.plausibility = plausibility
        self.lockstep = lockstep
        # Messages this end unpacks: those of the value kinds it takes (None: all). The others
        # (a plant gets the controller's status, three packets a cycle) are checked for framing,
        # CRC, signature and sender, which is all a receiver that drops them needs.
        self._unpacks = None if values is None else frozenset(m for v in values for m in _MSGIDS_OF_KIND[v])
        if role == "plant":
            own = (settings.vehicle_sysid, settings.vehicle_compid)
            self.peer = (settings.controller_sysid, settings.controller_compid)
        else:
            own = (settings.controller_sysid, settings.controller_compid)
            self.peer = (settings.vehicle_sysid, settings.vehicle_compid)
        self._mav = mavlink.MAVLink(None, own[0], own[1])
        self._parser = mavlink.MAVLink(None, own[0], own[1])  # unpacks; keeps the replay state
        key = settings.key()
        self._key = key
        if key is not None:
            now = int((max(time.time(), _SIGNING_EPOCH) - _SIGNING_EPOCH) * 100_000)
            for mav in (self._mav, self._parser):
                mav.signing.secret_key = key
                mav.signing.link_id = settings.link_id
                mav.signing.timestamp = now
            self._mav.signing.sign_outgoing = True
        self.stats: dict[str, int] = dict.fromkeys(("accepted", "saturated", *REJECT_REASONS), 0)
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._run = _Run()
        self._next_k = 0  # index of the next PlantState encoded without one
        self._last_k = 0  # index of the last PlantState encoded
        self._answered: dict[int, int] = {}  # alive (k mod 16) -> k, of states decoded
        self._last_ack = 0  # the state index the last command answered
        self._last_index = 0  # of the last state or command encoded
        self._mode = "INIT"  # the last ControllerStatus's mode (controller heartbeat)
        self._overruns = 0
        self._states = 0  # PlantStates encoded (vehicle heartbeat: armed once they flow)
        self._last_safe = False
        self._parts: dict[str, float] = {}  # fhat, s received since the last controller heartbeat

    def __repr__(self) -> str:
        signing = "signed" if self._key is not None else "unsigned"
        return f"MavlinkCodec({self.settings!r}, role={self.role!r}, ts_us={self.ts_us}, {signing})"

    @property
    def last_index(self) -> int:
        """The sample index of the last state or command encoded (a re-send encodes it again)."""
        return self._last_index

    @property
    def signing(self) -> bool:
        """Whether packets are signed and signatures required."""
        return self._key is not None

    # ----------------------------------------------------------------- encode

    def _pack(self, kind: str, msg: Any) -> tuple[str, bytes]:
        mav = self._mav
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF  # pack() leaves the sequence to send(), which writes a file
        return kind, data

    def _ms(self, index: int) -> int:
        """k * Ts in ms, rounded (exact enough to give k back for Ts >= 1 ms), mod 2^32."""
        return ((index * self.ts_us + 500) // 1000) & 0xFFFFFFFF

    def encode(self, value: FrameValue, index: int | None = None) -> list[tuple[str, bytes]]:
        """The packets of ``value``, in sending order, each as (kind, packet bytes).

        ``index``: a PlantState's sample k (default: one more than the last state's, from 0);
        an ActuatorCommand's answered state k (default: the latest state decoded whose
        k mod 16 is ``ack_alive``, else ``ack_alive`` itself); a ControllerStatus's k for
        its named values (default: the last command's). FaultTruth carries its step.
        Raises TypeError for other types, ValueError for a negative index.
        """
        if index is not None and index < 0:
            raise ValueError(f"index = {index}: expected >= 0")
        if isinstance(value, PlantState):
            k = self._next_k if index is None else index
            self._next_k, self._last_k = k + 1, k
            self._last_index = k
            self._states += 1
            self._last_safe = value.safe
            return [self._pack("plant_state", self._state_message(value, k))]
        if isinstance(value, ActuatorCommand):
            if index is None:
                index = self._answered.get(value.ack_alive, value.ack_alive)
            self._last_ack = self._last_index = index
            return [self._pack("actuator_command", self._command_message(value, index))]
        if isinstance(value, ControllerStatus):
            self._mode, self._overruns = value.mode, value.overruns
            ms = self._ms(self._last_ack if index is None else index)
            return [
                self._pack("named_value", self._named(ms, _NAME_FHAT, value.fault_estimate)),
                self._pack("named_value", self._named(ms, _NAME_S, value.s)),
                self._pack("controller_status", self._controller_heartbeat()),
            ]
        if isinstance(value, FaultTruth):
            return [self._pack("fault_truth", self._named(self._ms(value.step), _NAME_F_TRUE, value.f))]
        raise TypeError(f"cannot encode {type(value).__name__}")

    def _named(self, ms: int, name: str, value: float) -> Any:
        v, sat = _clip_f32(value)
        self.stats["saturated"] += sat
        return mavlink.MAVLink_named_value_float_message(ms, name.encode("ascii"), v)

    def _state_message(self, value: PlantState, k: int) -> Any:
        x1, sat1 = _clip_x1(value.x1)
        x2, sat2 = _clip_f32(value.x2)
        self.stats["saturated"] += sat1 or sat2
        q0, q1 = _quaternion(x1)
        flags = (_STATE_SAFE if value.safe else 0) | (_STATE_SATURATED if sat1 or sat2 else 0)
        return mavlink.MAVLink_hil_state_quaternion_message(
            k * self.ts_us, [q0, q1, 0.0, 0.0], x2, 0.0, 0.0, 0, 0, 0, 0, 0, 0, flags, 0, 0, 0, 0
        )

    def _command_message(self, value: ActuatorCommand, k: int) -> Any:
        c, sat = _controls0(value.u, self.settings.u_scale)
        self.stats["saturated"] += sat
        controls = [0.0] * 16
        controls[0] = c
        controls[_CYCLE_CHANNEL] = float(value.cycle % CYCLE_MODULO)
        mode = mavlink.MAV_MODE_FLAG_HIL_ENABLED | (0 if value.safe else mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        flags = (_CMD_LOCKSTEP if self.lockstep else 0) | (_CMD_SATURATED if sat else 0)
        return mavlink.MAVLink_hil_actuator_controls_message(k * self.ts_us, controls, mode, flags)

    def _controller_heartbeat(self) -> Any:
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self._mode == "RUN" else 0,
            min(self._overruns, 0xFFFFFFFF),
            _STATUS_OF_MODE[self._mode],
            3,
        )

    def telemetry(self, value: PlantState, index: int | None = None) -> list[tuple[str, bytes]]:
        """ATTITUDE of a state for ground stations (roll x1, rollspeed x2; k default: the last
        state encoded). Not a hil value: the peer's decoder reports it as ``attitude``."""
        k = self._last_k if index is None else index
        x1, _ = _clip_f32(value.x1)
        x2, _ = _clip_f32(value.x2)
        msg = mavlink.MAVLink_attitude_message(self._ms(k), x1, 0.0, 0.0, x2, 0.0, 0.0)
        return [self._pack("attitude", msg)]

    def heartbeat(self) -> list[tuple[str, bytes]]:
        """This end's HEARTBEAT (1 Hz is MAVLink's custom), from what it last encoded."""
        if self.role == "controller":
            return [self._pack("heartbeat", self._controller_heartbeat())]
        running = self._states > 0
        base = mavlink.MAV_MODE_FLAG_HIL_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if running else 0)
        if not running:
            status = mavlink.MAV_STATE_STANDBY
        else:
            status = mavlink.MAV_STATE_CRITICAL if self._last_safe else mavlink.MAV_STATE_ACTIVE
        msg = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_GENERIC, base, 0, status, 3
        )
        return [self._pack("heartbeat", msg)]

    # ----------------------------------------------------------------- decode

    def feed(self, data: bytes | bytearray | memoryview, *, datagram: bool = False) -> list[Decoded]:
        """Every packet completed by ``data``, and every discarded run of bytes, in order.

        A stream (serial, TCP): an incomplete packet at the end waits for the next chunk.
        ``datagram=True`` (UDP): a packet never spans datagrams, so one left incomplete is
        ``truncated`` at once and what follows it is scanned now. Never raises.
        """
        out: list[Decoded] = []
        try:
            self._scan(bytes(data), datagram, out)
        except Exception as exc:  # a bug here must not take the link down: count, drop, go on
            self._buf.clear()
            self._run = _Run()
            self.stats["garbage"] += 1
            out.append(
                Decoded("garbage", None, None, None, f"internal error: {exc!r}", b"", reject="garbage")
            )
        return out

    def _scan(self, data: bytes, datagram: bool, out: list[Decoded]) -> None:
        buf = self._buf
        buf += data
        pos, n = 0, len(buf)
        while pos < n:
            magic = buf[pos]
            if magic != _V2 and magic != _V1:
                nxt = [i for i in (buf.find(_V2, pos), buf.find(_V1, pos)) if i >= 0]
                end = min(nxt) if nxt else n
                self._run.data += buf[pos:end]
                pos = end
                continue
            header_len = 10 if magic == _V2 else 6
            if n - pos < header_len:
                if datagram:
                    pos = self._fail(buf, pos, "truncated")
                    continue
                break
            payload_len = buf[pos + 1]
            total = header_len + payload_len + 2
            if magic == _V2:
                iflags = buf[pos + 2]
                if iflags & ~mavlink.MAVLINK_IFLAG_SIGNED:
                    pos = self._fail(buf, pos, None)  # not a header MAVLink 2 defines
                    continue
                if iflags & mavlink.MAVLINK_IFLAG_SIGNED:
                    total += _SIGNATURE_LEN
                msgid = buf[pos + 7] | (buf[pos + 8] << 8) | (buf[pos + 9] << 16)
            else:
                msgid = buf[pos + 5]
            cls = mavlink.mavlink_map.get(msgid)
            if cls is None:  # outside common: no CRC_EXTRA, cannot be told from noise
                pos = self._fail(buf, pos, None)
                continue
            if n - pos < total:
                if datagram:
                    pos = self._fail(buf, pos, "truncated")
                    continue
                break
            packet = bytes(buf[pos : pos + total])
            if not _crc_ok(packet, header_len, payload_len, cls.crc_extra):
                pos = self._fail(buf, pos, "bad_crc", total)
                continue
            self._close_run(out, self._base + pos)
            out.append(self._packet(packet, magic, msgid))
            pos += total
        del buf[:pos]
        self._base += pos
        if self._run.data:
            self._close_run(out, None)

    def _fail(self, buf: bytearray, pos: int, reason: str | None, total: int = 0) -> int:
        """A candidate at ``pos`` is no packet: its first byte joins the run; scan on after it."""
        run = self._run
        if run.fail is None and reason is not None:
            run.fail = reason
            run.fail_end = self._base + pos + total
        run.data.append(buf[pos])
        return pos + 1

    def _close_run(self, out: list[Decoded], next_packet: int | None) -> None:
        """The run ends (a packet starts at stream offset ``next_packet``, or the chunk ended)."""
        run = self._run
        if not run.data:
            return
        reason = run.fail or "garbage"
        if reason == "bad_crc" and next_packet is not None and next_packet < run.fail_end:
            reason = "truncated"  # a genuine packet starts inside the failed one: it was cut short
        self._run = _Run()
        self.stats[reason] += 1
        out.append(Decoded("garbage", None, None, None, "", bytes(run.data), reject=reason))

    def _packet(self, packet: bytes, magic: int, msgid: int) -> Decoded:
        """A framed packet with a good CRC: the remaining checks, then its value."""
        cls = mavlink.mavlink_map[msgid]
        name = cls.msgname
        if magic == _V1:
            return self._refuse("other", name, msgid, packet, packet[3], packet[4], "mavlink1", packet[2])
        seq, sysid, compid = packet[4], packet[5], packet[6]
        signed = bool(packet[2] & mavlink.MAVLINK_IFLAG_SIGNED)

        def refuse(reason: str, kind: str = "other") -> Decoded:
            return self._refuse(kind, name, msgid, packet, sysid, compid, reason, seq, signed)

        key = self._key
        if key is not None:
            if not signed:
                return refuse("unsigned")
            if hashlib.sha256(key + packet[:-6]).digest()[:6] != packet[-6:]:
                return refuse("bad_signature")
        if self._unpacks is not None and msgid not in self._unpacks and not signed:
            # Not a value this end takes: the sender's ids are all that is left to check (a
            # signed packet still goes through decode, whose replay check keeps the stream's time).
            if sysid != self.peer[0]:
                return refuse("other_system")
            if compid != self.peer[1]:
                return refuse("other_component")
            self.stats["accepted"] += 1
            kind = "heartbeat" if msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT else "other"
            return Decoded(kind, None, None, msgid, name, packet, sysid, compid, None, seq, signed)
        try:
            msg = self._parser.decode(bytearray(packet)) if signed else _unpack(cls, packet)
        except mavlink.MAVError as exc:
            # Only the replay check is left to fail here (CRC and signature passed above).
            return refuse(
                "replayed" if key is not None and "signature" in exc.message.lower() else "invalid_value"
            )
        except Exception:
            return refuse("invalid_value")
        if sysid != self.peer[0]:
            return refuse("other_system")
        if compid != self.peer[1]:
            return refuse("other_component")
        try:
            kind, value, index, flags = self._interpret(msgid, msg)
        except _Reject as exc:
            kind = {115: "plant_state", 93: "actuator_command"}.get(msgid, "other")
            if msgid == mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT and _name_of(msg) == _NAME_F_TRUE:
                kind = "fault_truth"
            if msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                kind = "controller_status"
            return refuse(exc.reason, kind)
        self.stats["accepted"] += 1
        saturated = bool(
            (kind == "plant_state" and flags & _STATE_SATURATED)
            or (kind == "actuator_command" and flags & _CMD_SATURATED)
        )
        lockstep = kind == "actuator_command" and bool(flags & _CMD_LOCKSTEP)
        return Decoded(
            kind, value, index, msgid, name, packet, sysid, compid, None, seq, signed, flags, saturated, lockstep, msg
        )  # fmt: skip

    def _refuse(
        self,
        kind: str,
        name: str,
        msgid: int,
        packet: bytes,
        sysid: int,
        compid: int,
        reason: str,
        seq: int,
        signed: bool = False,
    ) -> Decoded:
        self.stats[reason] += 1
        return Decoded(kind, None, None, msgid, name, packet, sysid, compid, reason, seq, signed)

    def _index(self, time_usec: int) -> int:
        k, rest = divmod(time_usec, self.ts_us)
        if rest:
            raise _Reject("invalid_value")  # not a sample time of this Ts: a peer with another Ts
        return k

    def _index_ms(self, ms: int) -> int:
        return round(ms * 1000 / self.ts_us)

    def _interpret(self, msgid: int, msg: Any) -> tuple[str, FrameValue | None, int | None, int]:
        """kind, value, index, flags of an authenticated packet from the peer; raises _Reject."""
        plaus = self.plausibility
        if msgid == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            q0, q1, q2, q3 = msg.attitude_quaternion
            x2 = msg.rollspeed
            if not all(map(math.isfinite, (q0, q1, q2, q3, x2))):
                raise _Reject("not_finite")
            flags = msg.ind_airspeed
            if q2 != 0.0 or q3 != 0.0 or abs(q0 * q0 + q1 * q1 - 1.0) > _QUATERNION_NORM_TOLERANCE:
                raise _Reject("invalid_value")  # not a roll-only attitude: no hil plant sent it
            if flags & ~(_STATE_SAFE | _STATE_SATURATED):
                raise _Reject("invalid_value")
            k = self._index(msg.time_usec)
            state = PlantState(_roll(q0, q1), x2, bool(flags & _STATE_SAFE))
            if plaus is not None and not within_limits(plaus, "plant_state", state):
                raise _Reject("out_of_range")
            self._answered[k & 0xF] = k
            return "plant_state", state, k, flags
        if msgid == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            c = msg.controls[0]
            cycle = msg.controls[_CYCLE_CHANNEL]
            if not (math.isfinite(c) and math.isfinite(cycle)):
                raise _Reject("not_finite")
            if not (cycle == int(cycle) and 0 <= cycle < CYCLE_MODULO):
                raise _Reject("invalid_value")
            if abs(c) > 1.0:
                raise _Reject("out_of_range")
            k = self._index(msg.time_usec)
            cmd = ActuatorCommand(
                c * self.settings.u_scale,
                k & 0xF,
                int(cycle),
                not msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
            )
            if plaus is not None and not within_limits(plaus, "actuator_command", cmd):
                raise _Reject("out_of_range")
            return "actuator_command", cmd, k, msg.flags
        if msgid == mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            name, v = _name_of(msg), msg.value
            if name in (_NAME_FHAT, _NAME_S, _NAME_F_TRUE) and not math.isfinite(v):
                raise _Reject("not_finite")
            k = self._index_ms(msg.time_boot_ms)
            if name == _NAME_F_TRUE:
                return "fault_truth", FaultTruth(v, k), k, 0
            if name in (_NAME_FHAT, _NAME_S):
                self._parts[name] = v
                return "named_value", None, k, 0
            return "other", None, None, 0
        if msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            parts, self._parts = self._parts, {}
            if len(parts) < 2:
                return "heartbeat", None, None, msg.base_mode
            mode = _MODE_OF_STATUS.get(msg.system_status)
            if mode is None:
                raise _Reject("invalid_value")
            status = ControllerStatus(mode, parts[_NAME_FHAT], parts[_NAME_S], msg.custom_mode)
            return "controller_status", status, None, msg.base_mode
        if msgid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return "attitude", None, self._index_ms(msg.time_boot_ms), 0
        return "other", None, None, 0


def _name_of(msg: Any) -> str:
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    return name.rstrip("\x00")
