"""Bad scenario values end in a run or one line, never a traceback or a hang (issue 16).

A property-based test mutates one key of each built-in scenario at a time (a leaf value,
an element of a list, or a whole table: wrong type, NaN, +-inf, huge, negative, zero,
empty, deleted, an unknown key added) and runs ``hil sim`` of the mutated file, in process
under a time bound: either it runs (exit 0, 1 or 3) or it is refused with exactly one line
``hil: error: FILE: ...`` and exit 2. The sizes that used to hang or exhaust memory (RBF
centres, duration / ts, substeps, a sweep's number of runs) have limits with their own
tests; the three defects the issue found are pinned in subprocesses with a timeout.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import signal
import subprocess
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from firmware_model.rbf import MAX_CENTRES
from hil.campaign.grid import MAX_RUNS, parse_set, plan
from hil.cli import main
from hil.errors import UserError
from hil.scenario.config import MAX_PLANT_STEPS, MAX_SAMPLES, MAX_SUBSTEPS, builtin_scenarios, load_scenario

SCENARIOS = builtin_scenarios()
SEC52 = SCENARIOS["paper_sec5_2"]
#: s one mutated scenario may take (the built-ins run in well under a second).
TIME_BOUND = 60.0
RUN_CODES = (0, 1, 3)  # passed, a criterion failed, every criterion skipped
UNKNOWN = "no_such_key"
NAN = math.nan

# --- a TOML writer for parsed documents (every table inline: valid TOML, the same document) ---

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string (ASCII, \uXXXX escapes) is a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict[str, Any]) -> str:
    return "".join(f"{_key(k)} = {_value(v)}\n" for k, v in doc.items())


# --- where to mutate, and how ---

Path_ = tuple[str | int, ...]


def paths(node: Any, prefix: Path_ = ()) -> Iterator[Path_]:
    """Every table, leaf value and list element below ``node`` (not the document itself)."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        yield (*prefix, k)
        yield from paths(v, (*prefix, k))


def get(doc: Any, path: Path_) -> Any:
    for p in path:
        doc = doc[p]
    return doc


def negative(v: Any) -> Any:
    if isinstance(v, bool) or not isinstance(v, int | float | list):
        return -1
    if isinstance(v, list):
        return [negative(x) for x in v]
    return -abs(v) if v else -1


def zero(v: Any) -> Any:
    if isinstance(v, list):
        return [zero(x) for x in v]
    return 0.0 if isinstance(v, float) else 0


def wrong_type(v: Any) -> Any:
    if isinstance(v, str):
        return 1.5
    if isinstance(v, dict):
        return 1
    return "text"


#: name -> the new value from the old (None: handled by name: deleted, unknown key added).
MUTATIONS: dict[str, Any] = {
    "wrong type": wrong_type,
    "bool": lambda v: True,
    "list of nan": lambda v: [NAN, NAN],
    "nan": lambda v: NAN,
    "inf": lambda v: math.inf,
    "-inf": lambda v: -math.inf,
    "huge float": lambda v: 1e11,
    "huge int": lambda v: 99999999999,
    "negative": negative,
    "zero": zero,
    "empty string": lambda v: "",
    "empty list": lambda v: [],
    "empty table": lambda v: {},
    "deleted": None,
    "unknown key": None,
}


def mutate(doc: dict[str, Any], path: Path_, how: str) -> dict[str, Any]:
    out = json.loads(json.dumps(doc))  # a deep copy (the built-ins hold no NaN)
    parent, last = get(out, path[:-1]), path[-1]
    if how == "deleted":
        del parent[last]
    elif how == "unknown key":
        # Into the table itself, else into the nearest table above the value.
        for cut in range(len(path), -1, -1):
            table = get(out, path[:cut])
            if isinstance(table, dict):
                table[UNKNOWN] = 1
                break
    else:
        parent[last] = MUTATIONS[how](parent[last])
    return out


DOCS = {name: tomllib.loads(p.read_text()) for name, p in SCENARIOS.items()}
PATHS = {name: list(paths(doc)) for name, doc in DOCS.items()}


#: The one line of a plant that left the float range while running (x0 = [1, 1e11]): a run's
#: outcome rather than a refused value, and the one error that does not name the file yet
#: (``hil.sim.simulate`` prefixes the file to a ``PlantModelError``, not to a ``PlantDiverged``).
DIVERGED = re.compile(r"^hil: error: plant state diverged at t = ")


class Hung(BaseException):  # not an Exception: nothing in the CLI may swallow it
    pass


@contextlib.contextmanager
def time_bound(seconds: float) -> Iterator[None]:
    """Raise ``Hung`` in this (the main) thread when the block takes longer than ``seconds``.

    pytest-timeout (``timeout`` in pyproject.toml) uses the same alarm: its handler and the
    rest of its time are put back afterwards.
    """

    def hung(signum, frame):
        raise Hung(f"no answer in {seconds} s")

    started = time.monotonic()
    left, interval = signal.getitimer(signal.ITIMER_REAL)  # pytest-timeout's, if set
    old_handler = signal.signal(signal.SIGALRM, hung)
    signal.setitimer(signal.ITIMER_REAL, min(seconds, left) if left else seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old_handler)
        if left:  # its alarm again, less the time spent here (at once if that is due)
            signal.setitimer(signal.ITIMER_REAL, max(left - (time.monotonic() - started), 1e-3), interval)


