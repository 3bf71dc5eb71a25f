"""``--set KEY=VALUES``: what a study varies, and the list of runs it plans.

A key is a dotted path into the scenario's TOML document (``controller.anneftcs.k``,
``run.ts``, ``criteria.0.max``: a number indexes an array of tables). A value is put
into the parsed document and the whole document is validated again by
``hil.scenario.config.scenario_from_dict``, so every key the scenario format knows (today's and
the ones added later) can be swept, and a wrong key or value is refused with the same
message ``hil sim`` would give, before any run starts.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from hil.errors import UserError

if TYPE_CHECKING:  # numpy is imported where values are drawn: `hil --help` stays quick
    import numpy as np

#: Distributions ``--monte-carlo`` samples, name -> number of arguments (see ``Distribution.draw``).
DISTRIBUTIONS = {"uniform": 2, "loguniform": 2, "normal": 2, "randint": 2, "choice": 1}
#: Grid forms besides a list: ``range(start, stop, step)`` (stop excluded), ``linspace(a, b, n)``.
GRID_FORMS = ("range", "linspace")

#: Most runs a study may plan: grid points x ``--monte-carlo`` N (and most values one key's
#: ``range``/``linspace`` may give). Every planned run is built and validated before the
#: first starts (~0.7 ms each: 100000 are over a minute) and held in memory, and a run of the
#: paper's 30 s scenario takes ~0.5 CPU-s, so 100000 runs are ~14 CPU-hours; a larger study
#: is better several studies (each resumable in its -o directory). Without a bound a typo
#: (``--monte-carlo 99999999999``) plans until memory runs out.
MAX_RUNS = 100_000

_CALL = re.compile(r"^\s*([a-z_]+)\s*\((.*)\)\s*$", re.DOTALL)


@dataclass(frozen=True)
class Distribution:
    """A key's distribution for ``--monte-carlo``, e.g. ``uniform(5, 20)``."""

    name: str
    args: tuple[Any, ...]
    text: str

    def draw(self, rng: np.random.Generator) -> Any:
        """One value as a plain Python number (JSON and TOML hold it exactly)."""
        a = self.args
        if self.name == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.name == "loguniform":
            return float(math.exp(rng.uniform(math.log(a[0]), math.log(a[1]))))
        if self.name == "normal":
            return float(rng.normal(a[0], a[1]))
        if self.name == "randint":  # both ends included, as in the written form
            return int(rng.integers(a[0], a[1], endpoint=True))
        choices = a[0]
        return choices[int(rng.integers(len(choices)))]


@dataclass(frozen=True)
class Param:
    """One ``--set``: a key and either the grid values or a distribution."""

    key: str
    values: tuple[Any, ...] = ()
    distribution: Distribution | None = None


@dataclass(frozen=True)
class PlannedRun:
    """One run of the study: its overrides (key -> value, in ``--set`` order) and seed."""

    overrides: Mapping[str, Any]
    seed: int | None

    @property
    def run_id(self) -> str:
        return run_id(self.overrides, self.seed)


def run_id(overrides: Mapping[str, Any], seed: int | None) -> str:
    """A short stable name of a run: the same parameters and seed always give the same id.

    Numbers are keyed as floats, so ``k=5`` and ``k=5.0`` are one run (they simulate alike);
    resuming a study compares these ids.
    """

    def canon(v: Any) -> Any:
        if isinstance(v, bool) or not isinstance(v, int | float):
            return [canon(x) for x in v] if isinstance(v, list | tuple) else v
        return float(v)

    key = json.dumps([sorted((k, canon(v)) for k, v in overrides.items()), seed], sort_keys=True)
    return hashlib.sha1(key.encode()).hexdigest()[:12]


