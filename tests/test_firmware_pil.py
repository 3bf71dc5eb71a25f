"""The C firmware on an emulated Cortex-M7: ``hil run CONFIG --firmware pil`` against hil's plant.

The same node as SIL (``firmware/node`` around ``firmware/core``), built with arm-none-eabi-gcc
for ``firmware/port/mps2-an500`` and run on QEMU's mps2-an500 (the peer: QEMU's board model,
its UART, its semihosting, its instruction counter), its UART0 a TCP socket that python-can's
slcan interface reaches. Checked here, each with numbers:

(a) in lockstep the board sends, byte for byte, the commands and statuses of ``hil sim --codec``
    (firmware_model through the codec) on every step, for ANNEFTCS and ISMC; two runs started
    together count the same instructions per step, and the meter counts its 10001-instruction
    loop within 4;
(b) a flood of random frames on the state id and a malformed SLCAN stream (junk bytes, over-long
    lines, wrong lengths) through the UART: the board uses none, counts each, and its commands
    stay byte-identical;
(c) SIGINT mid-run and a board that faults mid-run (a build that stores to an unmapped address
    after 300 steps): no QEMU left, the exit codes of docs/firmware.md, the log complete;
(d) in real time at Ts 0.01 the judged criterion passes with no frame refused;
(e) without arm-none-eabi-gcc or qemu-system-arm: one line naming the tool and its package.
"""

from __future__ import annotations

import contextlib
import random
import re
import shutil
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from firmware import build
from hil.links.can.codec import e2e_crc
from hil.log.reader import read_log
from tests.conftest import ROOT, in_ci
from tests.test_firmware_sil import (
    ENV,
    FW_SUMMARY,
    expected_frames,
    gone,
    hil_run,
    interrupted_run,
    quantised,
    received,
    reference,
)
from tests.witness import Witness

PIL_LINE = re.compile(r"hil: firmware pil: pid (?P<pid>\d+), ")
COST = re.compile(r"instructions per step: min (\d+), median (\d+), max (\d+) over (\d+) steps .*?counts a 10001-"
                  r"instruction loop as (\d+)\)")  # fmt: skip
QEMU_PROGRAM = b"hil-fw-pil"  # in QEMU's command line (-kernel .../hil-fw-pil.elf)


def _tools() -> None:
    missing = [t for t in ("arm-none-eabi-gcc", "qemu-system-arm") if shutil.which(t) is None]
    if missing:
        if in_ci():
            pytest.fail(f"{', '.join(missing)} missing: the PIL firmware cannot be built or run")
        pytest.skip(f"{', '.join(missing)} not installed (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi "
                    "qemu-system-arm)")  # fmt: skip


@pytest.fixture(scope="module")
def image() -> Path:
    """firmware/build/mps2-an500/hil-fw-pil.elf, as hil run builds it (once here)."""
    _tools()
    from hil.firmware.program import PIL, ensure_program, stale

    path = ensure_program(target=PIL)
    assert stale(path, target=PIL) is None
    return path


def qemu_pid(stderr: str) -> int:
    m = PIL_LINE.search(stderr)
    assert m is not None, stderr
    return int(m["pid"])


# ---- (a) back to back with the model, and the cost on the target ------------------------------


