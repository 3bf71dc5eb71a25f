"""Watch a run live (issue 18): ``--live`` serves the log's channels over Foxglove's WebSocket.

The client is none of ours: ``@foxglove/ws-protocol`` from npm, in Node (``tests/live/``,
installed by ``npm ci --prefix tests/live``), offering the SDK's ``foxglove.sdk.v1``. One
10 s real-time run over udp (inside ``tests/netns.sh``) is watched by a normal client, a
stalled one (subscribes, never reads) and one that joins at t = 5 s; its log is the
reference the live records are compared with. Without Node or the package the Node tests
skip, and fail under ``HIL_REQUIRE_PEERS=1`` (``.ci/run``).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hil.cli import main
from hil.live.layout import load_layout, message_paths, published_topics, unresolved
from hil.live.server import SUBPROTOCOL, parse_address, topics_for
from hil.live.session import HEALTH_PERIOD, LiveSession
from hil.live.status import StatusLine
from hil.log.reader import read_log
from hil.log.recorder import SCHEMA_NAMES, TOPIC_CYCLE, TOPIC_HEALTH, Recorder
from tests.calls import calls
from tests.conftest import ROOT
from tests.netns_guard import require_private_netns
from tests.witness import Witness, own_lateness

pytestmark = pytest.mark.timing  # every test here runs on the wall clock (pyproject.toml: markers)

CLIENT_DIR = ROOT / "tests" / "live"
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
DURATION = 10.0
LATE_AT = 5.0  # s of run time the late client joins at


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def require_node() -> str:
    node = shutil.which("node")
    package = CLIENT_DIR / "node_modules" / "@foxglove" / "ws-protocol" / "package.json"
    if node is not None and package.exists():
        return node
    what = "node" if node is None else "@foxglove/ws-protocol"
    msg = f"{what} is not installed (npm ci --prefix tests/live)"
    if os.environ.get("HIL_REQUIRE_PEERS") == "1":
        pytest.fail(msg + " and HIL_REQUIRE_PEERS=1")
    pytest.skip(msg)


def client(node: str, port: int, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [node, str(CLIENT_DIR / "client.mjs"), "--url", f"ws://127.0.0.1:{port}", "--out", str(out),
         "--timeout", "60", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


@pytest.fixture(scope="module")
def watched(tmp_path_factory):
    """The 10 s run, its log, and what the three clients received."""
    require_private_netns()
    node = require_node()
    tmp = tmp_path_factory.mktemp("live")
    port = free_port()
    log = tmp / "run.mcap"
    with Witness(0.01) as witness:  # beside the run and its clients, until the run has ended
        run = subprocess.Popen(
            [sys.executable, "-m", "hil", "run", "paper_sec5_2", "--bus", "udp", "--duration", str(DURATION),
             "--live", f"127.0.0.1:{port}", "--log", str(log), "--allow-skip"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=tmp,
        )  # fmt: skip
        normal = client(node, port, tmp / "normal.json")
        stalled = client(node, port, tmp / "stalled.json", "--stall")
        first: list[str] = []
        reader = threading.Thread(target=lambda: first.append(normal.stdout.readline()), daemon=True)
        reader.start()
        reader.join(40)
        late = None
        if first and first[0].startswith("first-cycle"):
            time.sleep(LATE_AT)
            late = client(node, port, tmp / "late.json")
        try:
            out, err = run.communicate(timeout=60)
        finally:
            run.kill()
    got = {}
    for name, proc in (("normal", normal), ("stalled", stalled), ("late", late)):
        if proc is None:
            continue
        if proc is stalled:  # it reads nothing, not even the server's close: told to write what it has
            time.sleep(0.5)
            proc.terminate()
        try:
            proc.communicate(timeout=20)
        finally:
            proc.kill()
        path = tmp / f"{name}.json"
        got[name] = json.loads(path.read_text()) if path.exists() else None
    return {"code": run.returncode, "stdout": out, "stderr": err, "log": log, "clients": got, "first": first,
            "pauses": witness.pauses}  # fmt: skip


def cycles_of(received: dict) -> dict[int, dict]:
    return {m["data"]["cycle"]: m["data"] for m in received["messages"].get(TOPIC_CYCLE, [])}


def health_of(received: dict) -> list[dict]:
    return [m["data"] for m in received["messages"].get(TOPIC_HEALTH, [])]


def in_order(some: list, every: list) -> bool:
    """``some`` is ``every`` with records left out (a full queue drops one), none changed or moved."""
    rest = iter(every)
    return all(any(x == y for y in rest) for x in some)


def test_a_foxglove_client_receives_the_logs_records_during_a_real_time_run(watched):
    assert watched["code"] == 0, watched["stderr"]
    assert "\r" not in watched["stderr"], "no status line when stderr is no terminal"
    log = read_log(watched["log"])
    timing = log.summary["timing"]
    normal = watched["clients"]["normal"]
    assert normal is not None and normal["subprotocol"] == SUBPROTOCOL and not normal["errors"]
    assert normal["serverInfo"]["capabilities"] == []  # read-only: nothing a client may change
    advertised = {c["topic"]: c for c in normal["channels"]}
    assert set(advertised) == set(topics_for(False))
    for topic, c in advertised.items():
        assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
        assert c["schemaName"] == SCHEMA_NAMES[topic]
    live = cycles_of(normal)
    logged = {rec["cycle"]: rec for rec in log.cycles}
    share = len(live.keys() & logged.keys()) / len(logged)
    assert share >= 0.95, f"{share:.1%} of {len(logged)} cycle records arrived"
    different = [k for k in live.keys() & logged.keys() if live[k] != logged[k]]
    assert not different, f"{len(different)} live cycle records differ from the log's, e.g. {different[:3]}"
    counts = normal["counts"]
    assert counts.get("/can/frames", 0) > 1000 and counts.get("/hil/fault_truth", 0) > 500
    assert counts.get("/hil/events", 0) >= 1 and counts.get("/hil/summary") == 1
    # Health at 4 Hz, into the log and served from it: the client's are the log's. A record
    # due in a pause comes when it ends, one due later on time; only a pause over a health
    # period (the witness's) skips one. Never one per cycle: at most 5 Hz of the loop's cycles.
    live_health = health_of(normal)
    assert in_order(live_health, log.health) and len(live_health) >= 0.95 * len(log.health)
    lost = watched["pauses"].skipped(HEALTH_PERIOD)
    assert DURATION / HEALTH_PERIOD - 2 - lost <= len(log.health) <= len(log.cycles) / 20, (len(log.health), lost)
    health = normal["messages"]["/hil/health"][-1]["data"]
    assert health["cycles"] == timing["cycles"] and health["frames_accepted"] > 0
    # The figures, reported here whatever the load of the machine (the issue: 0 and 0).
    pauses = watched["pauses"]
    print(f"live run: overruns {timing['overruns']}, SAFE {timing['safe_cycles']}, "
          f"{own_lateness(watched['stdout'], watched['stderr'])}, clients: normal {share:.1%} of cycles; {pauses}")  # fmt: skip
    # A machine's pause costs late wake-ups and overruns whatever the clients do (the witness
    # sees it too); a client that held the loop back would cost them at every stall, hundreds
    # here, the witness none: hil's own beyond the witness's fail. SAFE only in a pause over 2 Ts.
    assert_loop_kept_its_time(watched)
    assert timing["safe_cycles"] <= 6 * pauses.long, str(pauses)


def assert_loop_kept_its_time(watched: dict) -> None:
    """The watched run's late wake-ups and overruns (both processes) within the witness's."""
    own = own_lateness(watched["stdout"], watched["stderr"])
    assert watched["pauses"].own_excess(own) == {}, f"{own}; {watched['pauses']}"


def test_a_stalled_client_leaves_the_run_and_the_other_client_alone(watched):
    stalled = watched["clients"]["stalled"]
    assert stalled is not None and len(stalled["channels"]) == len(topics_for(False))
    log = read_log(watched["log"])
    assert_loop_kept_its_time(watched)  # see the test above
    assert len(cycles_of(watched["clients"]["normal"])) >= 0.95 * len(log.cycles)


def test_a_client_joining_at_5_s_gets_every_channel_and_the_records_from_then_on(watched):
    assert watched["first"] and watched["first"][0].startswith("first-cycle"), watched["first"]
    late = watched["clients"]["late"]
    assert late is not None and not late["errors"]
    assert {c["topic"] for c in late["channels"]} == set(topics_for(False))
    live = cycles_of(late)
    assert live, "the late client received no cycle"
    first = min(live)
    log = read_log(watched["log"])
    logged = {rec["cycle"]: rec for rec in log.cycles if rec["cycle"] >= first}
    # Not the run's history (a record made just before it joined may still be served: the log
    # writer serves the live view in the loop's idle time), all from then on.
    assert first > min(cycles_of(watched["clients"]["normal"])) == 0, first
    assert len(live.keys() & logged.keys()) >= 0.95 * len(logged)
    assert all(live[k] == logged[k] for k in live.keys() & logged.keys())
    live_health = health_of(late)  # its own first: health is made apart from the cycles' batches
    since = log.health[log.health.index(live_health[0]) :] if live_health and live_health[0] in log.health else []
    assert since and in_order(live_health, since) and len(live_health) >= 0.95 * len(since), len(live_health)
    assert late["counts"].get("/hil/summary") == 1


# --------------------------------------------------------------------------------------
# the server's address: one line when it cannot be had, one warning beyond loopback


def hil(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", *args], capture_output=True, text=True, env=ENV,
                          cwd=cwd, timeout=60)  # fmt: skip


def test_a_port_in_use_is_one_line_and_exit_2_before_the_run(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = hil("run", "paper_sec5_2", "--bus", "virtual", "--lockstep", "--duration", "0.5",
                "--live", f"127.0.0.1:{port}", "--log", str(tmp_path / "x.mcap"), cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"hil: error: --live 127.0.0.1:{port}: cannot serve:"), lines
    assert "in use" in lines[0]
    assert not (tmp_path / "x.mcap").exists() and r.stdout == ""  # nothing ran


def test_a_non_loopback_bind_is_one_warning_line(tmp_path):
    require_private_netns()  # bind all addresses only where there is nothing but loopback
    r = hil("run", "paper_sec5_2", "--bus", "virtual", "--lockstep", "--duration", "0.3", "--allow-skip",
            "--live", "0.0.0.0:0", "--no-log", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    warned = [line for line in r.stderr.splitlines() if "--live" in line]
    assert len(warned) == 1 and warned[0].startswith("hil: warning: --live 0.0.0.0:0: serving beyond"), warned


def test_addresses():
    assert str(parse_address("8765")) == "127.0.0.1:8765"
    assert parse_address("127.0.0.1:9000").loopback and parse_address("localhost:1").loopback
    assert not parse_address("0.0.0.0:9000").loopback
    assert parse_address("[::1]:9000").host == "::1" and parse_address("[::1]:9000").loopback
    for bad in ("x", "1:70000", ":80", "[::1]9000"):
        with pytest.raises(Exception, match="--live"):
            parse_address(bad)


# --------------------------------------------------------------------------------------
# the shipped layout


def test_the_shipped_layout_names_only_published_channels_and_resolves(tmp_path):
    out = tmp_path / "layout.json"
    assert main(["layout", "-o", str(out)]) == 0
    layout = json.loads(out.read_text())
    assert layout == load_layout()
    paths = list(message_paths(layout))
    assert len(paths) >= 15
    topics = {p.split(".")[0] for _, p in paths}
    assert topics <= set(published_topics()), topics - set(published_topics())
    assert unresolved(layout) == []
    kinds = {panel.split("!")[0] for panel in layout["configById"]}
    assert {"Plot", "StateTransitions", "Log", "RawMessages"} <= kinds
    # each panel of the layout is placed in the mosaic, and every placed panel is configured
    placed: list[str] = []

    def walk(node):
        if isinstance(node, str):
            placed.append(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"])
    # a path that does not resolve is found
    broken = json.loads(json.dumps(layout))
    broken["configById"]["Plot!y"]["paths"][0]["value"] = "/hil/cycle.nope"
    broken["configById"]["Log!events"]["topicToRender"] = "/rosout"
    assert len(unresolved(broken)) == 2


# --------------------------------------------------------------------------------------
# the loop comes first


class FailingServer:
    """Serves 50 messages, then fails as a server that died would."""

    def __init__(self):
        self.n = 0
        self.stopped = False
        self.address = parse_address("127.0.0.1:1")

    def log(self, topic, data, log_time):
        self.n += 1
        if self.n > 50:
            raise RuntimeError("server gone")

    def stop(self):
        self.stopped = True


def cycle(k: int) -> dict:
    return {"cycle": k, "t": k * 0.01, "deadline": 1.0, "wake": 1.0, "lateness": 1e-5, "compute": 1e-4,
            "u": 0.0, "mode": "RUN", "stepped": True, "adapt": True, "restart": False, "command_fault": False,
            "state_age": 0.005, "x1": 0.1, "x2": 0.0}  # fmt: skip


def test_a_server_dying_mid_run_is_an_event_not_a_failed_run(tmp_path, capsys):
    path = tmp_path / "died.mcap"
    rec = Recorder(path, time_base="wall", ts=0.01)
    session = LiveSession(FailingServer(), "controller", ts=0.01, recorder=rec)  # type: ignore[arg-type]
    from hil.log.runlog import recorder_hooks

    hooks = session.wrap(recorder_hooks(rec))
    session.start()
    for k in range(200):
        hooks["on_cycle"](cycle(k))
        time.sleep(0.002)
    time.sleep(0.3)
    session.finish({"passed": True})
    rec.close({"passed": True})
    assert isinstance(session.server_error, RuntimeError) and session.server.stopped
    log = read_log(path)
    assert len(log.cycles) == 200
    assert [e["kind"] for e in log.events] == ["live_down"]
    assert log.health  # health still reaches the log
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hil: warning: live server failed")


def test_the_hooks_only_append_and_a_full_queue_drops():
    # The cost in calls (tests/calls.py), which no pause of the machine moves: a hook call
    # appends while the queue has room (6 calls) and drops when it is full (4); no encoding, no I/O.
    session = LiveSession(FailingServer(), "controller", ts=0.01, queue_size=10)  # type: ignore[arg-type]
    hooks = session.wrap({})
    records = [cycle(k) for k in range(1000)]
    each = [calls(lambda rec=rec: hooks["on_cycle"](rec)) for rec in records]
    assert session.dropped == 990
    assert each == [6] * 10 + [4] * 990, sorted(set(each))


def test_the_status_line_only_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        line = StatusLine(stream)
        line.show("cycles 10  RUN")
        line.close()
    assert tty.getvalue().startswith("\rcycles 10  RUN") and tty.getvalue().endswith("\n")
    assert pipe.getvalue() == ""


def test_the_servers_own_threads_run_at_nice_10_and_the_loops_thread_keeps_its_priority():
    # The SDK's Rust runtime encodes and sends to the clients; the control loop's wake-up must
    # not wait for it on a busy core.
    from hil.live.server import SERVER_NICE, LiveServer

    mine = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    server = LiveServer(parse_address("127.0.0.1:0"), (TOPIC_CYCLE,))
    server.start()
    try:
        new = server.threads  # the runtime's, started with the first server of the process
        assert SERVER_NICE == 10 and len(new) >= 1
        assert {os.getpriority(os.PRIO_PROCESS, tid) for tid in new} == {10}
        assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == mine
    finally:
        server.stop()


def test_with_a_pinned_realtime_loop_the_servers_threads_keep_off_its_cpu_and_the_loop_keeps_its_own():
    # --realtime --cpu N pins the loop to N; the SDK's threads then run on every other CPU the
    # process may use (on a 1-CPU machine, on that one: nowhere else to go). A later server of
    # the same process without a pinned loop gives them every CPU back.
    from hil.live.server import LiveServer

    allowed = os.sched_getaffinity(0)
    cpu = min(allowed)
    for loop_cpu, expected in ((cpu, allowed - {cpu} if len(allowed) > 1 else allowed), (None, allowed)):
        server = LiveServer(parse_address("127.0.0.1:0"), (TOPIC_CYCLE,), loop_cpu=loop_cpu)
        server.start()
        try:
            assert len(server.threads) >= 1
            assert {frozenset(os.sched_getaffinity(t)) for t in server.threads} == {frozenset(expected)}
            assert os.sched_getaffinity(0) == allowed
        finally:
            server.stop()


def test_start_live_passes_the_loops_cpu_only_with_realtime():
    import argparse

    from hil.cli.common import start_live

    cpu = min(os.sched_getaffinity(0))
    for realtime, expected in ((True, cpu), (False, None)):
        args = argparse.Namespace(live="127.0.0.1:0", realtime=realtime, cpu=cpu)
        server = start_live(args)
        try:
            assert server.loop_cpu == expected
        finally:
            server.stop()
