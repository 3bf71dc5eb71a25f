"""`hil run` waits for the plant child to say it is ready; the start timeout counts from then."""

from __future__ import annotations

from dataclasses import replace

import pytest

from hil.errors import UserError
from hil.links.can.bus import parse_bus_spec
from hil.nodes.runner import PlantProcess, run_hil
from tests.netns_guard import require_private_netns


def _slow_start(monkeypatch: pytest.MonkeyPatch, shell: str) -> None:
    """Prefix the plant child's command with a shell snippet (runs before the interpreter)."""
    start = PlantProcess.start

    def delayed(self: PlantProcess) -> None:
        if self._thread is None:
            self._cmd = ["sh", "-c", f'{shell}; exec "$@"', "sh", *self._cmd]
        start(self)

    monkeypatch.setattr(PlantProcess, "start", delayed)


@pytest.mark.timing
def test_plant_slower_to_start_than_the_start_timeout_still_runs(sec52, monkeypatch):
    require_private_netns()
    # The plant takes 3 s to start; the controller waits only 1 s for the first state, which
    # counts from the plant's "ready": the run goes through.
    _slow_start(monkeypatch, "sleep 3")
    quick = replace(sec52, hil=replace(sec52.hil, start_timeout=1.0))
    outcome, code = run_hil(quick, parse_bus_spec("udp"), lockstep=True, duration=1.0)
    assert code == 0
    assert outcome.stats.cycles == 100 and outcome.stats.stepped == 100
    assert outcome.stats.safe_cycles == 0


def test_plant_that_dies_before_it_is_ready_is_one_clear_error(sec52, monkeypatch):
    require_private_netns()
    _slow_start(monkeypatch, "exit 7")
    with pytest.raises(UserError, match="plant emulator exited with code 7 before it was ready"):
        run_hil(sec52, parse_bus_spec("udp"), lockstep=True, duration=1.0)


def test_plant_that_never_gets_ready_times_out_with_the_setting_named(sec52, monkeypatch):
    require_private_netns()
    _slow_start(monkeypatch, "sleep 30")
    impatient = replace(sec52, hil=replace(sec52.hil, ready_timeout=1.5))
    with pytest.raises(UserError, match=r"did not get ready within 1.5 s \(\[hil\] ready_timeout\)"):
        run_hil(impatient, parse_bus_spec("udp"), lockstep=True, duration=1.0)
