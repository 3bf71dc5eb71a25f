"""The receive side on a hostile bus: counter window, re-synchronisation, plausibility,
babbling, and a fuzz of foreign, forged, reordered and replayed frames."""

from __future__ import annotations

import random

import pytest

from hil.links.can.codec import Decoder, Encoder, e2e_crc
from hil.links.can.layout import FrameIds
from hil.links.checks.babble import BabbleMonitor, BabbleSettings
from hil.links.checks.e2e import E2ESettings, SequenceSettings
from hil.links.checks.plausibility import PlausibilitySettings
from hil.values import KINDS, ActuatorCommand, ControllerStatus, FaultTruth, PlantState

TS = 0.01
IDS = FrameIds()


DEFAULT_PLAUSIBILITY = PlausibilitySettings()


def realtime_decoder(plausibility: PlausibilitySettings | None = DEFAULT_PLAUSIBILITY) -> Decoder:
    """A decoder set up as a real-time node's port (window 3, 2 frames to synchronise)."""
    sequence = E2ESettings().sequence(KINDS, lockstep=False, period=TS)
    return Decoder(IDS, sequence=sequence, plausibility=plausibility)


def with_counter(can_id: int, data: bytes, alive: int) -> bytes:
    """The frame re-stamped with another counter and a correct CRC: a forgery by someone
    who knows the DBC."""
    body = bytearray(data)
    body[1] = (body[1] & 0xF0) | alive
    body[0] = e2e_crc(can_id, bytes(body))
    return bytes(body)


def feed(dec: Decoder, frames, t0: float = 0.0):
    return [dec.decode(f.arbitration_id, f.data, now=t0 + i * TS) for i, f in enumerate(frames)]


def states(n: int, enc: Encoder | None = None):
    enc = enc or Encoder(IDS)
    return [enc.encode(PlantState(0.01 * i, -0.02 * i)) for i in range(n)]


# ------------------------------------------------------------------ counter window


def test_first_state_is_used_only_when_the_next_one_confirms_its_sequence():
    r = feed(realtime_decoder(), states(3))
    assert [x.reject for x in r] == ["sync", None, None]
    assert [x.status for x in r[1:]] == ["ADOPTED", "OK"]


def test_counter_step_beyond_the_window_is_wrong_sequence_and_does_not_move_the_reference():
    dec = realtime_decoder()
    f = states(10)
    feed(dec, f[:2])
    jump = dec.decode(f[6].arbitration_id, f[6].data, now=0.02)  # delta 5 > 3
    assert jump.reject == "wrong_sequence" and jump.value is None
    nxt = dec.decode(f[2].arbitration_id, f[2].data, now=0.03)  # the genuine next one
    assert nxt.ok and nxt.status == "OK" and nxt.lost == 0
    assert dec.stats["wrong_sequence"] == 1 and dec.stats["lost"] == 0


def test_frames_lost_within_the_window_are_counted_and_the_next_is_used():
    dec = realtime_decoder()
    f = states(8)
    feed(dec, f[:2])
    r = dec.decode(f[4].arbitration_id, f[4].data, now=0.05)  # 2 and 3 lost
    assert r.ok and r.status == "OKSOMELOST" and r.lost == 2 and dec.stats["lost"] == 2


def test_reordered_frame_is_refused_and_counts_no_loss():
    dec = realtime_decoder()
    f = states(6)
    feed(dec, f[:3])
    late = [dec.decode(f[i].arbitration_id, f[i].data, now=0.03) for i in (4, 3)]  # 4 overtakes 3
    assert late[0].ok and late[0].lost == 1
    assert late[1].reject == "wrong_sequence"  # delta 15: older than the newest
    assert dec.stats["lost"] == 1


def test_same_counter_is_a_repeat_only_with_the_same_bytes():
    dec = realtime_decoder()
    f = states(2)
    feed(dec, f)
    assert dec.decode(f[1].arbitration_id, f[1].data, now=0.02).reject == "stale"
    forged = Encoder(IDS)
    for _ in range(2):
        other = forged.encode(PlantState(0.5, 0.5))  # second one: counter 1 again, other values
    assert other.alive == f[1].alive
    assert dec.decode(other.arbitration_id, other.data, now=0.02).reject == "wrong_sequence"


def test_restarted_sender_is_followed_again_once_the_old_sequence_is_silent():
    dec = realtime_decoder()
    feed(dec, states(5))  # reference at counter 4
    restarted = states(20, Encoder(IDS))[10:]  # a new sender: counters 10, 11, ... (delta 6)
    # First frame 5 periods after the old stream's last: out of sequence, then adopted.
    r = feed(dec, restarted[:3], t0=0.09)
    assert [x.reject for x in r] == ["wrong_sequence", None, None]
    assert r[1].status == "ADOPTED" and r[2].status == "OK"