def _toml_value(text: str) -> Any:
    """``text`` as a TOML value; a bare word that is no TOML value is a string (``ismc``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if re.fullmatch(r"[A-Za-z_][\w.:-]*", text.strip()):
            return text.strip()
        raise ValueError(f"cannot read {text!r}: expected a TOML value or list such as [1, 2.5, 3]") from None


def _numbers(key: str, form: str, args: Sequence[Any], count: int) -> list[float]:
    if len(args) != count or not all(isinstance(a, int | float) and not isinstance(a, bool) for a in args):
        raise UserError(f"--set {key}: {form}(...) takes {count} numbers, got {list(args)}")
    return list(args)


def parse_set(spec: str) -> Param:
    """``KEY=VALUES`` -> ``Param``; one ``UserError`` line naming the key when unreadable.

    VALUES: a TOML list ``[5, 10, 14]``; a single value (a list of one); ``range(a, b, step)``
    (b excluded) or ``linspace(a, b, n)`` (b included); or, for ``--monte-carlo``, a
    distribution: ``uniform(a, b)``, ``loguniform(a, b)``, ``normal(mean, sd)``,
    ``randint(a, b)`` (both included), ``choice([v1, v2, ...])``. A list value (``run.x0``)
    is given inside the list of values: ``[[1, -1], [0.5, 0]]``.
    """
    key, sep, text = spec.partition("=")
    key = key.strip()
    if not sep or not key or not text.strip():
        raise UserError(f"--set {spec}: expected KEY=VALUES, e.g. controller.anneftcs.k=[5,10,14]")
    if not re.fullmatch(r"[A-Za-z0-9_-]+(\.[A-Za-z0-9_-]+)*", key):
        raise UserError(f"--set {key}: expected a dotted scenario key such as controller.anneftcs.k")
    call = _CALL.match(text)
    if call:
        name, inner = call.groups()
        try:
            args = tomllib.loads(f"v = [{inner}]")["v"]
        except tomllib.TOMLDecodeError:
            raise UserError(f"--set {key}: cannot read the arguments of {name}({inner})") from None
        if name == "range":
            if len(args) == 2:
                args = [*args, 1]
            a, b, step = _numbers(key, name, args, 3)
            if step == 0 or not math.isfinite((b - a) / step):
                raise UserError(f"--set {key}: range({a}, {b}, {step}) has a step of 0 or too many values")
            if (b - a) / step > MAX_RUNS:
                raise UserError(
                    f"--set {key}: range({a}, {b}, {step}) gives {(b - a) / step:.3g} values; "
                    f"the limit is {MAX_RUNS} runs of a study (MAX_RUNS)"
                )
            n = max(0, math.ceil((b - a) / step))
            values = [a + i * step for i in range(n)]  # no accumulated rounding
        elif name == "linspace":
            a, b, n = _numbers(key, name, args, 3)
            if not isinstance(n, int) or n < 1:
                raise UserError(f"--set {key}: linspace(a, b, n) needs a whole number n >= 1, got {n}")
            if n > MAX_RUNS:
                raise UserError(
                    f"--set {key}: linspace(a, b, {n}) gives {n} values; "
                    f"the limit is {MAX_RUNS} runs of a study (MAX_RUNS)"
                )
            import numpy as np

            values = [float(v) for v in np.linspace(a, b, n)]
        elif name in DISTRIBUTIONS:
            return Param(key, distribution=_distribution(key, name, args, text.strip()))
        else:
            forms = ", ".join((*GRID_FORMS, *DISTRIBUTIONS))
            raise UserError(f"--set {key}: unknown form {name}(...); expected a list or one of {forms}")
        if not values:
            raise UserError(f"--set {key}: {text.strip()} gives no values")
        return Param(key, tuple(values))
    try:
        value = _toml_value(text)
    except ValueError as exc:
        raise UserError(f"--set {key}: {exc}") from None
    values = value if isinstance(value, list) else [value]
    if not values:
        raise UserError(f"--set {key}: an empty list of values")
    return Param(key, tuple(values))


def _distribution(key: str, name: str, args: list[Any], text: str) -> Distribution:
    if name == "choice":
        if len(args) != 1 or not isinstance(args[0], list) or not args[0]:
            raise UserError(f"--set {key}: choice([v1, v2, ...]) takes one non-empty list")
        return Distribution(name, (tuple(args[0]),), text)
    a, b = _numbers(key, name, args, 2)
    if name == "normal" and b < 0:
        raise UserError(f"--set {key}: normal(mean, sd) needs sd >= 0, got {b}")
    if name in ("uniform", "randint") and b < a:
        raise UserError(f"--set {key}: {name}(a, b) needs a <= b, got {text}")
    if name == "loguniform" and not 0 < a <= b:
        raise UserError(f"--set {key}: loguniform(a, b) needs 0 < a <= b, got {text}")
    if name == "randint" and not (isinstance(a, int) and isinstance(b, int)):
        raise UserError(f"--set {key}: randint(a, b) takes whole numbers, got {text}")
    return Distribution(name, (a, b), text)


def run_seeds(seed: int, n: int) -> list[int]:
    """``n`` independent seeds from ``seed`` (``SeedSequence.spawn``), each < 2**63.

    A run records its own seed: ``numpy.random.default_rng(that seed)`` redraws its
    sampled values, so one row is reproducible without the rest of the study.
    """
    import numpy as np

    out = []
    for child in np.random.SeedSequence(seed).spawn(n):
        hi, lo = (int(w) for w in child.generate_state(2, np.uint32))
        out.append(((hi << 32) | lo) & (2**63 - 1))
    return out


def sample(params: Sequence[Param], seed: int) -> dict[str, Any]:
    """The distribution keys' values of the run with ``seed``, drawn in ``--set`` order."""
    import numpy as np

    rng = np.random.default_rng(seed)
    return {p.key: p.distribution.draw(rng) for p in params if p.distribution is not None}