def sim_in_process(path: Path) -> tuple[int, str]:
    """``hil sim PATH`` here: its exit code and stderr; ``Hung`` after ``TIME_BOUND`` s (a hang is
    a failure, not a wall-clock assert: no case comes near it)."""
    err = io.StringIO()
    with time_bound(TIME_BOUND), contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(["sim", str(path)])
    return code, err.getvalue()


def assert_run_or_one_line(path: Path, code: int, err: str, what: str) -> str:
    """The outcome's name ("ran" or "refused"), after asserting it is one of the two."""
    assert "Traceback" not in err, f"{what}: {err}"
    if code in RUN_CODES:
        return "ran"
    assert code == 2, f"{what}: exit {code}, stderr {err!r}"
    lines = err.splitlines()
    assert len(lines) == 1, f"{what}: {len(lines)} lines on stderr: {err!r}"
    if DIVERGED.match(lines[0]):
        return "diverged"
    assert lines[0].startswith(f"hil: error: {path}: "), f"{what}: {lines[0]!r}"
    return "refused"


def test_the_toml_writer_gives_back_each_builtin_scenario():
    for name, doc in DOCS.items():
        assert tomllib.loads(dumps(doc)) == doc, name
    assert tomllib.loads(dumps({"a": {"v": [NAN, -math.inf, 1e11, 99999999999]}}))["a"]["v"][1:] == [
        -math.inf,
        1e11,
        99999999999,
    ]


OUTCOMES: Counter[str] = Counter()


#: Kinds of value no key takes: each must be refused (exit 2, one line), never run.
MUST_REFUSE = frozenset(
    {"wrong type", "list of nan", "nan", "inf", "-inf", "empty string", "empty list", "empty table", "unknown key"}
)
#: Where one of those is a valid value after all: no pass criteria is a scenario (hil says so).
VALID_AFTER_ALL = {(("criteria",), "empty list")}
#: Every case is run with the scenario cut to 1 s (its mutation applied after, so a mutated
#: run.duration is the mutation's): a valid case costs a 1 s simulation, not 30.
DURATION = 1.0


@pytest.mark.parametrize("name", sorted(DOCS))
def test_every_mutation_of_every_key_runs_or_is_refused_in_one_line_and_a_bad_value_is_refused(name, tmp_path):
    """Every (key, kind of bad value) of the scenario, in a fixed order: 50 to 87 keys x 15 kinds."""
    base = json.loads(json.dumps(DOCS[name]))
    base["run"]["duration"] = DURATION
    not_refused = []
    for path in PATHS[name]:
        for how in MUTATIONS:
            what = f"{name}: {'.'.join(map(str, path))} {how}"
            file = tmp_path / f"{name}.toml"
            file.write_text(dumps(mutate(base, path, how)))
            code, err = sim_in_process(file)
            outcome = assert_run_or_one_line(file, code, err, what)
            if how in MUST_REFUSE and outcome != "refused" and (path, how) not in VALID_AFTER_ALL:
                not_refused.append(f"{what}: {outcome} (exit {code})")
            OUTCOMES[outcome] += 1
            OUTCOMES[f"{outcome} (exit {code})"] += 1
            OUTCOMES[f"case {how}"] += 1
    assert not not_refused, not_refused


def test_zz_the_mutations_both_ran_and_were_refused_and_covered_every_key_and_kind():
    """Not vacuous: the cases above (run first, in file order) saw both outcomes, each kind of
    bad value on every key of every built-in scenario."""
    if not OUTCOMES:
        pytest.skip("the mutation cases did not run in this session (-k)")
    print(f"\nmutation outcomes: {dict(sorted(OUTCOMES.items()))}")
    assert OUTCOMES["ran"] > 0 and OUTCOMES["refused"] > 0, OUTCOMES
    keys = sum(len(p) for p in PATHS.values())
    assert keys == 210 and all(OUTCOMES[f"case {how}"] == keys for how in MUTATIONS), OUTCOMES


# --- the issue's three defects, in a subprocess: each hung or printed a traceback ---


def _edited(tmp_path: Path, old: str, new: str) -> Path:
    text = SEC52.read_text()
    assert old in text, old
    path = tmp_path / "mutated.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    "old,new,needles",
    [
        (
            "centres = 10",
            "centres = 99999999999",
            ("[controller.anneftcs]", "centres", "99999999999", "1000"),
        ),
        ("duration = 30.0", "duration = 99999999999", ("[run] duration", "99999999999", f"{MAX_SAMPLES}")),
        ('profile = "paper_eq22"', "profile = [nan, nan]", ("[fault]", "profile", "[nan, nan]")),
    ],
    ids=["centres-huge-hung", "duration-huge-hung", "profile-list-of-nan-traceback"],
)
def test_the_issues_three_defects_are_one_line_errors(tmp_path, old, new, needles):
    path = _edited(tmp_path, old, new)
    proc = subprocess.run(
        [sys.executable, "-m", "hil", "sim", str(path)], capture_output=True, text=True, timeout=TIME_BOUND
    )
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line and "Traceback" not in line, proc.stderr
    assert line.startswith(f"hil: error: {path}: ")
    for needle in needles:
        assert needle in line, (needle, line)


