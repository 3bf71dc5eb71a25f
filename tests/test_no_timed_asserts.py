"""The test of the tests (issue 26): no assert in tests/ bounds a wall-clock amount from above.

tests/timed_asserts.py reads every test source with ``ast``; an assert whose comparison a
pause of the machine could fail (a measured duration under a limit, a deadline not yet passed,
a reading within some time of another) is named ``FILE:LINE``. A real-time test bounds what a
run lost in units of the witness's pauses (tests/witness.py) instead, and a cost is a
benchmark's (benchmarks/, not read here). The checker is shown to find planted examples of
each kind and to leave orderings, counts and lower bounds alone.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.timed_asserts import scan, timed_asserts


def test_no_test_source_bounds_a_wall_clock_amount_from_above():
    sources = [p for p in (ROOT / "tests").rglob("*.py") if "node_modules" not in p.parts]
    assert len(sources) >= 90  # the suite itself, not an empty glob
    found = scan(sources, ROOT)
    assert found == [], "timed asserts (tests/timed_asserts.py says what may be asserted instead):\n" + "\n".join(found)


PLANTED = {
    "a duration measured in place": """
        import time
        t = time.monotonic()
        work()
        assert time.monotonic() - t < 0.5
    """,
    "a duration in a name, from perf_counter imported as another name": """
        from time import perf_counter as clock
        def test_it():
            start = clock()
            work()
            took = clock() - start
            assert took <= 2.0
    """,
    "a cost per call": """
        import time
        def test_it():
            t = time.perf_counter()
            for _ in range(1000):
                work()
            per_call = (time.perf_counter() - t) / 1000
            assert per_call < 50e-6, per_call
    """,
    "a name that says it is a duration, from another module": """
        from elsewhere import run_timed
        def test_it():
            code, err, took = run_timed()
            assert code == 0 and took < LIMIT
    """,
    "a duration a helper of the module returns, in a tuple": """
        import time
        def run():
            t0 = time.time()
            code = work()
            return code, time.time() - t0
        def test_it():
            code, dt = run()
            assert dt < 1.0
    """,
    "a deadline not yet passed": """
        import time
        def test_it():
            end = time.monotonic() + 300
            while not done():
                assert time.monotonic() < end, "never done"
    """,
    "a reading within a second of another": """
        import time
        def test_it():
            killed_at = time.monotonic()
            last = read()
            assert last >= killed_at - 1.0
    """,
    "an upper bound on a duration in a chain": """
        import time
        def test_it():
            seen = {}
            def loop():
                seen["busy"] = time.monotonic()
                seen["idle"] = time.monotonic()
            loop()
            assert 0.0 <= seen["idle"] - seen["busy"] <= 0.03
    """,
    "two times of any origin": """
        def test_it():
            t_down, t_up = parse()
            assert t_up - t_down < held + 1.0
    """,
    "two times of any origin, even from below": """
        def test_it():
            t_down, t_up = parse()
            assert 0.4 < t_up - t_down
    """,
    "a reading's name, in a record of another function's": """
        def test_it(tmp_path):
            run = fault_run(tmp_path)
            assert run.ended - run.down_at < BUS_DOWN_TIMEOUT + 30
    """,
    "an attribute holding a reading": """
        import time
        class TestIt:
            def test_it(self):
                self.t0 = time.monotonic()
                work()
                assert abs(time.monotonic() - self.t0) < 0.1
    """,
    "a duration equal to a value": """
        import time
        import pytest
        def test_it():
            t = time.monotonic()
            work()
            assert time.monotonic() - t == pytest.approx(0.01, abs=1e-3)
    """,
}


@pytest.mark.parametrize("what", PLANTED)
def test_a_planted_timed_assert_is_named_with_its_file_and_line(what):
    source = textwrap.dedent(PLANTED[what])
    found = timed_asserts(source, "tests/test_planted.py")
    line = next(i for i, text in enumerate(source.splitlines(), 1) if text.strip().startswith("assert"))
    assert len(found) == 1 and found[0].startswith(f"tests/test_planted.py:{line}: "), found


ALLOWED = {
    "readings in order": """
        import time
        a = time.monotonic()
        b = time.monotonic()
        assert a <= b
    """,
    "a reading against a run's own time": """
        import time
        def test_it():
            t = time.monotonic()
            rec = run()
            assert t <= rec["mono_time"] and rec["wall_time"] == pytest.approx(stamp)
    """,
    "never early: a wake-up at or after its deadline": """
        import time
        def test_it(clock):
            deadline = time.monotonic() + 0.002
            assert clock.sleep_until(deadline) >= deadline
    """,
    "never early: a lower bound on a measured duration": """
        import time
        def test_it():
            t = time.monotonic()
            w.run()
            assert done and time.monotonic() - t >= 0.02
    """,
    "never early: after the other by at least its sleep": """
        import time
        def test_it():
            seen = {}
            seen["busy"] = time.monotonic()
            seen["idle"] = time.monotonic()
            assert returned >= seen["idle"] >= seen["busy"] + 0.03
    """,
    "counts and figures in the witness's units": """
        def test_it(pauses, st):
            DURATION = 10.0
            assert st.safe_cycles <= 6 * pauses.long and len(health) >= DURATION / 0.25 - 2
    """,
    "a delay handed to the witness, which bounds it in its units": """
        import time
        def test_it(w):
            killed_at = time.monotonic()
            assert w.pauses.delay_excess("lost", killed_at - last["wake"], 1.0) == {}
    """,
    "a time field of a record, not a duration": """
        def test_it(records):
            assert all(isinstance(r["wall_time"], float) for r in records)
    """,
}


@pytest.mark.parametrize("what", ALLOWED)
def test_orderings_counts_and_lower_bounds_are_not_named(what):
    assert timed_asserts(textwrap.dedent(ALLOWED[what])) == []


def test_a_planted_file_among_the_tests_is_named_and_the_witness_is_exempt(tmp_path: Path):
    tests = tmp_path / "tests"
    tests.mkdir()
    (tests / "test_fine.py").write_text(textwrap.dedent(ALLOWED["readings in order"]))
    (tests / "test_timed.py").write_text(textwrap.dedent(PLANTED["a duration measured in place"]))
    (tests / "witness.py").write_text(textwrap.dedent(PLANTED["a duration measured in place"]))
    assert scan(tests.glob("*.py"), tmp_path) == ["tests/test_timed.py:5: time.monotonic() - t < 0.5"]