def check_size(grid: Sequence[Param], monte_carlo: int | None) -> None:
    """Refuse a study of more than ``MAX_RUNS`` runs, naming what multiplies to its size."""
    runs = math.prod(len(p.values) for p in grid) * (monte_carlo or 1)
    if runs <= MAX_RUNS:
        return
    factors = [f"--set {p.key} ({len(p.values)} values)" for p in grid]
    if monte_carlo:
        factors.append(f"--monte-carlo {monte_carlo}")
    raise UserError(
        f"{' x '.join(factors)} is {runs} runs; the limit is {MAX_RUNS} runs of a study "
        f"(MAX_RUNS: every run is planned and validated before the first starts)"
    )


def plan(params: Sequence[Param], monte_carlo: int | None = None, seed: int = 0) -> list[PlannedRun]:
    """The runs of a study: the cartesian grid of the list keys (first ``--set`` slowest),
    times ``monte_carlo`` seeded samples of the distribution keys (the same seeds at every
    grid point: common random numbers, so grid points compare without sampling noise)."""
    keys = [p.key for p in params]
    dup = next((k for k in keys if keys.count(k) > 1), None)
    if dup:
        raise UserError(f"--set {dup}: given twice")
    sampled = [p for p in params if p.distribution is not None]
    if sampled and not monte_carlo:
        raise UserError(
            f"--set {sampled[0].key}: a distribution ({sampled[0].distribution.text}) needs --monte-carlo N"
        )
    if monte_carlo and not sampled:
        raise UserError("--monte-carlo: no --set KEY=distribution to sample, e.g. k=uniform(5,20)")
    grid = [p for p in params if p.distribution is None]
    check_size(grid, monte_carlo)
    seeds: list[int | None] = list(run_seeds(seed, monte_carlo)) if monte_carlo else [None]
    runs = []
    for point in itertools.product(*(p.values for p in grid)):
        fixed = dict(zip((p.key for p in grid), point))
        for s in seeds:
            drawn = sample(params, s) if s is not None else {}
            runs.append(PlannedRun({k: fixed[k] if k in fixed else drawn[k] for k in keys}, s))
    return runs


def apply_overrides(doc: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A deep copy of the parsed scenario with each dotted key set (``hil.scenario.overrides.set_dotted``)."""
    # Here, not at the top: the command line reads this module's forms for ``hil sweep --help``,
    # and every command's start-up would otherwise load the scenario format (and numpy).
    from hil.scenario.overrides import set_dotted

    out = copy.deepcopy(dict(doc))
    for key, value in overrides.items():
        set_dotted(out, key, value)
    return out
