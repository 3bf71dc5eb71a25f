"""``hil probe`` (issue 17, item 5): on a python-can virtual bus with a sender at Ts = 0.01 it
names the ids, their rates, E2E and the clock; a missing message is exit 1 and named; a
bad CRC is counted; it never sends; SocketCAN's ``ip`` view is parsed."""

from __future__ import annotations

import json
import random
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest

from hil.cli import main
from hil.links.can.codec import Encoder
from hil.links.can.probe import Analyser, lower_envelope, parse_ip_link, probe
from hil.values import ActuatorCommand, ControllerStatus, FaultTruth, PlantState

TS = 0.01
DURATION = "2"
ALL = ("plant_state", "actuator_command", "fault_truth", "controller_status")


def _value(kind: str, k: int):
    return {
        "plant_state": lambda: PlantState(0.5 - k * 1e-4, -0.2 + k * 1e-4),
        "actuator_command": lambda: ActuatorCommand(1.0 - k * 1e-3, k & 0xF, k),
        "fault_truth": lambda: FaultTruth(0.01 * (k % 50), k),
        "controller_status": lambda: ControllerStatus("RUN", 0.1, 0.01, 0),
    }[kind]()


@contextmanager
def sender(
    channel: str,
    kinds=ALL,
    bad_crc_every: int = 0,
    extra: tuple[int, float] | None = None,
    clock_ppm: float = 0.0,
    stamp_offset: float = 0.0,
    batch: int = 1,
) -> Iterator[dict]:
    """A plain sender thread built from the Encoder: ``kinds`` every Ts on absolute deadlines.
    Every ``bad_crc_every``-th PlantState goes out with its CRC byte flipped; ``extra`` (id,
    rate) adds a foreign id. With ``preserve_timestamps`` the frames carry the stamps of a
    simulated adapter clock: ``clock_ppm`` fast, ``stamp_offset`` s ahead, ``batch`` frames per
    stamp (a USB packet)."""
    bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    enc = Encoder()
    stop = threading.Event()
    sent = {"frames": 0, "bad_crc": 0}
    t0, wall0 = time.monotonic(), time.time()

    def stamp_of(now: float) -> float:
        return wall0 + stamp_offset + (now - t0) * (1 + clock_ppm * 1e-6)

    def run() -> None:
        k = 0
        stamp = 0.0
        while not stop.is_set():
            deadline = t0 + k * TS
            time.sleep(max(0.0, deadline - time.monotonic()))
            msgs = []  # encoded first, then sent in a row: the reader is not kept waiting
            for kind in kinds:
                frame = enc.encode(_value(kind, k))
                data = frame.data
                if kind == "plant_state" and bad_crc_every and k % bad_crc_every == bad_crc_every - 1:
                    data = bytes([data[0] ^ 0xFF]) + data[1:]
                    sent["bad_crc"] += 1
                msgs.append(can.Message(arbitration_id=frame.arbitration_id, data=data, is_extended_id=False))
            for msg in msgs:
                if sent["frames"] % batch == 0:
                    stamp = stamp_of(time.monotonic())
                msg.timestamp = stamp
                bus.send(msg)
                sent["frames"] += 1
            if extra is not None and k % round(1 / (extra[1] * TS)) == 0:
                bus.send(
                    can.Message(
                        timestamp=stamp_of(time.monotonic()),
                        arbitration_id=extra[0],
                        data=b"\1\2\3",
                        is_extended_id=False,
                    )
                )
            k += 1

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        time.sleep(0.1)  # running before the probe listens
        yield sent
    finally:
        stop.set()
        thread.join(5)
        bus.shutdown()


def _json(capsys, *args: str) -> tuple[int, dict, str]:
    code = main(["probe", *args, "--duration", DURATION, "--json"])
    out = capsys.readouterr()
    return code, json.loads(out.out), out.err


@pytest.mark.timing
def test_probe_names_ids_rates_e2e_and_a_clock_without_drift(capsys):
    with sender("probe-all", extra=(0x300, 10.0)):
        code = main(["probe", "--bus", "virtual:probe-all", "--duration", DURATION])
    out = capsys.readouterr()
    assert code == 0, out.out + out.err
    text = out.out
    for line in ("0x120", "0x121", "0x122", "0x123", "0x300"):
        assert line in text
    assert "(not in the layout)" in text and "MISSING" not in text
    with sender("probe-json"):
        code, rep, err = _json(capsys, "--bus", "virtual:probe-json")
    assert code == 0, err
    by_id = {i["id"]: i for i in rep["ids"]}
    assert sorted(by_id) == [0x120, 0x121, 0x122, 0x123]
    for i in by_id.values():
        assert i["rate_hz"] == pytest.approx(100.0, rel=0.05)
        assert i["dlc"] == [8]
    for kind, m in rep["messages"].items():
        assert m["status"] == "present", kind
        assert m["crc_bad"] == 0 and m["crc_ok"] == m["frames"] >= 190
        assert m["counter"]["jumps"] == 0 and m["counter"]["repeated"] == 0
        assert m["counter"]["in_sequence"] == m["frames"] - 1
    clock = rep["clock"]
    assert clock["stamps"] and abs(clock["drift_ppm"]) < 50
    assert abs(clock["offset_s"]) < 0.01
    assert rep["ok"] is True and rep["missing"] == []