def test_a_fault_piece_kind_that_is_a_list_is_a_one_line_error(tmp_path, capsys):
    path = _edited(
        tmp_path, 'profile = "paper_eq22"', "[[fault.pieces]]\nkind = [nan]\nstart = 1.0\nvalue = 1.0"
    )
    assert main(["sim", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pieces[0].kind" in err and "[nan]" in err, err


# --- each limit: refused just above it, naming file, key, value and limit; accepted at it ---


def _refused(path: Path, *needles: str) -> None:
    with pytest.raises(UserError) as exc:
        load_scenario(path)
    message = str(exc.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    for needle in needles:
        assert needle in message, (needle, message)


def test_rbf_centres_limit(tmp_path):
    _refused(_edited(tmp_path, "centres = 10", f"centres = {MAX_CENTRES + 1}"), "centres", str(MAX_CENTRES + 1),
             f"from 1 to {MAX_CENTRES}")  # fmt: skip
    load_scenario(_edited(tmp_path, "centres = 10", f"centres = {MAX_CENTRES}"))


def test_samples_limit_is_duration_over_ts(tmp_path):
    at_limit = MAX_SAMPLES * 0.01
    _refused(_edited(tmp_path, "duration = 30.0", f"duration = {at_limit + 0.01!r}"), "[run] duration",
             f"{at_limit + 0.01!r} s", "ts = 0.01", f"limit is {MAX_SAMPLES} samples")  # fmt: skip
    assert (
        load_scenario(_edited(tmp_path, "duration = 30.0", f"duration = {at_limit!r}")).n_samples
        == MAX_SAMPLES
    )
    _refused(_edited(tmp_path, "duration = 30.0", "duration = 1e307"), "[run] duration", "overflows")


def test_substeps_limits(tmp_path):
    _refused(_edited(tmp_path, "substeps = 10 ", f"substeps = {MAX_SUBSTEPS + 1} "), "substeps",
             str(MAX_SUBSTEPS + 1), f"from 1 to {MAX_SUBSTEPS}")  # fmt: skip
    load_scenario(_edited(tmp_path, "substeps = 10 ", f"substeps = {MAX_SUBSTEPS} "))
    # samples x substeps: each allowed alone, too many plant steps together
    samples = MAX_PLANT_STEPS // MAX_SUBSTEPS + 1
    text = SEC52.read_text().replace("substeps = 10 ", f"substeps = {MAX_SUBSTEPS} ", 1)
    path = tmp_path / "both.toml"
    path.write_text(text.replace("duration = 30.0", f"duration = {samples * 0.01!r}", 1))
    _refused(path, "[run] substeps", f"{MAX_SUBSTEPS} x {samples} samples", f"{MAX_PLANT_STEPS:.0e}")


def test_sweep_runs_limit():
    k = parse_set("controller.anneftcs.k=uniform(5, 20)")
    with pytest.raises(
        UserError, match=rf"--monte-carlo 99999999999 is 99999999999 runs; the limit is {MAX_RUNS}"
    ):
        plan([k], monte_carlo=99999999999)
    assert len(plan([k], monte_carlo=3)) == 3
    side = math.isqrt(MAX_RUNS) + 1  # two keys each allowed alone, too many runs together
    grid = [parse_set(f"controller.anneftcs.{key}=range(0, {side})") for key in ("k", "c1")]
    with pytest.raises(
        UserError, match=rf"k \({side} values\) x .*c1 \({side} values\) is {side * side} runs"
    ):
        plan(grid)
    with pytest.raises(UserError, match=rf"linspace\(a, b, 99999999999\).*limit is {MAX_RUNS}"):
        parse_set("run.ts=linspace(0.001, 0.01, 99999999999)")
    with pytest.raises(
        UserError, match=rf"range\(0, 99999999999, 1\) gives 1e\+11 values.*limit is {MAX_RUNS}"
    ):
        parse_set("run.ts=range(0, 99999999999, 1)")
    with pytest.raises(UserError, match="too many values"):
        parse_set("run.ts=range(0, 1e308, 1e-308)")


def test_sweep_too_large_is_one_line_exit_2(tmp_path, capsys):
    code = main(["sweep", str(SEC52), "--set", "controller.anneftcs.k=uniform(5, 20)", "--monte-carlo",
                 str(MAX_RUNS + 1), "-o", str(tmp_path / "out")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"limit is {MAX_RUNS}" in err, err
    assert not (tmp_path / "out").exists()
