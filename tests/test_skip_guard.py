"""The skip guard of tests/conftest.py (issue 16 item 7): with CI=true a skip for a reason not
in ``ALLOWED_CI_SKIPS`` fails the run, an allowed one does not, and without CI nothing changes.
Each case is a small pytest session of its own (pytester), with the guard loaded as a plugin."""

from __future__ import annotations

import pytest

from tests.conftest import ALLOWED_CI_SKIPS, ROOT

pytest_plugins = ["pytester"]

UNEXPLAINED = """
import pytest

def test_runs():
    pass

def test_skips_for_no_good_reason():
    pytest.skip("the frobnicator is not plugged in")
"""

ALLOWED = """
import pytest

def test_runs():
    pass

def test_skips_for_an_allowed_reason():
    pytest.skip("no can0 and can1 (real CAN controllers); run under HIL_VM_CAN_CARDS=2 tests/vm/run-in-vm.sh")
"""

MODULE_LEVEL = """
import pytest

pytest.importorskip("a_required_dependency_that_is_missing")

def test_never_collected():
    pass
"""

XFAIL_AND_FIXTURE_SKIP = """
import pytest

@pytest.fixture
def hardware():
    pytest.skip("no such adapter here")

@pytest.mark.xfail(reason="known", strict=True)
def test_expected_failure():
    assert False

def test_needs_hardware(hardware):
    pass
"""


@pytest.fixture
def run(pytester, monkeypatch):
    """``run(source, ci)``: a session of one test module under CI=``ci`` (None: unset)."""
    monkeypatch.syspath_prepend(str(ROOT))

    def go(source: str, ci: str | None) -> pytest.RunResult:
        if ci is None:
            monkeypatch.delenv("CI", raising=False)
        else:
            monkeypatch.setenv("CI", ci)
        pytester.makepyfile(test_module=source)
        return pytester.runpytest("-p", "tests.conftest", "-p", "no:cacheprovider", "-rs")

    return go


def test_an_unexplained_skip_fails_the_run_in_ci(run):
    result = run(UNEXPLAINED, "true")
    assert result.ret != 0
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*not allowed in tests/conftest.py ALLOWED_CI_SKIPS: the frobnicator is not plugged in*"])


def test_an_allowed_skip_passes_in_ci(run):
    result = run(ALLOWED, "true")
    assert result.ret == 0
    result.assert_outcomes(passed=1, skipped=1)


def test_a_module_skipped_at_import_fails_the_run_in_ci(run):
    result = run(MODULE_LEVEL, "true")
    assert result.ret != 0
    result.stdout.fnmatch_lines(["*ALLOWED_CI_SKIPS: could not import 'a_required_dependency_that_is_missing'*"])


def test_a_fixture_skip_fails_in_ci_and_an_xfail_is_no_skip(run):
    result = run(XFAIL_AND_FIXTURE_SKIP, "true")
    assert result.ret != 0
    result.assert_outcomes(xfailed=1, errors=1)  # the skip in setup becomes a setup failure


@pytest.mark.parametrize("ci", [None, "false"])
def test_outside_ci_an_unexplained_skip_is_a_skip(run, ci):
    result = run(UNEXPLAINED, ci)
    assert result.ret == pytest.ExitCode.OK
    result.assert_outcomes(passed=1, skipped=1)


def test_outside_ci_a_module_skipped_at_import_is_a_skip(run):
    result = run(MODULE_LEVEL, None)
    assert result.ret == pytest.ExitCode.NO_TESTS_COLLECTED  # pytest's own answer, unchanged
    result.assert_outcomes(skipped=1)


def test_every_allowed_reason_is_one_a_test_gives():
    """No stale entry: each allowed reason is the text of a skip somewhere in tests/."""
    own = ("conftest.py", "test_skip_guard.py")
    sources = "".join(p.read_text() for p in (ROOT / "tests").glob("*.py") if p.name not in own)
    for reason in ALLOWED_CI_SKIPS:
        assert reason in sources, reason