def test_probe_json_has_the_documented_keys(capsys):
    with sender("probe-keys"):
        code, rep, _ = _json(capsys, "--bus", "virtual:probe-keys", "--role", "controller")
    assert code == 0
    assert set(rep) >= {
        "bus", "duration_s", "frames", "layout", "role", "required", "ids", "messages", "clock",
        "interface", "error_frames", "last_error_frame", "receive_errors", "ok", "missing", "problems",
    }  # fmt: skip
    assert set(rep["ids"][0]) == {"id", "extended", "frames", "rate_hz", "dlc", "kind", "remote"}
    assert set(rep["messages"]["plant_state"]) >= {
        "kind", "value", "message", "id", "extended", "status", "frames", "valid", "rate_hz", "e2e",
        "crc_ok", "crc_bad", "wrong_length", "refused", "counter", "required",
    }  # fmt: skip
    assert set(rep["clock"]) == {
        "stamps", "points", "span_s", "offset_s", "drift_ppm", "spread_ms", "batched", "largest_batch",
        "backwards",
    }  # fmt: skip
    assert set(rep["interface"]) == {"interface", "channel", "state", "ip_link", "note"}
    assert rep["role"] == "controller" and rep["required"] == ["PlantState"]


def test_a_missing_message_is_exit_1_and_named(capsys):
    with sender("probe-missing", kinds=("plant_state", "fault_truth")):
        code = main(["probe", "--bus", "virtual:probe-missing", "--duration", DURATION])
        out = capsys.readouterr()
        assert code == 1
        assert "hil: missing: ActuatorCommand (0x121): no frame in 2 s" in out.err.splitlines()
        assert "hil: missing: ControllerStatus (0x123): no frame in 2 s" in out.err.splitlines()
        assert "MISSING" in out.out
        # What a controller needs is there; what a plant needs is not.
        assert (
            main(["probe", "--bus", "virtual:probe-missing", "--duration", "1", "--role", "controller"]) == 0
        )
        capsys.readouterr()
        code, rep, err = _json(capsys, "--bus", "virtual:probe-missing", "--role", "plant")
    assert code == 1 and rep["missing"] == ["ActuatorCommand"] and rep["ok"] is False
    assert err.strip() == "hil: missing: ActuatorCommand (0x121): no frame in 2 s"


@pytest.mark.timing
def test_a_frame_with_a_bad_crc_is_counted(capsys):
    with sender("probe-crc", kinds=("plant_state",), bad_crc_every=20) as sent:
        code, rep, _ = _json(capsys, "--bus", "virtual:probe-crc", "--role", "controller")
    assert code == 0
    m = rep["messages"]["plant_state"]
    assert 9 <= m["crc_bad"] <= 11  # one in 20 of ~200
    assert m["crc_ok"] + m["crc_bad"] == m["frames"]
    # the frame after a bad one is a counter jump of 2 for the probe
    assert m["counter"]["jumps"] == m["crc_bad"]
    assert sent["bad_crc"] >= m["crc_bad"]


def test_only_bad_frames_on_an_id_is_invalid_not_present(capsys):
    with sender("probe-allbad", kinds=("plant_state",), bad_crc_every=1):
        code, rep, err = _json(capsys, "--bus", "virtual:probe-allbad", "--role", "controller")
    assert code == 1
    assert rep["messages"]["plant_state"]["status"] == "invalid"
    assert "none valid (" in err and "bad CRC" in err


@pytest.mark.timing
def test_an_adapter_clock_fast_offset_and_batched_is_measured():
    """Stamps of a simulated adapter: 0.5 s ahead, 1000 ppm fast, 3 frames per stamp."""
    bus = can.Bus(interface="virtual", channel="probe-clock")
    try:
        with sender("probe-clock", clock_ppm=1000.0, stamp_offset=0.5, batch=3):
            rep = probe(bus, 2.0, role="both")
    finally:
        bus.shutdown()
    c = rep.clock
    assert c.drift_ppm == pytest.approx(1000.0, abs=50)
    assert c.offset_s == pytest.approx(0.5, abs=0.01)
    assert c.largest_batch == 3 and c.batched >= 0.6 * rep.frames
    assert rep.ok