def test_a_second_sequence_is_never_adopted_while_the_genuine_one_lives():
    dec = realtime_decoder()
    genuine = states(40)
    used = []
    for i in range(30):
        t = i * TS
        g = genuine[i]
        used.append(dec.decode(g.arbitration_id, g.data, now=t).ok)
        if i < 2:
            continue  # at start nothing tells a forger from the sender: first to confirm wins
        # Two forged copies 8 and 9 counters ahead, plausible values and valid CRCs: a chain
        # that stays in sequence with itself from one period to the next, never with the
        # genuine reference.
        for m in (8, 9):
            forged = with_counter(g.arbitration_id, g.data, (g.alive + m) & 0xF)
            assert dec.decode(g.arbitration_id, forged, now=t + 0.003).reject == "wrong_sequence"
    assert used == [False] + [True] * 29


def test_lockstep_start_is_confirmed_by_the_plants_resend_of_the_same_frame():
    dec = Decoder(IDS, sequence=E2ESettings().sequence(KINDS, lockstep=True, period=0.05))
    first = states(1)[0]
    assert dec.decode(first.arbitration_id, first.data, now=0.0).reject == "sync"
    again = dec.decode(first.arbitration_id, first.data, now=0.05)  # re-sent: same counter, same bytes
    assert again.ok and again.status == "ADOPTED"


def lockstep_decoder() -> Decoder:
    """A decoder set up as a lockstep node's port (re-send interval 0.05 s)."""
    return Decoder(IDS, sequence=E2ESettings().sequence(KINDS, lockstep=True, period=0.05))


def test_lockstep_first_sequence_is_never_taken_from_a_flood_that_knows_the_dbc():
    """A flood running before the first genuine state: 2000 random states with valid CRCs and
    consecutive counters (what the counter check alone would adopt at the second frame) never
    build a sequence, as none is a byte-identical copy; the plant's first state, sent twice,
    is adopted at its copy, with its own values."""
    dec = lockstep_decoder()
    rng = random.Random(3)
    first = Encoder(IDS).encode(PlantState(0.5, -0.25))
    t = 0.0
    for i in range(2000):
        body = with_counter(first.arbitration_id, rng.randbytes(8), i & 0xF)
        r = dec.decode(first.arbitration_id, body, now=t)
        assert not r.ok
        t += 0.0005
    assert dec.stats["accepted"] == 0
    assert dec.decode(first.arbitration_id, first.data, now=t).reject == "sync"
    adopted = dec.decode(first.arbitration_id, first.data, now=t)
    assert adopted.status == "ADOPTED" and adopted.value == PlantState(0.5, -0.25)


def test_lockstep_reference_that_keeps_re_sending_is_never_replaced():
    """While the plant re-sends its state (waiting for an answer), each copy refreshes the
    reference: a forged pair (byte-identical copies of a frame 5 counters ahead, valid CRC)
    arriving 1.5 s into the wait is refused; 1 s after the re-sends stop, its next copy is
    adopted (a restarted sender is followed again)."""
    dec = lockstep_decoder()
    genuine = states(1)[0]
    assert dec.decode(genuine.arbitration_id, genuine.data, now=0.0).reject == "sync"
    assert dec.decode(genuine.arbitration_id, genuine.data, now=0.0).ok
    for i in range(1, 41):  # re-sent every 0.05 s for 2 s
        assert dec.decode(genuine.arbitration_id, genuine.data, now=0.05 * i).reject == "stale"
        if i == 30:
            forged = with_counter(genuine.arbitration_id, genuine.data, 5)
            pair = [dec.decode(genuine.arbitration_id, forged, now=1.5 + d).reject for d in (0.001, 0.002)]
            assert pair == ["wrong_sequence", "wrong_sequence"]
    later = dec.decode(genuine.arbitration_id, forged, now=3.0)  # a third copy, 1 s after the last re-send
    assert later.ok and later.status == "ADOPTED"


