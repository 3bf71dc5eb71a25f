"""HIL tests in pytest: copy this file (and scenarios/) into your project's tests.

Run it with the bus of your bench; every run of the session goes over it::

    pytest examples/test_hil_example.py --hil-bus virtual       # a laptop: in-process bus
    pytest examples/test_hil_example.py --hil-bus auto          # CI with vcan0: two processes
    pytest examples/test_hil_example.py --hil-bus pcan:PCAN_USBBUS1 --junitxml=hil.xml

The ``hil`` fixture comes with hil (its pytest plugin); each run's MCAP log is kept in the
test's tmp dir and named in the report (and the JUnit XML) when the test fails.
"""

import pytest


def test_sec5_2_meets_its_criteria_before_and_after_the_fault(hil):
    run = hil.run("paper_sec5_2", duration=20.0)  # the criteria of windows beyond 20 s are skipped
    assert run.passed, run.criteria  # every judged criterion held, and at least one was judged
    assert run.criteria_counts.judged == 3  # [8, 10) and [18, 20) (y, fault error); 3 lie beyond 20 s
    assert run.max_abs("y", 8, 10) <= 0.05  # the spec: |y| < 0.05 over [8, 10) s
    assert run.settles(within=3.0, band=0.05, after=10.0, end=20.0)  # after the fault step at 10 s
    assert run.never("SAFE")


def test_ismc_baseline_rejects_the_constant_fault(hil):
    run = hil.run("paper_sec5_1_ismc", duration=12.0)
    assert run.criterion("max_abs_y").verdict == "PASS"
    assert run.time_in("SAFE") == 0.0
    assert run.counts["cycles"] == 1200  # 12 s at Ts = 0.01 s, every one in lockstep


def test_a_higher_gain_lowers_the_rms_after_the_fault(hil):
    k15 = hil.run("paper_sec5_2", duration=20.0)
    k20 = hil.run("paper_sec5_2", duration=20.0, overrides={"controller.anneftcs.k": 20.0})
    assert k20.rms("y", 10, 20) < k15.rms("y", 10, 20)


@pytest.mark.hil_scenarios("scenarios")  # every *.toml of examples/scenarios, one test each
def test_scenario_files_pass(hil, scenario):
    run = hil.run(scenario)
    assert run.passed, run.criteria
    assert run.never("SAFE")
