"""Change limits per second (issue 17 item 2): ``[hil.plausibility]`` dx1_rate, dx2_rate and
du_rate are rates, judged over the samples between two frames times the senders' Ts.

* the rate check at several Ts, on the limit and one ulp beyond it, with lost frames and
  with a controller overrun (Cycle advanced by more than the counter);
* Ts = 0.01 decides every frame as the per-sample limits of before (dx 1.0, du 20.0), on a
  grid of changes around every multiple of the limits, and a lockstep run's cycle records are
  bit-identical to ``hil sim --codec`` and to a run with the per-sample check of before;
* Sec. 5.2 at Ts = 0.05 and 0.02: in lockstep (the whole 30 s, criteria as in ``hil sim``, to
  the digit) and in real time over udp (10 s, in the private namespace): 0 genuine frames
  refused, 0 SAFE in lockstep (in real time SAFE only in a pause the witness saw);
* the per-sample keys of before are refused in one line saying what to write;
* a refused frame's record names signal, value, change and limit, and so does a
  rate-limited ``implausible`` event.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import can
import pytest

import hil.links.can.codec as can_codec
import hil.links.checks.plausibility as plaus
from hil.errors import ConfigError
from hil.links.can.codec import Decoder, Encoder
from hil.links.can.port import CanPort, ReceiveSettings
from hil.links.checks.e2e import SequenceSettings
from hil.links.checks.plausibility import PlausibilitySettings, plausible_step, step_violation
from hil.log.reader import read_log
from hil.log.recorder import CAN_FRAME_FIELDS, TOPIC_FRAMES, Recorder, schema_of
from hil.scenario.config import load_scenario
from hil.values import ActuatorCommand, PlantState
from tests.conftest import CONFIGS, ROOT
from tests.netns_guard import require_private_netns
from tests.witness import Witness, own_lateness

SEC52 = CONFIGS / "paper_sec5_2.toml"
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
SUBSTEPS_PER_S = 1000  # the file's RK4 step, 1 ms, kept at every Ts


def old_step(kind: str, value, prev, delta: int, dx1=1.0, dx2=1.0, du=20.0, skipped=100) -> bool:
    """The per-sample check of before (hil 42e0d8e), defaults dx1 = dx2 = 1.0, du = 20.0."""
    if kind == "plant_state":
        return abs(value.x1 - prev.x1) <= delta * dx1 and abs(value.x2 - prev.x2) <= delta * dx2
    if kind == "actuator_command":
        gap = (value.cycle - prev.cycle) % (1 << 16)
        if not delta <= gap <= delta + skipped:
            return False
        return value.safe or prev.safe or abs(value.u - prev.u) <= delta * du
    if kind == "fault_truth":
        return (value.step - prev.step) % (1 << 24) == delta
    if kind == "controller_status":
        return 0 <= value.overruns - prev.overruns <= skipped
    return True


def sec52_at(tmp_path: Path, ts: float, duration: float | None = None, criteria: str | None = None) -> Path:
    """Sec. 5.2 at ``ts`` (the same 1 ms RK4 step), optionally shorter with other criteria."""
    text = SEC52.read_text()
    sub = round(ts * SUBSTEPS_PER_S)
    new = text.replace("ts = 0.01 ", f"ts = {ts} ").replace("substeps = 10 ", f"substeps = {sub} ")
    if duration is not None:
        new = new.replace("duration = 30.0 ", f"duration = {duration} ")
    if criteria is not None:
        new = new[: new.index("[[criteria]]")] + criteria
    assert new.count(f"ts = {ts} ") == 1 and (duration is None or f"duration = {duration} " in new)
    path = tmp_path / f"sec52_ts{ts}.toml"
    path.write_text(new)
    return path


def hil(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hil", *args], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=timeout
    )


def criteria_lines(out: str) -> list[str]:
    return [line.strip() for line in out.splitlines() if re.match(r"\s+(PASS|FAIL|SKIP)", line)]


# --------------------------------------------------------------------------------------
# the check


@pytest.mark.parametrize("ts", [0.001, 0.01, 0.02, 0.05, 0.1])
def test_state_rate_is_judged_over_counter_steps_times_ts(ts):
    p = PlausibilitySettings(period=ts)  # dx2_rate 100 per s
    prev = PlantState(0.0, 0.0)
    for n in (1, 2, 5):  # n - 1 frames lost in between
        limit = n * (100.0 * ts)
        on = PlantState(0.0, limit)
        beyond = PlantState(0.0, math.nextafter(limit, math.inf))
        assert plausible_step(p, "plant_state", on, prev, n)
        bad = step_violation(p, "plant_state", beyond, prev, n)
        assert bad is not None and bad.signal == "x2" and bad.change > limit and bad.samples == n
        assert plausible_step(p, "plant_state", PlantState(-limit, 0.0), prev, n)  # x1 alike
        assert not plausible_step(p, "plant_state", PlantState(-1.01 * limit, 0.0), prev, n)


@pytest.mark.parametrize("ts", [0.01, 0.02, 0.05])
def test_command_rate_is_judged_over_the_controllers_cycles(ts):
    p = PlausibilitySettings(period=ts)  # du_rate 2000 per s
    prev = ActuatorCommand(0.0, 0, 100)
    per_cycle = 2000.0 * ts
    assert plausible_step(p, "actuator_command", ActuatorCommand(per_cycle, 0, 101), prev, 1)
    assert not plausible_step(p, "actuator_command", ActuatorCommand(1.001 * per_cycle, 0, 101), prev, 1)
    # An overrun skipped a cycle: Cycle + 2 for one counter step, two periods to change in.
    assert plausible_step(p, "actuator_command", ActuatorCommand(1.9 * per_cycle, 0, 102), prev, 1)
    assert not plausible_step(p, "actuator_command", ActuatorCommand(2.1 * per_cycle, 0, 102), prev, 1)
    # Safe commands, and the first after one, stay exempt.
    assert plausible_step(p, "actuator_command", ActuatorCommand(400.0, 0, 101, safe=True), prev, 1)
    bad = step_violation(p, "actuator_command", ActuatorCommand(5.0, 0, 400), prev, 1)
    assert bad is not None and bad.signal == "Cycle" and bad.change == 300


def test_at_ts_0_01_every_decision_is_that_of_the_per_sample_limits_of_before():
    """The default rates x 0.01 are 1.0 and 20.0 to the bit, and n x (rate x Ts) is n x 1.0:
    a grid of changes at, one ulp either side of and around every multiple n = 1..14 of the
    limits gets the same accept/reject from both checks."""
    p = PlausibilitySettings()
    assert p.period == 0.01 and p.per_sample("dx1_rate") == 1.0 and p.per_sample("du_rate") == 20.0
    decisions = 0
    for n in range(1, 15):
        for base in (0.0, 0.3, -7.25, 1e-5 * 123457):
            for lim_x, lim_u in ((n * 1.0, n * 20.0),):
                for scale in (0.5, 0.999999, 1.0, 1.000001, 2.0):
                    for ulp in (-math.inf, None, math.inf):
                        dx = lim_x * scale if ulp is None else math.nextafter(lim_x * scale, ulp)
                        du = lim_u * scale if ulp is None else math.nextafter(lim_u * scale, ulp)
                        for sign in (1.0, -1.0):
                            a, b = PlantState(base, base), PlantState(base + sign * dx, base - sign * dx / 3)
                            assert plausible_step(p, "plant_state", b, a, n) == old_step("plant_state", b, a, n)
                            c = ActuatorCommand(base, 0, 7)
                            d = ActuatorCommand(base + sign * du, 0, 7 + n)
                            assert plausible_step(p, "actuator_command", d, c, n) == old_step(
                                "actuator_command", d, c, n
                            )
                            decisions += 2
    assert decisions == 14 * 4 * 5 * 3 * 2 * 2


def test_at_ts_0_01_a_lockstep_run_is_bit_identical_to_hil_sim_and_to_the_per_sample_check(
    tmp_path, monkeypatch
):
    """A lockstep run at Ts = 0.01 (3 s): its cycle records equal ``hil sim --codec``'s samples
    to the bit, with the rate check and with the per-sample check of before put in its place."""
    from hil.links.can.bus import parse_bus_spec
    from hil.nodes.runner import run_hil
    from hil.sim.simulate import simulate

    sc = load_scenario(SEC52)

    def run(tag: str) -> list[tuple]:
        records: list[dict] = []
        outcome, code = run_hil(sc, parse_bus_spec(f"virtual:rate-{tag}"), True, 3.0, hooks={"on_cycle": records.append})
        assert code == 0 and outcome.stats.safe_cycles == 0 and outcome.port.stats["implausible"] == 0
        return [(r["cycle"], r["x1"], r["x2"], r["u"], r["s"], r["fhat"]) for r in records]

    rates = run("rates")
    calls = []

    def per_sample(p, kind, value, prev, delta):
        calls.append(kind)
        return None if old_step(kind, value, prev, delta) else plaus.Implausible(kind, 0.0, "old")

    monkeypatch.setattr(can_codec, "step_violation", per_sample)
    before = run("per-sample")
    assert len(calls) > 600 and rates == before and len(rates) == 300
    offline: list[dict] = []  # hil sim --codec: the offline loop through the same codec
    simulate(replace(sc, duration=3.0), codec="can", on_cycle=offline.append)
    assert [(r["cycle"], r["x1"], r["x2"], r["u"], r["s"], r["fhat"]) for r in offline] == rates


# --------------------------------------------------------------------------------------
# Sec. 5.2 at Ts = 0.05 and 0.02


@pytest.mark.parametrize("ts", [0.05, 0.02])
def test_sec52_lockstep_refuses_no_genuine_frame_and_meets_the_criteria_as_hil_sim(tmp_path, ts, monkeypatch, capsys):
    """The whole 30 s in lockstep (plant and controller in this process, the virtual bus):
    neither end refuses a frame but the lockstep re-sends' copies, 0 SAFE, and the criteria
    are those of ``hil sim --codec`` to the digit. Per sample (dx2 = 1.0) the first state at
    Ts = 0.05 (x2 -1 -> -2.116) was refused and the plant gave up after 37 re-sends."""
    from hil.cli import main

    cfg = sec52_at(tmp_path, ts)
    sim = hil("sim", str(cfg), "--codec")
    assert sim.returncode == 0 and len(criteria_lines(sim.stdout)) == 6
    refused: list[tuple[str | None, str]] = []
    reject = Decoder._reject

    def counted(self, kind, reason, alive=None, why=None):
        refused.append((kind, reason))
        return reject(self, kind, reason, alive, why)

    monkeypatch.setattr(Decoder, "_reject", counted)
    assert main(["run", str(cfg), "--bus", f"virtual:rate-{ts}", "--lockstep", "--no-log"]) == 0
    out = capsys.readouterr().out
    assert criteria_lines(out) == criteria_lines(sim.stdout)
    cycles = round(30.0 / ts)
    assert f"cycles: {cycles} run, {cycles} with a fresh state, 0 overrun (skipped), 0 in SAFE" in out
    # Only the first frame of each sequence held back (sync), copies of re-sent states (stale)
    # and the controller's repeated answer to one (unexpected: it answers the older state).
    assert {reason for _, reason in refused} <= {"stale", "sync", "unexpected"}, refused
    assert refused.count(("plant_state", "sync")) <= 1 and refused.count(("actuator_command", "sync")) <= 1


REALTIME_CRITERIA = """
[[criteria]]
metric = "max_abs_y"
start = 8.0
end = 10.0
max = 0.05
controller = "anneftcs"

