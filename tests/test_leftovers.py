"""The loop guard of tests/conftest.py (issue 26 item 7): a test that leaves a thread or a child
process running fails (an error at its teardown, naming it), and so does a module whose fixture
leaves one (at the module's teardown); a test that ends what it started passes. Each case is a
pytest session of its own (pytester), with the conftest loaded as a plugin."""

from __future__ import annotations

import os

import pytest

from tests.conftest import ROOT

pytest_plugins = ["pytester"]

CASES = """
import subprocess
import sys
import threading

import pytest

stop = threading.Event()


def test_a_thread_left_waiting():
    threading.Thread(target=stop.wait, args=(30,), name="left-behind", daemon=True).start()


def test_a_child_left_running():
    subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])


def test_what_it_started_it_ended():
    t = threading.Thread(target=lambda: None, name="ended")
    t.start()
    t.join()
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
"""

MODULE_FIXTURE = """
import subprocess
import sys

import pytest


@pytest.fixture(scope="module")
def server():
    yield subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])  # never ended


def test_uses_it(server):
    assert server.poll() is None
"""


@pytest.fixture
def run(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch):
    # A pytest process of its own (what its tests leave dies with it), which imports the
    # conftest as a plugin from the checkout.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))

    def go(source: str) -> pytest.RunResult:
        pytester.makepyfile(test_module=source)
        return pytester.runpytest_subprocess("-p", "tests.conftest", "-p", "no:cacheprovider", "-p", "no:randomly")

    return go


def test_a_thread_or_a_child_process_left_running_fails_its_test_naming_it(run):
    result = run(CASES)
    result.assert_outcomes(passed=3, errors=2)
    result.stdout.fnmatch_lines([
        "*ERROR at teardown of test_a_thread_left_waiting*",
        "*left running 5.0 s after the test: thread 'left-behind'*",
        "*ERROR at teardown of test_a_child_left_running*",
        "*left running 5.0 s after the test: child process *time.sleep(30)*",
    ])  # fmt: skip
    assert "after the module's fixtures ended" not in result.stdout.str()  # each said once, at its test


def test_a_module_fixture_that_leaves_a_child_running_fails_at_the_module_teardown(run):
    result = run(MODULE_FIXTURE)
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines([
        "*ERROR at teardown of test_uses_it*",
        "*left running 5.0 s after the module's fixtures ended: child process *time.sleep(30)*",
    ])  # fmt: skip
