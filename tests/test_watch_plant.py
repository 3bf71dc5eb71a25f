"""hil run's watch on its plant process: a failed plant ends the run at once; one that exits 0
(all its states sent) leaves the controller the grace to answer the last state."""

from __future__ import annotations

import threading

from hil.nodes.runner import watch_plant


class _ExitedPlant:
    def __init__(self, code: int) -> None:
        self.code = code

    def exited_early(self) -> int:
        return self.code


def _watch(code: int, done_after: float, grace: float) -> tuple[bool, bool]:
    """(the controller was stopped, the controller had finished when the watch returned)."""
    stop, done = threading.Event(), threading.Event()
    timer = threading.Timer(done_after, done.set)
    timer.start()
    watch_plant(_ExitedPlant(code), stop, done, grace)  # type: ignore[arg-type]
    finished = done.is_set()
    timer.cancel()
    return stop.is_set(), finished


def test_a_plant_that_failed_stops_the_controller_at_the_first_look() -> None:
    stopped, finished = _watch(1, done_after=30.0, grace=30.0)
    assert stopped and not finished  # no grace for a failed plant


def test_a_plant_that_exited_0_leaves_the_controller_its_last_cycle() -> None:
    stopped, finished = _watch(0, done_after=0.5, grace=30.0)  # the controller ends within the grace
    assert finished and not stopped


def test_a_plant_that_exited_0_still_ends_a_controller_that_never_finishes() -> None:
    stopped, finished = _watch(0, done_after=30.0, grace=0.5)
    assert stopped and not finished