@pytest.mark.parametrize(("scenario", "steps", "criteria"), [("paper_sec5_2", 3000, 6), ("paper_sec5_1_ismc", 2000, 2)])
def test_in_lockstep_the_board_sends_byte_for_byte_the_commands_of_hil_sim_codec_and_two_runs_count_the_same_instructions(
    image: Path, tmp_path: Path, scenario: str, steps: int, criteria: int
) -> None:
    logs = [tmp_path / f"pil{i}.mcap" for i in (1, 2)]
    procs = [subprocess.Popen([sys.executable, "-m", "hil", "run", scenario, "--firmware", "pil", "--log", str(log)],
                              cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for log in logs]  # fmt: skip
    ref = reference(tmp_path, scenario)  # meanwhile
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, out + err
        assert gone(qemu_pid(err), QEMU_PROGRAM)
    commands, statuses = expected_frames(ref)
    costs = []
    for log_path, (out, err) in zip(logs, outs, strict=True):
        log = read_log(log_path)
        summary = log.summary
        assert log.complete and summary is not None and log.metadata["firmware"] == "pil"
        assert len(summary["criteria"]) == criteria
        assert all(c["passed"] and not c["skipped"] for c in summary["criteria"]), summary["criteria"]
        got_commands, got_statuses = received(log, "actuator_command"), received(log, "controller_status")
        assert len(ref) == len(got_commands) == steps
        assert sum(a == b for a, b in zip(got_commands, commands, strict=True)) == steps and got_commands == commands
        assert got_statuses == statuses
        assert [s["u"] for s in log.plant_steps] == quantised([float(q["u"]) for q in ref])
        m = FW_SUMMARY.search(err)
        assert m is not None, err
        assert (int(m["steps"]), int(m["safe_entries"]), m["bad_lines"]) == (steps, 0, "0"), err
        fw = summary["firmware"]
        assert fw["target"] == "pil" and fw["exit"] == 0 and fw["icount_shift"] == 7  # 128 ns: more than two 40 ns ticks, exact counts
        assert fw["instructions"]["steps"] == steps
        assert 10001 <= fw["meter_check"]["counted"] <= 10001 + 4, fw  # the meter's own instructions
        assert fw["uart_overruns"] == 0 and 0 < fw["stack_used"] < fw["stack_size"]
        assert fw["size"] is None or fw["size"]["flash"] > 10_000
        assert f"firmware pil: {fw['instructions']['median']} instructions per control step" in out
        costs.append(fw["instructions"])
    # (3b) hil replay: firmware_model on the states the board received, frame for frame
    replay = subprocess.run([sys.executable, "-m", "hil", "replay", str(logs[0])], cwd=ROOT, env=ENV,
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    answers = steps + 1  # the first command goes out twice
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert replay.stdout.startswith(f"{answers}/{answers} commands byte-identical to firmware_model (largest |delta "
                                    f"u| 0), statuses {steps}/{steps}"), replay.stdout  # fmt: skip
    ins = costs[0]
    print(f"\n{scenario} on the M7, lockstep: {steps}/{steps} commands byte-identical to hil sim --codec; "
          f"instructions per step min {ins['min']}, median {ins['median']}, max {ins['max']}")  # fmt: skip
    assert costs[0] == costs[1]  # -icount: the same instructions in every run
    assert 0 < ins["min"] <= ins["median"] <= ins["max"]


def test_the_replay_of_a_firmware_log_names_the_first_command_that_differs_with_both_values(
    image: Path, tmp_path: Path
) -> None:
    from hil.diagnose.firmwarereplay import firmware_replay
    from hil.scenario.config import builtin_scenarios, load_scenario

    log_path = tmp_path / "pil.mcap"
    r = hil_run("paper_sec5_2", "--firmware", "pil", "--duration", "2", "--allow-skip", "--log", str(log_path))
    assert r.returncode == 0, r.stdout + r.stderr
    log = read_log(log_path)
    sc = load_scenario(builtin_scenarios()["paper_sec5_2"])
    clean = firmware_replay(sc, log.frames, log.metadata)
    assert clean.ok and clean.identical == clean.commands == 201 and clean.max_du == 0.0, clean.describe()
    # one bit of the 101st command's u (cycle 99: the first is sent twice) flipped, its CRC made right again
    frames = [dict(f) for f in log.frames]
    commands = [f for f in frames if f["direction"] == "rx" and f["kind"] == "actuator_command"]
    bad = bytearray(bytes.fromhex(commands[100]["data"]))
    bad[2] ^= 0x01
    bad[0] = e2e_crc(0x121, bytes(bad))
    commands[100]["data"] = bad.hex()
    res = firmware_replay(sc, frames, log.metadata)
    print("\n" + res.describe())
    assert not res.ok and res.identical == 100 and res.difference is not None
    d = res.difference
    assert (d.cycle, d.index, d.firmware) == (99, 100, bad.hex())
    assert d.firmware_u is not None and d.model_u is not None and abs(d.firmware_u - d.model_u) == pytest.approx(1e-4)
    assert res.max_du == pytest.approx(1e-4)
    assert res.describe().startswith("100/201 commands byte-identical to firmware_model (largest |delta u| 0.0001")


FAULT_OF_ITS_OWN = """
[fault]
[[fault.pieces]]
kind = "ramp"
slope = 0.3
offset = 0.0
start = 5.0
end = 15.0
[[fault.pieces]]
kind = "step"
value = -1.5
start = 15.0
"""


def test_the_tuned_scenario_and_a_fault_of_ones_own_get_on_the_board_the_verdicts_of_hil_sim(
    image: Path, tmp_path: Path
) -> None:
    base = (ROOT / "hil" / "configs" / "paper_sec5_2.toml").read_text()
    head, _, rest = base.partition("[fault]")
    mine = tmp_path / "ramp_then_step.toml"  # no built-in's name: run on paper_sec5_2's parameters
    mine.write_text(head + FAULT_OF_ITS_OWN.lstrip() + "\n[controller.anneftcs]" + rest.partition("[controller.anneftcs]")[2])
    cases = ["tuned_sec5_2", str(mine)]
    procs = [subprocess.Popen([sys.executable, "-m", "hil", "run", case, "--firmware", "pil", "--no-log"], cwd=ROOT,
                              env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for case in cases]  # fmt: skip
    sims = [subprocess.run([sys.executable, "-m", "hil", "sim", case], cwd=ROOT, env=ENV, capture_output=True,
                           text=True, timeout=120) for case in cases]  # fmt: skip
    verdict = re.compile(r"^  (PASS|FAIL|SKIP)  (\w+ over \[[\d., ]+\) s)", re.M)
    for case, proc, sim in zip(cases, procs, sims, strict=True):
        out, err = proc.communicate(timeout=300)
        board, model = verdict.findall(out), verdict.findall(sim.stdout)
        print(f"\n{Path(case).name}: on the board {board}")
        assert len(board) >= 3 and board == model, (out + err, sim.stdout)
        assert proc.returncode == sim.returncode, err
        assert "firmware pil: " in out and gone(qemu_pid(err), QEMU_PROGRAM)


def test_a_monte_carlo_over_the_plant_runs_each_case_on_a_board_of_its_own_the_same_on_the_pool_and_on_dask(
    image: Path, tmp_path: Path
) -> None:
    from hil.cli import main
    from tests.test_sweep import _same, _table, local_dask

    base = (ROOT / "hil" / "configs" / "paper_sec5_2.toml").read_text()
    short = tmp_path / "short.toml"  # 3 s of Sec. 5.2 on the built-in's firmware parameters
    short.write_text(base.replace("duration = 30.0", "duration = 3.0").split("# Pass criteria")[0]
                     + "[[criteria]]\nmetric = 'max_abs_x2'\nstart = 0.0\nend = 3.0\nmax = 5.0\n")  # fmt: skip
    argv = ["sweep", str(short), "--set", "plant.realism.input_gain=uniform(0.6,1.0)", "--monte-carlo", "4",
            "--seed", "5", "--firmware", "pil", "--no-plot"]  # fmt: skip
    assert main([*argv, "--workers", "2", "-o", str(tmp_path / "pool")]) == 0
    pool = _table(tmp_path / "pool")
    with local_dask(tmp_path) as address:
        assert main([*argv, "--cluster", address, "-o", str(tmp_path / "dask")]) == 0
    on_dask = _table(tmp_path / "dask")
    gains = [r["plant.realism.input_gain"] for r in pool]
    print(f"\n4 boards: gains {[round(g, 3) for g in gains]}, instructions per step (median) "
          f"{[r['instructions_median'] for r in pool]}")  # fmt: skip
    assert len(pool) == 4 and len(set(gains)) == 4 and all(0.6 <= g <= 1.0 for g in gains)
    assert all(r["error"] == "" and r["passed"] for r in pool), pool
    assert all(0 < r["instructions_min"] <= r["instructions_median"] <= r["instructions_max"] for r in pool)
    assert _same(on_dask, pool)  # lockstep on each board: the same table wherever it ran


# ---- (b) bad input through the UART -------------------------------------------------------------


class Injector:
    """A TCP relay between the plant and the board's UART that puts bad lines into the plant's
    stream after every ``every``-th PlantState line (at line ends, so the genuine lines stay whole),
    and drops the states (and their FaultTruth) numbered in ``silent`` (1: the first): a plant
    gone silent, as the board sees it."""

    def __init__(self, board_port: int, every: int, bad: list[bytes], silent: range = range(0)) -> None:
        self.board_port, self.every, self.bad, self.silent = board_port, every, bad, silent
        self.dropped = 0
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.injected: dict[str, int] = {}
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        plant, _ = self.listener.accept()
        board = socket.create_connection(("127.0.0.1", self.board_port))
        for s in (plant, board):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        threading.Thread(target=self._pipe, args=(board, plant), daemon=True).start()
        pending, states, k = b"", 0, 0
        while chunk := plant.recv(4096):
            pending += chunk
            *lines, pending = pending.split(b"\r")
            out = b""
            for line in lines:
                if (line.startswith(b"t122") and states + 1 in self.silent) or (
                    line.startswith(b"t120") and states + 1 in self.silent
                ):
                    states += line.startswith(b"t120")
                    self.dropped += 1
                    continue
                out += line + b"\r"
                if line.startswith(b"t120"):
                    states += 1
                    if self.every and states % self.every == 0:
                        out += self.bad[k % len(self.bad)]
                        k += 1
            board.sendall(out)
        self.injected["lines"] = k
        board.close()

    @staticmethod
    def _pipe(src: socket.socket, dst: socket.socket) -> None:
        with contextlib.suppress(OSError):  # the board's side closing at the end
            while chunk := src.recv(4096):
                dst.sendall(chunk)


def random_states(n: int, seed: int) -> list[bytes]:
    """``n`` SLCAN lines on the PlantState id with random payloads whose E2E CRC is wrong (1 in
    256 random payloads has a right one: that is the sequence check's case, tested on the C
    receiver with hil's decoder)."""
    rng = random.Random(seed)
    lines: list[bytes] = []
    while len(lines) < n:
        data = bytes(rng.randrange(256) for _ in range(8))
        if e2e_crc(0x120, data) != data[0]:
            lines.append(b"t1208" + data.hex().upper().encode() + b"\r")
    return lines


def test_a_flood_on_the_state_id_and_a_malformed_stream_through_the_uart_are_refused_counted_and_change_no_command(
    image: Path, tmp_path: Path
) -> None:
    from hil.firmware.pil import PilFirmware
    from hil.links.can.bus import BusSpec
    from hil.nodes.plantrun import evaluate_plant, run_plant_rig
    from hil.scenario.config import builtin_scenarios, load_scenario

    sc = load_scenario(builtin_scenarios()["paper_sec5_2"])
    steps = 1000
    malformed = [b"\x00\x01junk\r", b"t120" * 10 + b"\r", b"t1207" + b"00" * 8 + b"\r"]  # junk, overlong, bad length
    bad = []
    for i, flood in enumerate(random_states(steps // 3, seed=25)):
        bad.append(flood)
        if i % 10 == 9:
            bad[-1] += malformed[(i // 10) % 3]
    with PilFirmware("paper_sec5_2", True, image) as fw:
        relay = Injector(fw.port, every=3, bad=bad)  # after every 3rd state: 333 frames, 33 malformed lines
        spec = BusSpec("slcan", f"socket://127.0.0.1:{relay.port}", origin="relay")
        frames: list[dict[str, Any]] = []
        outcome = run_plant_rig(sc, spec, True, steps, hooks={"on_frame": frames.append})
        fw.stop()
    commands = [bytes.fromhex(f["data"]) for f in frames
                if f["direction"] == "rx" and f["kind"] == "actuator_command" and f.get("reject") is None]  # fmt: skip
    assert commands == expected_frames(reference(tmp_path, "paper_sec5_2")[:steps])[0]  # none of it used
    results = evaluate_plant(sc, outcome)
    m = FW_SUMMARY.search(fw.report or "")
    assert m is not None, fw.report
    injected = relay.injected["lines"]  # bad[0..injected-1] went in, one after every 3rd state
    flooded = sum(1 for b in bad[:injected])
    kinds = [malformed.index(b[b.index(b"\r") + 1 :]) for b in bad[:injected] if b.count(b"\r") == 2]
    print(f"\nthrough the UART: {flooded} random state frames and {len(kinds)} malformed lines injected; "
          f"board: refused {m['refused']}, lines refused {m['bad_lines']} ({m['line_reasons']})")  # fmt: skip
    assert injected == steps // 3 and flooded == injected
    assert int(m["accepted"]) == steps and int(m["steps"]) == steps and int(m["safe_entries"]) == 0
    assert int(m["refused"]) == flooded  # every flood frame refused (bad CRC), none used
    assert m["line_reasons"] == (f"junk {kinds.count(0)}, overlong {kinds.count(1)}, bad_length {kinds.count(2)}, "
                                 "bad_hex 0, closed 0, unknown_command 0")  # fmt: skip
    assert int(m["bad_lines"]) == len(kinds) == 33
    # the loop kept its pace and its numbers: the model's commands, the criterion passed
    assert outcome.stats.safe_steps == 0 and outcome.stats.steps == steps
    judged = [r for r in results if not r.skipped]
    assert judged and all(r.passed for r in judged), results


@pytest.mark.timing
def test_a_plant_silent_for_30_states_sends_the_board_to_safe_within_its_watchdog_and_it_comes_back(
    image: Path, tmp_path: Path
) -> None:
    from hil.firmware.pil import PilFirmware
    from hil.links.can.bus import BusSpec
    from hil.nodes.plantrun import run_plant_rig
    from hil.scenario.config import builtin_scenarios, load_scenario

    sc = load_scenario(builtin_scenarios()["paper_sec5_2"])
    silent = range(301, 331)  # states 301..330 (steps 300..329): 0.3 s from t = 3 s, in real time at Ts 0.01
    with Witness(sc.ts) as w, PilFirmware("paper_sec5_2", False, image) as fw:
        relay = Injector(fw.port, every=0, bad=[], silent=silent)
        spec = BusSpec("slcan", f"socket://127.0.0.1:{relay.port}", origin="relay")
        steps: list[dict[str, Any]] = []
        outcome = run_plant_rig(sc, spec, False, 600, hooks={"on_step": steps.append})
        fw.stop()
    assert w.pauses is not None
    # Each wake-up of the witness over Ts/2 late may move a state (or the board's own watchdog
    # tick: QEMU is a process of this machine too) into the next period, once; one over 2 Ts may
    # cost a SAFE entry of its own. Nothing else excuses a difference.
    half, long = w.pauses.half, w.pauses.long
    m = FW_SUMMARY.search(fw.report or "")
    assert m is not None, fw.report
    watchdog, entries = int(m["watchdog"]), int(m["safe_entries"])
    modes = [s.get("controller_mode") for s in steps]
    back = next(k for k in range(330, len(modes)) if modes[k] == "RUN" and modes[k - 1] != "RUN")
    print(f"\nsilent for {len(silent)} states: board watchdog cycles {watchdog}, SAFE entries {entries}; "
          f"plant safe-flagged commands {sum(1 for s in steps if s.get('command_safe'))}; RUN again at step {back}; "
          f"{w.pauses}")
    assert relay.dropped == 2 * len(silent)
    assert 1 <= entries <= 1 + long  # SAFE once, within its watchdog: 3 Ts without a state
    assert len(silent) - 4 - half <= watchdog <= len(silent) + 2 + half  # a cycle per Ts while none came
    first_safe = next(k for k, s in enumerate(steps) if s.get("controller_mode") == "SAFE")
    assert 300 <= first_safe <= 300 + 5 + half, first_safe  # the plant saw SAFE a few steps into the silence
    # RUN on the 5th fresh state after it (step 330 the 1st): step 334, or one step earlier or
    # later where the emulated board's answer to a state missed or just made that step's deadline
    # (seen: 333 in 1 of 10 runs with the witness quiet).
    assert 330 + 3 - half <= back <= 330 + 8 + half, back
    assert all(mode == "RUN" for mode in modes[back:-1]), modes[back:]
    assert outcome.stats.steps == 600


# ---- (c) every way out: SIGINT, a board that faults ----------------------------------------------


def test_sigint_mid_run_stops_qemu_exits_130_and_leaves_a_complete_log(image: Path, tmp_path: Path) -> None:
    args = ["run", "paper_sec5_2", "--firmware", "pil", "--no-lockstep", "--log", str(tmp_path / "pil.mcap")]
    _, _, err, _, log = interrupted_run(args, PIL_LINE, QEMU_PROGRAM)
    m = FW_SUMMARY.search(err)
    assert m is not None and m["end"].startswith("the host closed the channel"), err
    assert log.summary["firmware"]["exit"] == 0


def test_a_board_that_faults_mid_run_is_named_with_its_fault_and_leaves_no_qemu_and_a_complete_log(
    image: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    faulty = build.build_pil(tmp_path / "hil-fw-pil-faults.elf", ["-DFW_FAULT_AFTER_STEPS=300"])
    import hil.firmware.rig as rig
    from hil.cli import main

    monkeypatch.setattr(rig, "ensure_program", lambda target: faulty)
    log_path = tmp_path / "pil.mcap"
    code = main(["run", "paper_sec5_2", "--firmware", "pil", "--log", str(log_path)])
    err = capsys.readouterr().err
    print(err)
    pid = qemu_pid(err)
    assert gone(pid, QEMU_PROGRAM)
    assert re.search(r"hil-fw-pil: fault \(exception 0?3, CFSR 0x[0-9A-F]{8}\)", err), err
    (named,) = [s for s in err.splitlines() if s.startswith("hil: error: the firmware")]
    assert named.startswith(f"hil: error: the firmware (pid {pid}) exited with code 3: fault (exception"), named
    assert code in (1, 4), err  # the plant lost its controller (1) or its bus (4); never a pass
    log = read_log(log_path)
    assert log.complete and log.summary is not None
    assert log.summary["firmware"]["exit"] == 3
    answered = [s for s in log.plant_steps if not s["safe"]]
    assert len(answered) == 299  # its 300th step faults before its command goes out


# ---- (d) real time ---------------------------------------------------------------------------------


@pytest.mark.timing
def test_in_real_time_at_ts_0_01_the_board_passes_the_judged_criterion_with_no_frame_refused(
    image: Path, tmp_path: Path
) -> None:
    log_path = tmp_path / "pil.mcap"
    with Witness(0.01) as w:
        r = hil_run("paper_sec5_2", "--firmware", "pil", "--no-lockstep", "--duration", "10", "--log", str(log_path))
    pauses = w.pauses
    assert pauses is not None
    assert r.returncode == 0, r.stdout + r.stderr
    summary: dict[str, Any] | None = read_log(log_path).summary
    assert summary is not None
    judged = {c["criterion"]: c for c in summary["criteria"] if not c["skipped"]}
    plant, frames = summary["plant"], summary["frames"]
    m = FW_SUMMARY.search(r.stderr)
    print(f"\nPIL real time 10 s: steps {plant['steps']}, safe after start {plant['safe_after_start']}, late answers "
          f"{plant['late_answers']}; frames {frames}; {pauses}")  # fmt: skip
    (criterion,) = judged.values()
    # passed, not a tighter figure: on a loaded host an answer may miss its deadline and drive the
    # next step instead (late answers), which moves y a little
    assert criterion["passed"], (criterion, plant)
    assert plant["steps"] == 1000
    refused = {k: v for k, v in frames.items() if k not in ("sent", "received", "accepted", "lost", "sync",
                                                             "babbling_onsets")}  # fmt: skip
    assert refused == dict.fromkeys(refused, 0), frames
    assert pauses.plant_excess(plant) == {}, (plant, str(pauses))  # the plant's lateness and safe steps: the machine's
    assert m is not None and m["refused"] == "0" and m["bad_lines"] == "0", r.stderr
    assert gone(qemu_pid(r.stderr), QEMU_PROGRAM)
    assert summary["firmware"]["instructions"]["steps"] == int(m["steps"]) >= 1000  # and the state after the last


# ---- (e) without the tools: one line each -------------------------------------------------------


def test_without_arm_none_eabi_gcc_a_missing_image_is_one_line_naming_the_compiler_and_its_package(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from hil.errors import UserError
    from hil.firmware import program as prog

    monkeypatch.setattr(prog.shutil, "which", lambda name: None)
    with pytest.raises(UserError) as err:
        prog.ensure_program(tmp_path / "hil-fw-pil.elf", target=prog.PIL)
    said = str(err.value)
    assert said.startswith("--firmware pil: arm-none-eabi-gcc is not installed, and "), said
    assert "is missing" in said and "gcc-arm-none-eabi" in said and "\n" not in said


def test_without_qemu_hil_run_firmware_pil_says_one_line_naming_qemu_and_exits_2(image: Path, tmp_path: Path) -> None:
    bare = tmp_path / "bin"  # a PATH without qemu-system-arm (the image is built: no compiler needed)
    bare.mkdir()
    r = subprocess.run([sys.executable, "-m", "hil", "run", "paper_sec5_2", "--firmware", "pil", "--no-log"], cwd=ROOT,
                       env=dict(ENV, PATH=str(bare)), capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("hil: error: --firmware pil: qemu-system-arm is not installed")
    assert "apt-get install qemu-system-arm" in r.stderr and r.stdout == ""
