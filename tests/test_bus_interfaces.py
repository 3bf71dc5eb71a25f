"""Any python-can interface: ``--bus INTERFACE:CHANNEL``, plugins, ``--bitrate/--fd/--data-bitrate``,
python-can's configuration (``config[:CONTEXT]``, a bare ``INTERFACE``), one-line errors, and
the id filters each node sets on its bus.

The test interface is a real python-can plugin: a ``*.dist-info`` directory on the child
process's ``PYTHONPATH`` whose ``entry_points.txt`` registers it in the ``can.interface``
group, which python-can 4.x reads when ``can.interfaces`` is imported — exactly what
``pip install`` of a plugin package leaves behind, without installing anything. Since that
happens at import, these runs are child processes; a test that only needs a backend in this
process adds it to ``can.interfaces.BACKENDS`` instead.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import can.interfaces
import pytest

import hil.links.can.bus
from hil.cli import build_parser, main
from hil.links.can.bus import (
    BusError,
    BusSpec,
    bus_keywords,
    open_bus,
    parse_bus_spec,
    preflight,
    spec_from_args,
)
from hil.nodes.runner import run_hil
from tests.conftest import CONFIGS, ROOT
from tests.netns_guard import require_private_netns

SEC52 = str(CONFIGS / "paper_sec5_2.toml")
GROUP = "239.74.163.9"  # the plugin's multicast group: not hil's, so no other test hears it

PLUGIN = '''
"""A python-can plugin for tests: udp multicast (hop limit 0) that records how it was opened."""
import json
import os

from can.interfaces.udp_multicast import UdpMulticastBus


def _record(event):
    with open(os.environ["HIL_TEST_IFACE_LOG"], "a") as f:
        f.write(json.dumps({"pid": os.getpid(), "ppid": os.getppid(), **event}) + "\\n")


class RecordingBus(UdpMulticastBus):
    def __init__(self, channel, **kwargs):
        _record({"event": "open", "channel": channel, "kwargs": kwargs})
        super().__init__(channel, port=43119, hop_limit=0, fd=kwargs.get("fd", False))

    def set_filters(self, filters=None):
        _record({"event": "filters", "filters": filters})
        super().set_filters(filters)
'''

ENTRY_POINTS = """
[can.interface]
hiltest = hil_test_iface:RecordingBus
hilbroken = hil_test_vendor:VendorBus
"""


@pytest.fixture
def plugin(tmp_path: Path) -> dict[str, str]:
    """The environment of a child process that sees the plugin: ``hiltest`` works, ``hilbroken``
    is registered but its module needs a vendor package that is not installed."""
    site = tmp_path / "site"
    dist = site / "hil_test_iface-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: hil-test-iface\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(ENTRY_POINTS)
    (site / "hil_test_iface.py").write_text(PLUGIN)
    (site / "hil_test_vendor.py").write_text("import hil_vendor_sdk  # not installed\n")
    path = os.pathsep.join([str(site), str(ROOT), os.environ.get("PYTHONPATH", "")])
    return dict(os.environ, PYTHONPATH=path, HIL_TEST_IFACE_LOG=str(tmp_path / "opened.jsonl"))


def _hil(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hil", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )


def _recorded(env: dict[str, str]) -> list[dict]:
    return [json.loads(line) for line in Path(env["HIL_TEST_IFACE_LOG"]).read_text().splitlines()]


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil: error: "), err
    return lines[0]


CONTROLLER_FILTERS = [
    {"can_id": 0x120, "can_mask": 0x7FF, "extended": False},  # PlantState
    {"can_id": 0x122, "can_mask": 0x7FF, "extended": False},  # FaultTruth
]
PLANT_FILTERS = [  # ActuatorCommand, ControllerStatus (the plant judges the fault estimate from it)
    {"can_id": 0x121, "can_mask": 0x7FF, "extended": False},
    {"can_id": 0x123, "can_mask": 0x7FF, "extended": False},
]


# ------------------------------------------------------------------ a plugin interface


def test_plugin_interface_gets_bitrate_fd_and_data_bitrate_in_both_processes_and_only_its_ids(plugin):
    require_private_netns()
    run = _hil(
        plugin, "run", SEC52, "--bus", f"hiltest:{GROUP}", "--lockstep", "--duration", "0.5",
        "--bitrate", "500000", "--fd", "--data-bitrate", "2000000", "--no-log", "--allow-skip",
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert "cycles: 50 run, 50 with a fresh state" in run.stdout
    events = _recorded(plugin)
    opens = [e for e in events if e["event"] == "open"]
    assert len(opens) == 2 and len({e["pid"] for e in opens}) == 2  # hil run and its plant child
    for e in opens:
        assert e["channel"] == GROUP
        assert e["kwargs"] == {"bitrate": 500000, "fd": True, "data_bitrate": 2000000}
    # The plant is hil run's child (a fork, which may open its bus first).
    (plant,) = (e["pid"] for e in opens if e["ppid"] in {o["pid"] for o in opens})
    (controller,) = (e["pid"] for e in opens if e["pid"] != plant)
    # python-can's own set_filters(None) as a bus opens aside: one call per node, its ids only.
    filters = {e["pid"]: e["filters"] for e in events if e["event"] == "filters" and e["filters"]}
    assert sum(1 for e in events if e["event"] == "filters" and e["filters"]) == 2
    assert filters == {controller: CONTROLLER_FILTERS, plant: PLANT_FILTERS}


def test_plugin_without_options_gets_no_bitrate_fd_or_data_bitrate_keywords(plugin):
    require_private_netns()
    run = _hil(plugin, "run", SEC52, "--bus", f"hiltest:{GROUP}", "--lockstep", "--duration", "0.2",
               "--no-log", "--allow-skip")  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    assert [e["kwargs"] for e in _recorded(plugin) if e["event"] == "open"] == [{}, {}]


def test_config_spelling_opens_the_plugin_from_environment_variables_in_both_processes(plugin, tmp_path):
    require_private_netns()
    env = dict(plugin, HOME=str(tmp_path), CAN_INTERFACE="hiltest", CAN_CHANNEL=GROUP, CAN_BITRATE="125000")
    run = _hil(env, "run", SEC52, "--bus", "config", "--lockstep", "--duration", "0.2", "--no-log",
               "--allow-skip")  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    opens = [e for e in _recorded(env) if e["event"] == "open"]
    assert [(e["channel"], e["kwargs"]) for e in opens] == [(GROUP, {"bitrate": 125000})] * 2
    # Said once, by hil run; the plant child re-reads the same configuration silently.
    assert run.stderr.count(f"python-can's configuration gives hiltest:{GROUP} with bitrate=125000") == 1


def test_unknown_interface_lists_the_known_ones_plugins_included(plugin):
    run = _hil(plugin, "control", SEC52, "--bus", "pcanx:PCAN_USBBUS1", "--no-log")
    assert run.returncode == 2
    line = _one_error_line(run.stderr)
    assert "bus 'pcanx:PCAN_USBBUS1': unknown python-can interface 'pcanx'; known: " in line
    assert "hiltest" in line and "pcan" in line and f"(python-can {can.__version__})" in line


def test_registered_interface_whose_vendor_module_is_missing_says_what_to_install(plugin):
    run = _hil(plugin, "control", SEC52, "--bus", "hilbroken:0", "--no-log", "--duration", "1")
    assert run.returncode == 2
    line = _one_error_line(run.stderr)
    assert "bus 'hilbroken:0': python-can's 'hilbroken' interface is not usable here" in line
    assert "No module named 'hil_vendor_sdk'" in line and "install the driver or library it needs" in line


# ------------------------------------------------------------------ usage and open errors


@pytest.mark.parametrize("command", ["run", "control", "plant", "test"])
def test_data_bitrate_without_fd_is_a_usage_error_in_every_command(capsys, command):
    argv = [command, SEC52, "--bus", "virtual", "--data-bitrate", "2000000"]
    assert main(argv) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert (
        line == "hil: error: --data-bitrate 2000000 needs --fd (it is the bitrate of the CAN FD data phase)"
    )


@pytest.mark.parametrize("flag", ["--bitrate", "--data-bitrate"])
def test_a_bitrate_of_zero_is_a_usage_error(capsys, flag):
    assert main(["control", SEC52, "--bus", "virtual", "--fd", flag, "0"]) == 2
    assert _one_error_line(capsys.readouterr().err) == f"hil: error: {flag} must be > 0 bit/s, got 0"


@pytest.mark.parametrize(
    "bus,needle",
    [
        ("pcan:PCAN_USBBUS1", "python-can's 'pcan' interface"),
        ("kvaser:0", "python-can's 'kvaser' interface"),
        ("slcan:/dev/ttyACM0", "python-can's 'slcan' interface"),
    ],
)
def test_hardware_interface_without_its_driver_or_device_gives_one_line_and_exit_2(capsys, bus, needle):
    """Here there is no PCAN-Basic, canlib, pyserial or adapter: each says so in one line."""
    assert main(["control", SEC52, "--bus", bus, "--no-log", "--duration", "1"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"hil: error: bus '{bus}': ") and needle in line


def test_an_interface_that_never_opens_times_out_with_one_line(tmp_path, monkeypatch, capsys):
    """The driver blocks until the test releases it: the command can only have returned by
    giving up at OPEN_TIMEOUT, not by waiting for the driver (no clock read here)."""
    (tmp_path / "hil_test_hang.py").write_text(
        "import threading\nimport can\n\n"
        "STARTED, RELEASE, RETURNED = threading.Event(), threading.Event(), threading.Event()\n\n"
        "class HangBus(can.BusABC):\n"
        "    def __init__(self, channel, **kwargs):\n"
        "        STARTED.set()\n"
        "        RELEASE.wait(60)  # a driver waiting for a device that never answers\n"
        "        RETURNED.set()\n"
        "        raise can.CanInitializationError('gave up')\n\n"
        "    def send(self, msg, timeout=None):\n"
        "        pass\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(can.interfaces.BACKENDS, "hilhang", ("hil_test_hang", "HangBus"))
    monkeypatch.setattr(hil.links.can.bus, "OPEN_TIMEOUT", 0.3)
    assert main(["control", SEC52, "--bus", "hilhang:/dev/ttyS0", "--no-log", "--duration", "1"]) == 2
    driver = sys.modules["hil_test_hang"]
    assert not driver.RETURNED.is_set()  # it gave up on a driver still opening
    assert driver.STARTED.wait(10)  # (the driver was called; under load perhaps only now)
    driver.RELEASE.set()
    assert driver.RETURNED.wait(10)
    for thread in [t for t in threading.enumerate() if t.name == "hil-open-hilhang"]:
        thread.join(10)
        assert not thread.is_alive()
    line = _one_error_line(capsys.readouterr().err)
    assert "bus 'hilhang:/dev/ttyS0': cannot open python-can's 'hilhang' interface: " in line
    assert "TimeoutError: did not open within 0.3 s" in line


@pytest.mark.parametrize(
    "bus,needle",
    [
        ("socketcand:can0", "expected socketcand:CHANNEL@HOST[:PORT]"),
        ("socketcand:can0@host:0", "port 1-65535"),
        ("socketcand:@host", "expected socketcand:CHANNEL@HOST[:PORT]"),
    ],
)
def test_bad_socketcand_spelling_is_one_line(capsys, bus, needle):
    assert main(["control", SEC52, "--bus", bus, "--no-log"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert f"bus '{bus}'" in line and needle in line


# ------------------------------------------------------------------ the grammar


@pytest.mark.parametrize(
    "bus,options,keywords",
    [
        ("pcan:PCAN_USBBUS1", {"bitrate": 500000}, {"channel": "PCAN_USBBUS1", "bitrate": 500000}),
        ("kvaser:0", {}, {"channel": 0}),  # as python-can's own loader reads "0"
        ("slcan:/dev/ttyACM0@115200", {}, {"channel": "/dev/ttyACM0@115200"}),
        ("socketcand:can0@10.0.0.5", {}, {"channel": "can0", "host": "10.0.0.5", "port": 29536}),
        ("socketcand:vcan1@h.local:29537", {}, {"channel": "vcan1", "host": "h.local", "port": 29537}),
        ("socketcan:can0", {"fd": True}, {"channel": "can0", "fd": True}),
        (
            "socketcan:can0",
            {"bitrate": 1000000, "fd": True, "data_bitrate": 8000000},
            {"channel": "can0", "bitrate": 1000000, "fd": True, "data_bitrate": 8000000},
        ),
        ("udp", {}, {"channel": "239.74.163.2", "port": 43113, "hop_limit": 0, "fd": False}),
        (
            "udp_multicast:239.1.2.3",
            {"fd": True},
            {"channel": "239.1.2.3", "port": 43113, "hop_limit": 0, "fd": True},
        ),
        ("virtual", {}, {"channel": "hil", "receive_own_messages": False}),
    ],
)
def test_can_bus_gets_the_channel_hils_fixed_settings_and_only_the_options_given(bus, options, keywords):
    assert bus_keywords(parse_bus_spec(bus, **options)) == keywords


@pytest.mark.parametrize(
    "bus,argv",
    [
        ("kvaser:0", ["--bitrate", "250000"]),
        ("socketcand:can0@10.0.0.5:29537", ["--fd", "--data-bitrate", "2000000"]),
        ("udp:239.1.2.3", ["--no-filter"]),
        ("virtual:x", ["--bitrate", "500000", "--fd", "--data-bitrate", "2000000", "--no-filter"]),
    ],
)
def test_spec_round_trips_through_the_plant_childs_command_line(bus, argv):
    spec = spec_from_args(build_parser().parse_args(["run", SEC52, "--bus", bus, *argv]))
    child = build_parser().parse_args(["plant", SEC52, *spec.cli_args()])
    assert spec_from_args(child) == spec
    assert parse_bus_spec(str(spec), **{k: getattr(spec, k) for k in ("bitrate", "fd", "data_bitrate")},
                          kernel_filter=spec.kernel_filter) == spec  # fmt: skip


def test_udp_multicast_by_its_python_can_name_is_refused_outside_a_private_namespace(monkeypatch):
    monkeypatch.setattr(hil.links.can.bus, "in_private_netns", lambda: False)
    with pytest.raises(BusError, match="only allowed in a private network namespace"):
        preflight(parse_bus_spec("udp_multicast:239.1.2.3"))


# ------------------------------------------------------------------ python-can's configuration


@pytest.fixture
def can_config(tmp_path, monkeypatch):
    """A clean python-can configuration: no CAN_* variables, ``~`` is ``tmp_path``."""
    for name in list(os.environ):
        if name.startswith("CAN_"):
            monkeypatch.delenv(name)
    monkeypatch.setenv("HOME", str(tmp_path))
    return monkeypatch


def test_config_with_environment_variables_opens_the_virtual_bus_in_process(can_config, capsys):
    can_config.setenv("CAN_INTERFACE", "virtual")
    can_config.setenv("CAN_CHANNEL", "from-env")
    spec = parse_bus_spec("config")
    assert (spec.interface, spec.channel, spec.in_process, str(spec)) == (
        "virtual",
        "from-env",
        True,
        "config",
    )
    assert (
        main(["run", SEC52, "--bus", "config", "--lockstep", "--duration", "0.5", "--no-log", "--allow-skip"])
        == 0
    )
    captured = capsys.readouterr()
    assert "cycles: 50 run, 50 with a fresh state" in captured.out
    assert "hil: bus 'config': python-can's configuration gives virtual:from-env" in captured.err


def test_config_context_reads_the_suffixed_variables(can_config):
    can_config.setenv("CAN_INTERFACE_BENCH", "virtual")
    can_config.setenv("CAN_CHANNEL_BENCH", "bench")
    assert (parse_bus_spec("config:BENCH").channel, str(parse_bus_spec("config:BENCH"))) == (
        "bench",
        "config:BENCH",
    )


def test_config_file_section_and_bitrate_and_the_command_line_bitrate_wins(can_config, tmp_path):
    (tmp_path / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = from-file\nbitrate = 250000\n"
        "[rig]\ninterface = virtual\nchannel = rig\n"
    )
    assert bus_keywords(parse_bus_spec("config")) == {
        "channel": "from-file",
        "bitrate": 250000,
        "receive_own_messages": False,
    }
    assert bus_keywords(parse_bus_spec("config", bitrate=500000))["bitrate"] == 500000
    # [rig] first, then [default] for what it does not say: python-can's own order.
    assert bus_keywords(parse_bus_spec("config:rig"))["channel"] == "rig"


def test_explicit_interface_and_channel_ignore_python_cans_configuration(can_config, tmp_path):
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = x\nbitrate = 250000\n")
    can_config.setenv("CAN_BITRATE", "125000")
    assert bus_keywords(parse_bus_spec("virtual:mine")) == {"channel": "mine", "receive_own_messages": False}
    assert parse_bus_spec("virtual").channel == "hil"  # the short form is hil's own default


def test_bare_interface_takes_its_channel_from_the_configuration(can_config):
    can_config.setenv("CAN_INTERFACE", "socketcan")
    can_config.setenv("CAN_CHANNEL", "vcan9")
    spec = parse_bus_spec("socketcan")
    assert (spec.interface, spec.channel, str(spec)) == ("socketcan", "vcan9", "socketcan")
    with pytest.raises(BusError, match=r"^bus 'socketcan': no network interface 'vcan9'"):
        preflight(spec)


def test_bare_interface_does_not_borrow_another_interfaces_channel(can_config):
    can_config.setenv("CAN_INTERFACE", "pcan")
    can_config.setenv("CAN_CHANNEL", "PCAN_USBBUS1")
    with pytest.raises(BusError, match=r"name the interface, e\.g\. socketcan:vcan0"):
        parse_bus_spec("socketcan")


def test_config_resolving_to_udp_multicast_keeps_the_namespace_rule(can_config, monkeypatch):
    can_config.setenv("CAN_INTERFACE", "udp_multicast")
    can_config.setenv("CAN_CHANNEL", "239.1.2.3")
    monkeypatch.setattr(hil.links.can.bus, "in_private_netns", lambda: False)
    with pytest.raises(BusError, match=r"^bus 'config': udp multicast is only allowed"):
        preflight(parse_bus_spec("config"))


@pytest.mark.parametrize(
    "env,needle",
    [
        ({}, "python-can's configuration names no usable interface"),
        ({"CAN_INTERFACE": "pcanx"}, 'Unknown interface type "pcanx"'),
        ({"CAN_CONFIG": "{not json"}, "python-can's configuration is invalid"),
    ],
)
def test_config_without_a_usable_interface_is_one_line(can_config, capsys, env, needle):
    for name, value in env.items():
        can_config.setenv(name, value)
    assert main(["control", SEC52, "--bus", "config", "--no-log"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("hil: error: bus 'config': ") and needle in line


# ------------------------------------------------------------------ id filters


def _flood(channel: str, stop: threading.Event) -> None:
    """A third node on the bus: frames on ids no node reads, and an extended one on 0x120."""
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        while not stop.is_set():
            bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
            bus.send(can.Message(arbitration_id=0x124, is_extended_id=False, data=bytes(8)))
            bus.send(can.Message(arbitration_id=0x120, is_extended_id=True, data=bytes(8)))
            time.sleep(0.002)
    finally:
        bus.shutdown()


@pytest.mark.parametrize("kernel_filter", [True, False])
def test_filters_keep_foreign_frames_from_the_controller_unless_no_filter(sec52, kernel_filter):
    channel = f"foreign-{kernel_filter}"
    stop = threading.Event()
    flood = threading.Thread(target=_flood, args=(channel, stop), daemon=True)
    flood.start()
    frames: list[dict] = []
    try:
        spec = parse_bus_spec(f"virtual:{channel}", kernel_filter=kernel_filter)
        outcome, code = run_hil(sec52, spec, True, 0.5, hooks={"on_frame": frames.append})
    finally:
        stop.set()
        flood.join(5)
    assert code == 0 and outcome.stats.cycles == 50 and outcome.stats.stepped == 50
    rx = {(f["id"], f.get("reject")) for f in frames if f["direction"] == "rx"}
    unknown = outcome.port.decoder.stats["unknown_id"]
    if kernel_filter:
        assert {i for i, _ in rx} == {0x120, 0x122} and unknown == 0
    else:
        # All three foreign kinds read and refused, the extended 0x120 included.
        assert {(0x7FF, "unknown_id"), (0x124, "unknown_id"), (0x120, "unknown_id")} <= rx and unknown >= 3


def test_plant_and_controller_ports_filter_exactly_the_ids_they_read(sec52, monkeypatch):
    seen: list[list[dict]] = []
    set_filters = can.BusABC.set_filters

    def spy(self, filters=None):
        if filters:  # not python-can's own reset when a bus opens
            seen.append(filters)
        set_filters(self, filters)

    monkeypatch.setattr(can.BusABC, "set_filters", spy)
    outcome, code = run_hil(sec52, parse_bus_spec("virtual:filters"), True, 0.2)
    assert code == 0 and outcome.stats.cycles == 20
    assert sorted(seen, key=len) == [PLANT_FILTERS, CONTROLLER_FILTERS]


def test_lockstep_run_over_virtual_still_passes_with_filters(capsys):
    assert main(["run", SEC52, "--bus", "virtual:filtered", "--lockstep", "--duration", "1", "--no-log",
                 "--allow-skip"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "cycles: 100 run, 100 with a fresh state" in out and "lost 0" in out


def test_options_an_interface_does_not_use_do_not_stop_it_opening():
    """The virtual bus has no bitrate: python-can's buses take unknown keywords and ignore them."""
    bus = open_bus(parse_bus_spec("virtual:opts", bitrate=500000, fd=True, data_bitrate=2000000))
    try:
        assert isinstance(bus, can.BusABC)
    finally:
        bus.shutdown()


def test_describe_names_what_the_configuration_resolved_and_the_options():
    spec = BusSpec("virtual", "x", origin="config", bitrate=500000, fd=True, data_bitrate=2000000)
    assert spec.describe() == "config (virtual:x, bitrate 500000, fd, data bitrate 2000000)"
    assert parse_bus_spec("kvaser:0", kernel_filter=False).describe() == "kvaser:0 (no filter)"
