"""The pytest plugin (issue 19), run by pytest's own ``pytester`` on the example module.

``--hil-bus virtual`` passes every example test; an impossible settling time fails with the
figure, its window and the log path in the message and in the JUnit XML; ``--hil-bus udp``
(the private namespace of tests/netns.sh) runs the same tests with the plant as a process.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from junitparser import JUnitXml, Properties, TestCase

from tests.netns_guard import require_private_netns

pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parent.parent


def _properties(case: TestCase) -> dict[str, str]:
    """A test case's <properties> (pytest writes record_property there) as read by junitparser."""
    props = case.child(Properties)
    return {} if props is None else {p.name: p.value for p in props}
EXAMPLE = ROOT / "examples" / "test_hil_example.py"

IMPOSSIBLE = '''
def test_impossible_settling_time(hil):
    run = hil.run("paper_sec5_2", duration=13.0)
    assert run.settles(within=0.01, band=0.05, after=10.0, end=13.0)
'''

TWO_PROCESSES = '''
import subprocess


def test_the_plant_is_a_process_of_its_own(hil, monkeypatch):
    started = []
    popen = subprocess.Popen

    def spy(cmd, *args, **kwargs):
        started.append(cmd)
        return popen(cmd, *args, **kwargs)

    monkeypatch.setattr(subprocess, "Popen", spy)
    run = hil.run("paper_sec5_2", duration=10.0)
    assert run.passed and run.bus.startswith("udp")
    assert run.criteria_counts.line() == "6 criteria: 1 judged, 1 passed, 0 failed, 5 not judged"
    plants = [c for c in started if isinstance(c, list) and c[1:4] == ["-m", "hil", "plant"]]
    assert len(plants) == 1, started  # python -m hil plant CONFIG --bus udp ...
'''


@pytest.fixture
def examples(pytester: pytest.Pytester) -> pytest.Pytester:
    shutil.copy(EXAMPLE, pytester.path / EXAMPLE.name)
    shutil.copytree(EXAMPLE.parent / "scenarios", pytester.path / "scenarios")
    return pytester


def test_the_example_module_passes_and_an_impossible_settling_time_names_figure_window_log(
    examples: pytest.Pytester,
) -> None:
    examples.makepyfile(test_impossible=IMPOSSIBLE)
    xml = examples.path / "junit.xml"
    result = examples.runpytest("--hil-bus", "virtual", f"--junitxml={xml}", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=5, failed=1)
    figure = "settles(|y| <= 0.05 within 0.01 s after 10 s) over [10, 13) s: FAILS, settled after 2.4"
    out = result.stdout.str()
    assert f"E       assert {figure}" in out
    result.stdout.fnmatch_lines(["*- hil logs -*", "*test_impossible_settling_ti*/paper_sec5_2.mcap"])
    cases = {c.name: c for suite in JUnitXml.fromfile(str(xml)) for c in suite}
    assert len(cases) == 6
    failed = cases["test_impossible_settling_time"]
    [failure] = failed.result
    props = _properties(failed)
    log = Path(props["hil_log"])
    assert log.name == "paper_sec5_2.mcap" and log.exists()
    for text in (failure.message, failure.text):
        assert figure in text and str(log) in text
    passed = cases["test_scenario_files_pass[sec5_2_first_step]"]  # the marker's ids: the file stems
    assert not passed.result and "hil_log" not in _properties(passed)
    assert "test_scenario_files_pass[sec5_1_ismc_constant_fault]" in cases


def test_over_udp_the_example_module_runs_as_two_processes(examples: pytest.Pytester) -> None:
    require_private_netns()
    examples.makepyfile(test_two_processes=TWO_PROCESSES)
    result = examples.runpytest("--hil-bus", "udp", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=6)


def test_the_bus_comes_from_the_option_else_the_environment_else_virtual(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytester.makepyfile(
        test_bus="""
        import os

        def test_bus(hil):
            assert hil.bus == os.environ["EXPECT_BUS"]
            assert hil.lockstep is (os.environ["EXPECT_LOCKSTEP"] == "1")
        """
    )
    monkeypatch.delenv("HIL_BUS", raising=False)
    for env, args, expect, lockstep in (
        (None, [], "virtual", "1"),
        ("virtual:fromenv", [], "virtual:fromenv", "1"),
        ("virtual:fromenv", ["--hil-bus", "virtual:fromoption", "--hil-realtime"], "virtual:fromoption", "0"),
        (None, ["--hil-realtime", "--hil-lockstep"], "virtual", "1"),
    ):
        if env is None:
            monkeypatch.delenv("HIL_BUS", raising=False)
        else:
            monkeypatch.setenv("HIL_BUS", env)
        monkeypatch.setenv("EXPECT_BUS", expect)
        monkeypatch.setenv("EXPECT_LOCKSTEP", lockstep)
        pytester.runpytest(*args, "-p", "no:cacheprovider").assert_outcomes(passed=1)


def test_a_session_without_the_fixture_is_left_alone(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        test_plain="""
        def test_fails():
            assert 1 == 2
        """
    )
    xml = pytester.path / "plain.xml"
    result = pytester.runpytest(f"--junitxml={xml}", "-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    out = result.stdout.str().replace("plugins: hil-", "plugins: ")  # the header lists the plugin
    assert "hil" not in out
    [case] = [c for suite in JUnitXml.fromfile(str(xml)) for c in suite]
    assert _properties(case) == {}
    assert "--hil-bus=BUS" in pytester.runpytest("--help").stdout.str()


def test_the_marker_refuses_a_directory_without_scenarios(pytester: pytest.Pytester) -> None:
    (pytester.path / "empty").mkdir()
    pytester.makepyfile(
        test_marker="""
        import pytest

        @pytest.mark.hil_scenarios("empty")
        def test_each(scenario):
            pass
        """
    )
    result = pytester.runpytest("-p", "no:cacheprovider")
    assert result.ret != 0
    result.stdout.fnmatch_lines(["*hil_scenarios: *empty: no *.toml scenario files in this directory*"])
