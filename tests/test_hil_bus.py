"""Closed loop over a real bus: lockstep over udp_multicast (two processes) and virtual,
and a real-time run over udp. Compared to the offline simulation to the bit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hil.links.can.bus import parse_bus_spec
from hil.nodes.runner import run_hil, summarize
from hil.scenario.config import Criterion
from hil.sim.simulate import simulate
from tests.netns_guard import require_private_netns
from tests.witness import Witness


@pytest.fixture(scope="module")
def sim_codec(sec52):
    return simulate(sec52, "anneftcs", codec=True)


@pytest.fixture(scope="module")
def sim_plain(sec52):
    return simulate(sec52, "anneftcs")


def check_lockstep_against_sim(sec52, outcome, sim_codec, sim_plain):
    _, passed, data = summarize(sec52, outcome)
    tr = outcome.trace
    assert len(tr) == 3000 and outcome.stats.cycles == 3000
    assert passed and all(c["passed"] and not c["skipped"] for c in data["criteria"])
    assert tr["u"].tobytes() == sim_codec["u"].tobytes()
    assert tr["x1"].tobytes() == sim_codec["x1"].tobytes()
    assert np.max(np.abs(tr["x1"] - sim_plain["x1"])) <= 1e-2
    assert np.array_equal(tr["t"], sim_codec["t"])


def test_lockstep_over_udp_between_two_processes_is_bit_identical_to_codec_sim(sec52, sim_codec, sim_plain):
    require_private_netns()
    outcome, plant_code = run_hil(sec52, parse_bus_spec("udp"), lockstep=True, duration=None, keep_trace=True)
    assert plant_code == 0
    check_lockstep_against_sim(sec52, outcome, sim_codec, sim_plain)
    dec = outcome.port.decoder.stats
    assert dec["accepted"] == 6000 and dec["bad_crc"] == 0


def test_lockstep_over_virtual_bus_is_bit_identical_to_codec_sim(sec52, sim_codec, sim_plain):
    outcome, plant_code = run_hil(
        sec52, parse_bus_spec("virtual:lockstep-test"), lockstep=True, duration=None, keep_trace=True
    )
    assert plant_code == 0
    check_lockstep_against_sim(sec52, outcome, sim_codec, sim_plain)


@pytest.mark.timing
def test_realtime_over_udp_completes_expected_cycles_and_meets_its_window_criteria(sec52):
    require_private_netns()
    sc = replace(
        sec52,
        criteria=(
            Criterion("max_abs_y", 2.0, 3.0, max=0.05),
            Criterion("max_abs_x2", 0.0, 3.0, max=5.0),
        ),
    )
    with Witness(sc.ts) as w:
        outcome, plant_code = run_hil(sc, parse_bus_spec("udp"), lockstep=False, duration=3.0)
    pauses = w.pauses
    assert pauses is not None
    st = outcome.stats
    assert st.cycles + st.overruns == 300
    # What a pause of the machine costs, and only that (the witness's); the loop's own
    # late wake-ups and overruns within the witness's.
    assert pauses.stats_excess(st) == {}, f"{st}; {pauses}"
    text, passed, data = summarize(sc, outcome)
    assert passed, text
    assert [c["skipped"] for c in data["criteria"]] == [False, False]
    assert plant_code == 0
