"""A ``hil plant`` log read by the tools: what it holds and what ``hil export`` and ``hil replay``
do with it.

One 2 s lockstep run (200 steps) of ``hil plant`` against hil's controller over udp, the
controller sending one corrupted copy of its command of cycle 50 (tests/rig_controller.py
``--bad-crc-at 50``): the DBC and the scenario are attached, the corrupted frame is refused for
its CRC in the summary's counts, on the frames line and in the logged frames, ``hil export``
writes one CSV row per step with the step's fields and every frame to ASC, ``hil replay`` refuses
the log in one line (exit 2, as docs/ecu.md says), and every channel's schema is one Foxglove
can parse.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from typing import Any

import cantools
import pytest

from hil.log.reader import read_log
from hil.log.recorder import SCHEMA_NAMES, TOPIC_PLANT_STEP
from tests.conftest import ROOT
from tests.netns_guard import require_private_netns
from tests.test_outside_controller import ENV
from tests.test_plant_rig_verdicts import SHORT_STEPS, rig_pair, scenario
from tests.test_recorder import foxglove_schemas

DBC = ROOT / "hil" / "configs" / "hil.dbc"
BAD_AT = 50  # the cycle whose command goes out a second time with its CRC byte inverted


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    require_private_netns()
    tmp = tmp_path_factory.mktemp("plant_log")
    config = scenario(tmp, "short")
    r = rig_pair(tmp, config, "--bad-crc-at", str(BAD_AT))
    assert r["code"] == 0, r["stdout"] + r["stderr"]
    return {**r, "config": config, "contents": read_log(r["log"])}


def hil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hil", *args], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=120)  # fmt: skip


def test_the_plant_log_attaches_the_dbc_and_the_scenario_it_ran(run):
    log = run["contents"]
    assert log.complete and log.metadata["node"] == "plant" and log.metadata["run_kind"] == "lockstep"
    assert set(log.attachments) == {"config.toml", "hil.dbc"}
    assert log.attachments["hil.dbc"] == DBC.read_bytes()
    assert log.attachments["config.toml"] == run["config"].read_bytes()
    # the attached layout decodes the logged frames: the 200 states the plant sent, x1 to the frame's scale
    dbc = cantools.database.load_string(log.attachments["hil.dbc"].decode(), "dbc")
    states = [f for f in log.frames if f["direction"] == "tx" and f["kind"] == "plant_state"]
    # and the first one's copy, which confirms the sequence, and a copy for each state re-sent in
    # lockstep (one not answered within resend_interval: a loaded machine)
    assert len(states) == SHORT_STEPS + 1 + log.summary["plant"]["resends"]
    distinct = [f for i, f in enumerate(states) if i == 0 or f["data"] != states[i - 1]["data"]]
    x1 = [dbc.decode_message(0x120, bytes.fromhex(f["data"]))["X1"] for f in distinct]
    assert x1 == pytest.approx([s["x1"] for s in log.plant_steps], abs=0.5e-5 + 1e-12)


def test_a_command_with_a_bad_crc_is_refused_by_reason_in_the_summary_and_in_the_log(run):
    log = run["contents"]
    frames = log.summary["frames"]
    rejects = {k: v for k, v in frames.items() if k not in ("sent", "received", "accepted", "lost", "sync",
                                                              "babbling_onsets")}  # fmt: skip
    assert rejects == {**dict.fromkeys(rejects, 0), "bad_crc": 1}
    assert (
        frames["accepted"] == 2 * SHORT_STEPS and frames["received"] == 2 * SHORT_STEPS + 2
    )  # + sync, + the bad one
    assert "rejected bad_crc 1; 1 held back while synchronising)" in run["stdout"]
    # in the log: the corrupted frame, refused with its reason, is the genuine command of cycle 50
    # with its CRC byte inverted; the genuine one was accepted and drove step 50
    [bad] = [f for f in log.frames if f.get("reject") == "bad_crc"]
    assert bad["direction"] == "rx" and bad["kind"] == "actuator_command" and bad["id"] == 0x121
    data = bytes.fromhex(bad["data"])
    genuine = bytes([data[0] ^ 0xFF]) + data[1:]
    [ok] = [f for f in log.frames if f["direction"] == "rx" and bytes.fromhex(f["data"]) == genuine]
    assert ok.get("reject") is None
    step = log.plant_steps[BAD_AT]
    assert step["command_cycle"] == BAD_AT and not step["safe"]
    st = log.summary["plant"]
    assert st["steps"] == st["fresh_steps"] == st["commands"] == SHORT_STEPS and st["safe_steps"] == 0
    assert log.summary["passed"] is True  # one refused frame is no failure


def test_hil_export_csv_of_a_plant_log_writes_one_row_per_step_with_the_steps_fields(run, tmp_path):
    out = tmp_path / "steps.csv"
    r = hil("export", str(run["log"]), "--format", "csv", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"wrote {out} ({SHORT_STEPS} cycles)"
    with out.open() as f:
        rows = list(csv.DictReader(f))
    steps = run["contents"].plant_steps
    assert len(rows) == len(steps) == SHORT_STEPS
    for row, s in zip(rows, steps, strict=True):
        assert int(row["cycle"]) == int(row["plant_step"]) == s["step"]
        assert (float(row["t"]), float(row["x1"]), float(row["x2"]), float(row["u"])) == (
            s["t"],
            s["x1"],
            s["x2"],
            s["u"],
        )
        assert row["mode"] == "RUN" and row["safe"] == "False"
        # which command drove the step, as the plant recorded it
        assert int(row["command_cycle"]) == s["command_cycle"] == s["step"]
        assert int(row["command_ack"]) == s["command_ack"] == s["alive"] == int(row["alive"])
        assert float(row["command_age"]) == float(row["state_age"]) == s["command_age"]
        assert float(row["x1_measured"]) == s["x1_measured"]
        assert float(row["fault_estimate"]) == s["fault_estimate"] and row["controller_mode"] == "RUN"


def test_hil_export_asc_of_a_plant_log_writes_every_frame_it_sent_and_received(run, tmp_path):
    out = tmp_path / "frames.asc"
    r = hil("export", str(run["log"]), "--format", "asc", "-o", str(out))
    assert r.returncode == 0, r.stderr
    frames = run["contents"].summary["frames"]
    n = frames["sent"] + frames["received"]
    resends = run["contents"].summary["plant"]["resends"]  # states sent again in lockstep
    assert n == len(run["contents"].frames) == 2 * SHORT_STEPS + 1 + resends + 2 * SHORT_STEPS + 2
    assert r.stdout.strip() == f"wrote {out} ({n} frames)"
    assert sum(" Rx " in line or " Tx " in line for line in out.read_text().splitlines()) == n


def test_hil_replay_of_a_plant_log_is_refused_in_one_line_with_exit_2(run):
    r = hil("replay", str(run["log"]))
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines() == [
        f"hil: error: {run['log']}: a plant's log (hil plant): it holds the plant's side only (states sent, "
        "commands received and applied), no controller decisions to replay; hil report and hil export read it"
    ]


def test_the_plant_logs_schemas_are_json_schemas_foxglove_can_parse(run):
    # every channel's schema as Foxglove reads it (tests/test_recorder.py); the ones with
    # messages are the plant's four, the plant_step schema among them
    summary, by_topic = foxglove_schemas(run["log"])
    assert by_topic[TOPIC_PLANT_STEP][1].name == SCHEMA_NAMES[TOPIC_PLANT_STEP]
    counts = summary.statistics.channel_message_counts
    used = {ch.topic: counts[ch.id] for ch, _ in by_topic.values() if counts.get(ch.id)}
    log = run["contents"]
    assert used == {"/can/frames": len(log.frames), "/hil/events": len(log.events), "/hil/summary": 1,
                    TOPIC_PLANT_STEP: SHORT_STEPS}  # fmt: skip
    # 401 sent (and the states sent again in lockstep), 402 received; the two e2e_sync
    assert len(log.frames) == 803 + log.summary["plant"]["resends"] and len(log.events) == 2
    assert {a.name for a in summary.attachment_indexes} == {"config.toml", "hil.dbc"}