@pytest.mark.timing
def test_the_probe_never_sends():
    bus = can.Bus(interface="virtual", channel="probe-silent")

    def refuse(*args, **kwargs):
        raise AssertionError("hil probe sent a frame")

    bus.send = refuse  # type: ignore[method-assign]
    try:
        with sender("probe-silent"):
            rep = probe(bus, 1.0)
    finally:
        bus.shutdown()
    assert rep.frames > 300


def test_lower_envelope_finds_the_line_under_jittered_points():
    rng = random.Random(1)
    pts = [(t * 0.01, 0.2 + 300e-6 * t * 0.01 + rng.expovariate(1 / 0.002)) for t in range(500)]
    a, b = lower_envelope(pts)
    assert b == pytest.approx(300e-6, abs=20e-6) and a == pytest.approx(0.2, abs=0.0005)
    assert lower_envelope([(1.0, 2.0)]) is None


def test_error_and_remote_frames_are_counted_not_taken_as_messages():
    an = Analyser()
    t = time.time()
    an.frame(can.Message(timestamp=t, arbitration_id=0x040, is_error_frame=True, data=bytes(8)), 0.0)
    an.frame(can.Message(timestamp=t, arbitration_id=0x120, is_remote_frame=True, dlc=8), 0.001)
    rep = an.report(1.0, "test", "both", None)
    assert rep.error_frames["bus_off"] == 1 and "bus-off" in rep.last_error_frame
    assert rep.ids[0].remote == 1 and rep.messages["plant_state"].status == "missing"


SJA1000 = """\
3: can0: <NOARP,UP,LOWER_UP,ECHO> mtu 16 qdisc pfifo_fast state UP mode DEFAULT group default qlen 10
    link/can  promiscuity 0  allmulti 0 minmtu 0 maxmtu 0
    can <LISTEN-ONLY> state ERROR-PASSIVE (berr-counter tx 0 rx 135) restart-ms 100
\t  bitrate 500000 sample-point 0.875
\t  tq 125 prop-seg 6 phase-seg1 7 phase-seg2 2 sjw 1 brp 1
\t  sja1000: tseg1 1..16 tseg2 1..8 sjw 1..4 brp 1..64 brp-inc 1
\t  clock 8000000
\t  re-started bus-errors arbit-lost error-warn error-pass bus-off
\t  0          412        0          1          1          0         numtxqueues 1 numrxqueues 1
    RX:  bytes packets errors dropped  missed   mcast
         48000    6000    412       3       0       0
    TX:  bytes packets errors dropped carrier collsns
             0       0      0       0       0       0
"""

VCAN_OLD = """\
5: vcan0: <NOARP,UP,LOWER_UP> mtu 72 qdisc noqueue state UNKNOWN mode DEFAULT group default qlen 1000
    link/can  promiscuity 0 minmtu 0 maxmtu 0
    vcan numtxqueues 1 numrxqueues 1 gso_max_size 65536 gso_max_segs 65535
    RX: bytes  packets  errors  dropped overrun mcast
    1600       200      0       0       0       0
    TX: bytes  packets  errors  dropped carrier collsns
    1600       200      0       0       0       0
"""


def test_ip_link_of_an_sja1000_and_of_vcan_is_parsed():
    ip = parse_ip_link(SJA1000)
    assert ip["link_state"] == "UP" and ip["qlen"] == 10
    assert ip["can_state"] == "ERROR-PASSIVE" and (ip["berr_tx"], ip["berr_rx"]) == (0, 135)
    assert ip["listen_only"] is True and ip["restart_ms"] == 100
    assert ip["bitrate"] == 500000 and ip["sample_point"] == 0.875
    assert ip["rx"]["errors"] == 412 and ip["rx"]["dropped"] == 3 and ip["tx"]["packets"] == 0
    vcan = parse_ip_link(VCAN_OLD)
    assert vcan["link_state"] == "UNKNOWN" and "can_state" not in vcan
    assert vcan["rx"] == {"bytes": 1600, "packets": 200, "errors": 0, "dropped": 0, "overrun": 0, "mcast": 0}


def test_usage_and_bus_errors_are_exit_2(capsys):
    assert main(["probe", "--bus", "virtual:x", "--duration", "0"]) == 2
    assert main(["probe", "--bus", "nosuch:0", "--duration", "1"]) == 2
    assert main(["probe", "--bus", "socketcan:can9", "--duration", "1"]) == 2
    assert main(["probe", "--bus", "mavlink", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "--duration must be > 0" in err and "no network interface 'can9'" in err
    with pytest.raises(SystemExit) as exc:
        main(["probe"])
    assert exc.value.code == 2