def test_lockstep_plant_refuses_commands_that_do_not_answer_its_state_before_the_counter_check():
    """With ``expect`` (the plant waits for the answer to its state of counter 1), a forged
    command with the next counter and a valid CRC but another answer is refused as
    ``unexpected`` and does not move the reference: the genuine answer is then taken as OK."""
    dec = lockstep_decoder()
    enc = Encoder(IDS)
    first = enc.encode(ActuatorCommand(0.5, 0, 0))
    for _ in range(2):
        dec.decode(first.arbitration_id, first.data, now=0.0)
    dec.expect("actuator_command", lambda cmd: cmd.ack_alive == 1)
    genuine = enc.encode(ActuatorCommand(0.6, 1, 1))
    forger = Encoder(IDS)
    forger.encode(ActuatorCommand(0.5, 0, 0))
    forged = forger.encode(ActuatorCommand(0.6, 7, 1))  # the genuine answer's counter, another answer
    assert forged.alive == genuine.alive == 1
    assert dec.decode(forged.arbitration_id, forged.data, now=0.01).reject == "unexpected"
    answer = dec.decode(genuine.arbitration_id, genuine.data, now=0.02)
    assert answer.ok and answer.status == "OK" and answer.value.u == 0.6
    assert dec.stats["unexpected"] == 1 and dec.stats["wrong_sequence"] == 0


def test_fault_truth_is_used_from_its_first_frame_in_both_modes():
    for lockstep in (False, True):
        dec = Decoder(IDS, sequence=E2ESettings().sequence(KINDS, lockstep, period=TS))
        f = Encoder(IDS).encode(FaultTruth(0.25, 0))
        assert dec.decode(f.arbitration_id, f.data, now=0.0).ok


def test_window_settings_are_checked():
    with pytest.raises(ValueError, match="max_delta = 15"):
        SequenceSettings(max_delta=15)
    with pytest.raises(ValueError, match="sync_frames = 0"):
        E2ESettings(sync_frames=0)


# ------------------------------------------------------------------ plausibility


def synced(dec: Decoder, enc: Encoder, value, n: int = 2):
    return [dec.decode(*(lambda f: (f.arbitration_id, f.data))(enc.encode(value)), now=i * TS) for i in range(n)]


def test_state_outside_its_limits_is_implausible_and_not_used():
    dec, enc = realtime_decoder(), Encoder(IDS)
    synced(dec, enc, PlantState(0.0, 0.0))
    far = enc.encode(PlantState(50.5, 0.0))
    assert dec.decode(far.arbitration_id, far.data, now=0.02).reject == "implausible"
    assert dec.stats["implausible"] == 1


def test_state_change_per_sample_is_limited_and_scaled_by_lost_frames():
    p = PlausibilitySettings(dx1_rate=10.0, dx2_rate=10.0)  # 0.1 per sample at Ts 0.01
    dec, enc = realtime_decoder(p), Encoder(IDS)
    synced(dec, enc, PlantState(0.0, 0.0))
    jump = enc.encode(PlantState(0.15, 0.0))
    assert dec.decode(jump.arbitration_id, jump.data, now=0.02).reject == "implausible"
    # The same change two counter steps after the last accepted one (one lost) is plausible.
    two = enc.encode(PlantState(0.15, 0.0))
    r = dec.decode(two.arbitration_id, two.data, now=0.03)
    assert r.ok and r.lost == 1


def test_command_cycle_must_advance_and_u_change_is_limited_except_for_safe_commands():
    p = PlausibilitySettings(du_rate=100.0, max_skipped_cycles=5)  # 1.0 per sample
    dec, enc = realtime_decoder(p), Encoder(IDS)

    def cmd(u, cycle, safe=False, t=0.0):
        f = enc.encode(ActuatorCommand(u, 0, cycle, safe))
        return dec.decode(f.arbitration_id, f.data, now=t)

    assert cmd(0.0, 10).reject == "sync" and cmd(0.5, 11).ok
    assert cmd(0.5, 40).reject == "implausible"  # 29 cycles on for one counter step
    assert cmd(0.6, 13).ok  # counter delta 2 (one refused), cycle +2
    assert cmd(5.0, 14).reject == "implausible"  # u jumps by 4.4 > 1.0 per sample
    assert cmd(0.0, 15, safe=True).ok  # safe: u not compared
    assert cmd(9.0, 16).ok  # leaving SAFE is a legitimate jump


def test_fault_truth_step_must_advance_with_the_counter():
    dec, enc = realtime_decoder(), Encoder(IDS)
    a, b, c = (enc.encode(FaultTruth(0.0, s)) for s in (100, 101, 500))
    assert dec.decode(a.arbitration_id, a.data, now=0).ok and dec.decode(b.arbitration_id, b.data, now=0.01).ok
    assert dec.decode(c.arbitration_id, c.data, now=0.02).reject == "implausible"


def test_plausibility_ranges_must_be_ordered():
    with pytest.raises(ValueError, match=r"x1 = \[1.0, -1.0\]"):
        PlausibilitySettings(x1=(1.0, -1.0))


# ------------------------------------------------------------------ babbling