[[criteria]]
metric = "max_abs_x2"
start = 0.0
end = 10.0
max = 5.0
controller = "anneftcs"
"""


@pytest.mark.timing
def test_sec52_real_time_over_udp_at_ts_0_05_and_0_02_refuses_no_genuine_frame(tmp_path):
    """10 s real time each, one after the other (one udp group): neither end refuses a frame,
    the criteria pass as in ``hil sim`` of the same file; a SAFE cycle is only one the
    watchdog started in a pause of the machine (the witness's, over 2 Ts), never a refused
    state, and hil's own late wake-ups and overruns are within the witness's."""
    require_private_netns()
    for ts in (0.05, 0.02):
        cfg = sec52_at(tmp_path, ts, duration=10.0, criteria=REALTIME_CRITERIA)
        sim = hil("sim", str(cfg), "--codec")
        assert sim.returncode == 0 and criteria_lines(sim.stdout)[0].startswith("PASS")
        log = tmp_path / f"rt{ts}.mcap"
        with Witness(ts) as w:  # no wall-clock bound on the run: its steps are counted, the call's timeout ends a hang
            run = hil("run", str(cfg), "--bus", "udp", "--log", str(log), timeout=60)
        pauses = w.pauses
        assert pauses is not None
        out = f"{pauses}\n{run.stdout}{run.stderr}"
        assert run.returncode == 0, out
        assert all(line.startswith("PASS") for line in criteria_lines(run.stdout)), run.stdout
        assert len(criteria_lines(run.stdout)) == 2
        assert pauses.own_excess(own_lateness(run.stdout, run.stderr)) == {}, out
        plant = re.search(r"plant: (\d+) steps, .* (\d+) frames rejected", run.stdout + run.stderr)
        assert plant is not None and int(plant[1]) == round(10.0 / ts) and int(plant[2]) == 0, run.stdout
        contents = read_log(log)
        frames = contents.summary["frames"]
        refused = {k: v for k, v in frames.items() if k not in ("sent", "received", "accepted", "lost", "sync", "babbling_onsets") and v}
        assert refused == {} and frames["sync"] <= 2, frames
        assert not [f for f in contents.frames if f.get("reject") == "implausible"]
        timing = contents.summary["timing"]
        entered = [e for e in contents.events if e["kind"] == "mode" and "-> SAFE" in e["message"]]
        # A pause over 2 Ts can leave the newest state older than the 3 Ts watchdog: its
        # cycles and recover_cycles (5) in SAFE, entered by the watchdog; a quiet machine, none.
        assert timing["safe_cycles"] <= 6 * pauses.long and all("watchdog" in e["message"] for e in entered), out
        print(f"ts {ts}: {timing['cycles']} cycles, {timing['safe_cycles']} SAFE, {timing['overruns']} overruns, "
              f"frames {frames['accepted']} accepted, 0 refused; {pauses}")  # fmt: skip


# --------------------------------------------------------------------------------------
# keys


@pytest.mark.parametrize(
    "ts,line,expected",
    [
        (0.05, "dx2 = 1.0", "write dx2_rate = 20 (per second: dx2 / ts at ts = 0.05)"),
        (0.01, "dx1 = 0.5", "write dx1_rate = 50 (per second: dx1 / ts at ts = 0.01)"),
        (0.02, "du = 20.0", "write du_rate = 1000 (per second: du / ts at ts = 0.02)"),
    ],
)
def test_the_per_sample_keys_of_before_are_refused_saying_what_to_write(tmp_path, ts, line, expected):
    cfg = sec52_at(tmp_path, ts)
    cfg.write_text(cfg.read_text() + f"\n[hil.plausibility]\n{line}\n")
    with pytest.raises(ConfigError) as err:
        load_scenario(cfg)
    msg = str(err.value)
    assert "\n" not in msg and f"[hil.plausibility] {line.split()[0]}: a change per sample is no longer read" in msg
    assert msg.endswith(expected)


def test_rate_keys_load_and_reach_the_ports_with_the_scenarios_ts(tmp_path):
    from hil.links.open import receive_settings

    cfg = sec52_at(tmp_path, 0.05)
    cfg.write_text(cfg.read_text() + "\n[hil.plausibility]\ndx1_rate = 40.0\ndx2_rate = 60\ndu_rate = 900.0\n")
    sc = load_scenario(cfg)
    p = sc.hil.plausibility
    assert (p.dx1_rate, p.dx2_rate, p.du_rate) == (40.0, 60.0, 900.0)
    for lockstep in (True, False):
        got = receive_settings(sc, lockstep, ("plant_state",)).plausibility
        assert got.period == 0.05 and got.per_sample("dx2_rate") == 60 * 0.05
    bad = tmp_path / "bad.toml"
    bad.write_text(cfg.read_text().replace("du_rate = 900.0", "du_rate = -1.0"))
    with pytest.raises(ConfigError, match=r"\[hil.plausibility\]: bad value for 'du_rate': expected a rate of change per s > 0"):
        load_scenario(bad)


# --------------------------------------------------------------------------------------
# what a refused frame says


def test_a_refused_state_names_signal_value_change_and_limit_in_its_record_and_an_event(tmp_path):
    """At Ts = 0.05 with dx2_rate = 20 per s (1.0 per sample, the limit of before): the jump
    of x2 by 1.1157 in one sample is refused; the frame record's ``detail`` and the ``implausible`` event say
    x2, its value, the change in 0.05 s and the limit. Five refusals within 1 s: one event,
    the next says how many were held back."""
    frames: list[dict] = []
    events: list[dict] = []
    clock = [100.0]
    tx = can.Bus(interface="virtual", channel="rate-detail", receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel="rate-detail", receive_own_messages=False)
    p = PlausibilitySettings(dx2_rate=20.0, period=0.05)
    port = CanPort(rx, ("plant_state",), on_frame=frames.append, on_event=events.append,
                   receive=ReceiveSettings(SequenceSettings(max_delta=10, sync_frames=1), p), clock=lambda: clock[0],
                   arrival=lambda msg, read: read)  # fmt: skip
    enc = Encoder()
    try:

        def send(x2: float) -> None:
            tx.send(enc.encode(PlantState(1.0, x2)).to_message(time.time()))

        send(-1.0)
        assert port.receive(1.0).value.x2 == -1.0
        for i in range(5):  # a refused frame's counter counts as lost: the next has one more Ts
            clock[0] += 0.1
            send(-2.11574 - i)
            assert port.receive(0.05) is None
        clock[0] += 1.0
        send(-7.11574)
        assert port.receive(0.05) is None
    finally:
        rx.shutdown()
        tx.shutdown()
    refused = [f for f in frames if f["reject"] == "implausible"]
    assert len(refused) == 6 and port.stats["implausible"] == 6
    detail = refused[0]["detail"]
    assert detail == "x2 = -2.11574: change 1.11574 in 0.05 s (1 x 0.05 s), limit 1 (dx2_rate = 20 per s)"
    last = "x2 = -7.11574: change 6.11574 in 0.3 s (6 x 0.05 s), limit 6 (dx2_rate = 20 per s)"
    assert refused[5]["detail"] == last  # against the last accepted -1, 6 samples on
    shown = [e for e in events if e["kind"] == "implausible"]
    assert [e["message"] for e in shown] == [
        f"plant_state refused as implausible: {detail}",
        f"plant_state refused as implausible: {refused[5]['detail']} (+4 more since the last)",
    ]
    # The record with its detail is a valid /can/frames message, the field in the schema.
    assert CAN_FRAME_FIELDS["detail"][0] == "string"
    path = tmp_path / "detail.mcap"
    with Recorder(path, time_base="run", ts=0.05) as rec:
        rec.frame({**refused[0], "timestamp": 5.0})
    written = read_log(path).frames
    assert len(written) == 1 and written[0]["detail"] == detail
    from jsonschema import Draft202012Validator

    schema = {**schema_of(TOPIC_FRAMES), "additionalProperties": False}
    Draft202012Validator(schema).validate(written[0])


def test_a_limits_refusal_names_signal_value_and_range():
    dec, enc = Decoder(plausibility=PlausibilitySettings(x1=(-2.0, 2.0))), Encoder()
    frame = enc.encode(PlantState(3.5, 0.0))
    res = dec.decode(frame.arbitration_id, frame.data, now=0.0)
    assert res.reject == "implausible" and res.detail == "x1 = 3.5 outside [-2, 2]"
