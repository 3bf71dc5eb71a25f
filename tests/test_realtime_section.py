"""A real-time run started from a longer-lived process (the Python API, a pytest session)
leaves its scheduling as it found it: a process left SCHED_FIFO hands the policy to every
child it starts, and a busy child then starves the rest (it hung this suite once)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hil.nodes.clock import realtime_section


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="no POSIX scheduling on this platform")
def test_the_realtime_section_restores_policy_and_cpus_and_children_run_as_before() -> None:
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0))
    with realtime_section(cpu=min(os.sched_getaffinity(0))) as warnings:
        inside = os.sched_getscheduler(0)
        if not warnings:  # granted here (root): the section really was SCHED_FIFO on one CPU
            assert inside == os.SCHED_FIFO and len(os.sched_getaffinity(0)) == 1
    after = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0))
    assert after == before
    child = subprocess.run(
        [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"], capture_output=True, text=True, check=True
    )
    assert int(child.stdout) == before[0]