def test_babbling_starts_when_an_id_carries_more_than_twice_its_genuine_rate_and_ends_after():
    m = BabbleMonitor(BabbleSettings(window=10, factor=2.0))
    changes = []
    t = 0.0
    for _ in range(50):  # genuine alone: 1 frame per 10 ms
        t += TS
        changes.append(m.frame(t, accepted=True))
    for _ in range(100):  # a flood: 20 foreign frames per genuine one
        t += TS
        changes.append(m.frame(t, accepted=True))
        for j in range(20):
            changes.append(m.frame(t + j * 5e-4, accepted=False))
    for _ in range(50):
        t += TS
        changes.append(m.frame(t, accepted=True))
    events = [c for c in changes if c]
    assert events == ["start", "end"] and m.onsets == 1
    assert not m.babbling


def test_a_silent_genuine_sender_does_not_hide_babbling():
    m = BabbleMonitor(BabbleSettings(window=10, factor=2.0))
    verdicts = [m.frame(i * 5e-4, accepted=False) for i in range(21)]
    assert verdicts[-1] == "start" and m.rate == pytest.approx(21 / (20 * 5e-4))


# ------------------------------------------------------------------ fuzz


def _forged(kind: str, alive: int, rng: random.Random) -> tuple[int, bytes]:
    """Random signals with this counter and a correct CRC."""
    can_id = getattr(IDS, kind)
    return can_id, with_counter(can_id, rng.randbytes(8), alive)


GENUINE = {
    "plant_state": lambda k: PlantState(0.5 * (1 - k / 3000), -0.2 + k * 1e-4),
    "actuator_command": lambda k: ActuatorCommand(3.0 - k * 1e-3, k & 0xF, k),
    "fault_truth": lambda k: FaultTruth(0.01 * (k % 50), k),
    "controller_status": lambda k: ControllerStatus("RUN", 0.0, 0.0, 0),
}


@pytest.mark.parametrize("kind", KINDS)
def test_fuzz_nothing_is_accepted_that_the_genuine_sender_did_not_send_in_order(kind):
    """100,000 random frames, 2,000 CRC-valid forged frames with wrong counters, and reordered
    and replayed genuine frames, interleaved with a genuine stream of 2,000 frames."""
    rng = random.Random(20261214 + KINDS.index(kind))
    dec, enc = realtime_decoder(), Encoder(IDS)
    genuine = [enc.encode(GENUINE[kind](k)) for k in range(2000)]
    can_id = getattr(IDS, kind)
    accepted: list[int] = []  # genuine index of every accepted frame
    offered = {"random": 0, "forged": 0, "replayed": 0}
    t = 0.0

    def offer(data: bytes, index: int | None, source: str) -> None:
        r = dec.decode(can_id, data, now=t)
        if r.ok:
            assert index is not None, f"{source} frame accepted: {r}"
            accepted.append(index)

    for i in range(len(genuine)):
        t += TS
        order = [i + 1, i] if i % 7 == 3 and i + 1 < len(genuine) else [i]  # i + 1 overtakes i
        for j in order:
            offer(genuine[j].data, j, "genuine")
        t += 1e-4
        for _ in range(50):
            offer(rng.randbytes(8), None, "random")
        offered["random"] += 50
        newest = accepted[-1] if accepted else 0
        wrong = (genuine[newest].alive + rng.randint(4, 15)) & 0xF  # outside the window of 3
        offer(with_counter(can_id, rng.randbytes(8), wrong), None, "forged")
        old = rng.randrange(max(0, newest - 12), newest + 1)
        offer(genuine[old].data, old, "replayed")  # accepted only if never used: then in order
        offered["forged"] += 1
        offered["replayed"] += 1
    assert offered == {"random": 100_000, "forged": 2000, "replayed": 2000}
    # Every accepted frame is genuine, each once, in the order it was sent.
    assert accepted == sorted(set(accepted))
    assert len(accepted) >= 1700  # reordering and the start cost a few, nothing else
    assert dec.stats["bad_crc"] >= 99_000


def test_a_flood_cannot_hold_a_node_inside_receive_past_its_deadline():
    import can

    from hil.links.can.port import CanPort

    flooder = can.Bus(interface="virtual", channel="flood-receive")
    node_bus = can.Bus(interface="virtual", channel="flood-receive")
    try:
        rng = random.Random(3)
        for _ in range(5000):  # queued faster than anyone decodes
            flooder.send(can.Message(arbitration_id=0x120, is_extended_id=False, data=rng.randbytes(8)))
        port = CanPort(node_bus, accepts=("plant_state",))
        assert port.receive(0.0) is None
        assert port.received == CanPort.DRAIN_AFTER_DEADLINE == 64  # then it gave up
        assert port.receive(0.0) is None and port.received == 128
    finally:
        flooder.shutdown()
        node_bus.shutdown()
