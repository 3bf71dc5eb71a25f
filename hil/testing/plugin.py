"""The pytest plugin of ``hil`` (entry point ``pytest11``; inert until a test uses it).

* the ``hil`` fixture (``HilFixture``): ``hil.run("paper_sec5_2")`` runs a scenario on the
  session's bus, keeps its MCAP log in the test's ``tmp_path``, and returns a ``hil.api.Run``;
* ``--hil-bus BUS`` (else the environment variable ``HIL_BUS``, else ``virtual``) chooses the
  bus of every run of the session; ``--hil-lockstep`` (default) or ``--hil-realtime``;
* ``@pytest.mark.hil_scenarios("dir")`` parametrizes the test's ``scenario`` argument over
  the ``*.toml`` files of a directory (relative to the test module), as ``hil test DIR`` reads it;
* a test that fails after a run names its logs: a ``hil_log`` property (``record_property``,
  so the JUnit XML has it), a ``hil logs`` section of the report and the failure message.

This module imports nothing of ``hil`` at its top: a session that uses none of it pays for
nothing and sees nothing change but the options in ``pytest --help``.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

ENV_BUS = "HIL_BUS"
ENV_FIRMWARE = "HIL_FIRMWARE"
DEFAULT_BUS = "virtual"
MARKER = "hil_scenarios"
_LOGS = pytest.StashKey[list]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hil", "hardware-in-the-loop runs (the hil fixture)")
    group.addoption(
        "--hil-bus",
        metavar="BUS",
        default=None,
        help=f"the bus of every hil run of the session, as hil run --bus takes it (virtual, auto, udp, "
        f"vcan0, pcan:PCAN_USBBUS1, mavlink, ...); default ${ENV_BUS}, else {DEFAULT_BUS}",
    )
    group.addoption(
        "--hil-firmware",
        choices=("sil", "pil"),
        default=None,
        help=f"every hil run of the session against the C firmware, as hil run --firmware runs it (sil: a "
        f"host program; pil: on QEMU's emulated Cortex-M7), the plant's side judged; default ${ENV_FIRMWARE}, "
        "else hil's own controller on --hil-bus",
    )
    group.addoption(
        "--hil-lockstep",
        dest="hil_lockstep",
        action="store_true",
        default=True,
        help="hil runs in lockstep: deterministic, as fast as the machine goes (default)",
    )
    group.addoption(
        "--hil-realtime",
        dest="hil_lockstep",
        action="store_false",
        help="hil runs in real time (the plant paced by its clock, not by the controller's answers)",
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        f"{MARKER}(*paths, argname='scenario'): run the test once per scenario file: the *.toml files "
        "of each directory (relative to the test module), files, or built-in scenario names",
    )


def session_bus(config: pytest.Config) -> str:
    """The bus of the session: ``--hil-bus``, else ``$HIL_BUS``, else ``virtual``."""
    return config.getoption("hil_bus") or os.environ.get(ENV_BUS) or DEFAULT_BUS


def session_firmware(config: pytest.Config) -> str | None:
    """The firmware of the session: ``--hil-firmware``, else ``$HIL_FIRMWARE``, else None (hil's
    own controller)."""
    chosen = config.getoption("hil_firmware") or os.environ.get(ENV_FIRMWARE) or None
    if chosen is not None and chosen not in ("sil", "pil"):
        raise pytest.UsageError(f"${ENV_FIRMWARE}={chosen!r}: sil or pil")
    return chosen


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    for mark in metafunc.definition.iter_markers(MARKER):
        argname = mark.kwargs.get("argname", "scenario")
        if argname not in metafunc.fixturenames:
            raise pytest.UsageError(
                f"{metafunc.definition.nodeid}: @pytest.mark.{MARKER} gives the argument "
                f"'{argname}', which the test does not take"
            )
        from hil.campaign.suite import scenario_files
        from hil.errors import UserError

        here = Path(metafunc.definition.path).parent
        paths = [p if Path(p).is_absolute() or not (here / p).exists() else here / p for p in mark.args]
        try:
            files = scenario_files(paths)
        except UserError as exc:
            raise pytest.UsageError(f"{metafunc.definition.nodeid}: @pytest.mark.{MARKER}: {exc}") from None
        metafunc.parametrize(argname, files, ids=[f.stem for f in files])


class HilFixture:
    """What the ``hil`` fixture gives a test: runs on the session's bus, logs in its tmp dir.

    :ivar bus: the session's bus (``--hil-bus``, ``$HIL_BUS``, ``virtual``)
    :ivar lockstep: ``--hil-lockstep`` (default) or not (``--hil-realtime``)
    :ivar firmware: ``--hil-firmware`` (``$HIL_FIRMWARE``): ``sil``, ``pil``, or None (hil's controller)
    :ivar log_dir: where the test's logs go (its ``tmp_path``)
    :ivar runs: the runs the test made, in order
    """

    def __init__(self, bus: str, lockstep: bool, log_dir: Path, logs: list[Path], firmware: str | None = None):
        self.bus = bus
        self.lockstep = lockstep
        self.firmware = firmware
        self.log_dir = log_dir
        self.runs: list[Any] = []
        self._logs = logs

    @property
    def Scenario(self) -> type:
        """``hil.api.Scenario``, for ``hil.Scenario.load(...)`` inside a test."""
        from hil.api import Scenario

        return Scenario

    def load(self, scenario: str | Path) -> Any:
        """``hil.api.Scenario.load``."""
        from hil.api import Scenario

        return Scenario.load(scenario)

    def _log_path(self, name: str) -> Path:
        path = self.log_dir / f"{name}.mcap"
        n = 1
        while path in self._logs or path.exists():
            n += 1
            path = self.log_dir / f"{name}-{n}.mcap"
        self._logs.append(path)
        return path

    def run(
        self,
        scenario: Any,
        duration: float | None = None,
        overrides: Mapping[str, Any] | None = None,
        *,
        trace: bool = True,
        log: bool = True,
    ) -> Any:
        """Run ``scenario`` (a ``Scenario``, file or built-in name) on the session's bus.

        ``overrides``: dotted keys as ``--set`` takes them (``{"controller.anneftcs.k": 20}``).
        The log is ``<tmp_path>/<scenario>.mcap``; a failed test names it.
        """
        from hil.api import Scenario, run

        sc = Scenario.of(scenario)
        if overrides:
            sc = sc.with_(**overrides)
        path = self._log_path(sc.name) if log else None
        if self.firmware is not None:  # the rig chosen for the session: the test stays the same
            r = run(sc, lockstep=self.lockstep, duration=duration, log=path, firmware=self.firmware)
        else:
            r = run(sc, bus=self.bus, lockstep=self.lockstep, duration=duration, log=path, trace=trace)
        self.runs.append(r)
        return r

    def sim(self, scenario: Any, overrides: Mapping[str, Any] | None = None, **kwargs: Any) -> Any:
        """``hil.api.sim`` (offline, no bus), with ``overrides`` as for ``run``."""
        from hil.api import Scenario, sim

        sc = Scenario.of(scenario)
        if overrides:
            sc = sc.with_(**overrides)
        return sim(sc, **kwargs)

    def __repr__(self) -> str:
        where = f"firmware={self.firmware}" if self.firmware is not None else f"bus={self.bus}"
        return f"<hil fixture {where} {'lockstep' if self.lockstep else 'real time'}>"


@pytest.fixture
def hil(request: pytest.FixtureRequest, tmp_path: Path) -> HilFixture:
    """Run scenarios from a test on the session's bus (``--hil-bus``); see ``HilFixture``."""
    logs: list[Path] = []
    request.node.stash[_LOGS] = logs
    config = request.config
    return HilFixture(session_bus(config), config.getoption("hil_lockstep"), tmp_path, logs, session_firmware(config))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):
    outcome = yield
    logs = item.stash.get(_LOGS, None)
    if not logs:
        return  # a test without the hil fixture (or without a run): nothing changes
    rep = outcome.get_result()
    if not rep.failed:
        return
    written = [p for p in logs if p.exists()]
    for p in written:  # as record_property does: the teardown report (which JUnit XML reads) copies them
        item.user_properties.append(("hil_log", str(p)))
        rep.user_properties.append(("hil_log", str(p)))
    if not written:
        return
    names = ", ".join(map(str, written))
    longrepr = rep.longrepr
    if hasattr(longrepr, "addsection"):
        longrepr.addsection("hil logs", "\n".join(map(str, written)))
    crash = getattr(longrepr, "reprcrash", None)
    if crash is not None:
        # a frozen location (another pytest version): the section above says it
        with contextlib.suppress(AttributeError, TypeError):
            crash.message = f"{crash.message} [hil log: {names}]"
