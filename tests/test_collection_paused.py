"""The loops run without garbage collection (a full one takes milliseconds, longer than a
1 kHz period), and leave the collector as they found it, also when two loops of one process
(the controller and an in-process plant) overlap; a test that leaves a loop running fails
(the guard of tests/conftest.py), not the later tests of its worker."""

from __future__ import annotations

import gc
import threading

import pytest

from hil.links.can.bus import parse_bus_spec
from hil.nodes.clock import collection_paused
from hil.nodes.runner import run_hil
from hil.sim.plant import PlantSimulator
from tests.conftest import ROOT

pytest_plugins = ["pytester"]


@pytest.fixture
def collector_enabled():
    was = gc.isenabled()
    gc.enable()
    yield
    (gc.enable if was else gc.disable)()


def test_the_collector_is_off_inside_and_on_again_after_and_garbage_is_collected_first(collector_enabled):
    class Cycle:
        """An object in a reference cycle: only the collector frees it."""

    a, b = Cycle(), Cycle()
    a.other, b.other = b, a
    ref = __import__("weakref").ref(a)
    del a, b
    with collection_paused():
        assert ref() is None and not gc.isenabled()
    assert gc.isenabled()


def test_a_collector_off_before_stays_off_after(collector_enabled):
    gc.disable()
    with collection_paused():
        assert not gc.isenabled()
    assert not gc.isenabled()


def test_overlapping_blocks_in_two_threads_turn_it_on_only_when_the_last_one_ends(collector_enabled):
    entered, release = threading.Event(), threading.Event()
    seen = []

    def other() -> None:
        with collection_paused():
            entered.set()
            release.wait(5)
            seen.append(gc.isenabled())

    t = threading.Thread(target=other)
    with collection_paused():
        t.start()
        assert entered.wait(5)
    assert not gc.isenabled()  # the other thread's block is still open
    release.set()
    t.join(5)
    assert seen == [False] and gc.isenabled()


def test_the_plant_node_steps_its_plant_with_the_collector_off_even_where_the_controller_leaves_it_on(
    collector_enabled, sec52, monkeypatch
):
    import contextlib

    import hil.nodes.controller

    monkeypatch.setattr(hil.nodes.controller, "collection_paused", contextlib.nullcontext)
    seen: list[bool] = []
    advance = PlantSimulator.advance

    def watched(self, u):
        seen.append(gc.isenabled())
        advance(self, u)

    monkeypatch.setattr(PlantSimulator, "advance", watched)
    outcome, code = run_hil(sec52, parse_bus_spec("virtual:gc"), lockstep=True, duration=0.5)
    assert code == 0 and outcome.stats.cycles == 50
    assert len(seen) == 50 and not any(seen)
    assert gc.isenabled()


LEFT_RUNNING = """
import threading
import time

import tests.conftest
from hil.nodes.clock import collection_paused, collection_paused_blocks

tests.conftest.LOOP_END_GRACE = 0.5  # s: this session need not wait the default 5 s
stuck = threading.Event()

def loop(seconds):
    with collection_paused():
        stuck.wait(seconds)

def test_leaves_a_loop_waiting():
    threading.Thread(target=loop, args=(60.0,), daemon=True).start()
    time.sleep(0.05)

def test_whose_loop_ends_within_the_grace():
    threading.Thread(target=loop, args=(0.2,), daemon=True).start()
    time.sleep(0.05)

def test_after_them():
    assert collection_paused_blocks() == 1  # the stuck loop's, which this test is not blamed for
"""


def test_the_test_that_leaves_a_loop_running_fails_and_the_next_ones_do_not(pytester, monkeypatch):
    # A session of its own in a process of its own (the stuck thread must not reach this one),
    # with the guard of tests/conftest.py loaded as a plugin.
    pytester.makepyfile(test_module=LEFT_RUNNING)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    result = pytester.runpytest_subprocess("-p", "tests.conftest", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=3, errors=1)
    result.stdout.fnmatch_lines(
        ["*ERROR at teardown of test_leaves_a_loop_waiting*", "*1 loop(s) still running 0.5 s after the test*"]
    )
