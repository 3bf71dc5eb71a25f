"""Asserts on the wall clock in test sources, found with ``ast`` (tests/test_no_timed_asserts.py).

A test may order clock readings (``a <= b``: what happened first), count what happened, bound
what a run lost in units of the witness's pauses (tests/witness.py), and bound a wall-clock
amount it measured from below (``wake >= deadline``, ``ended >= 7.0``: never early), which no
pause of the machine can fail. It may not bound one from above or fix it: a duration it measured
(``time.monotonic() - t < 0.5``, ``took < LIMIT``), a deadline not yet passed
(``time.monotonic() < start + 5``), a reading within some time of another (``wake >= killed -
1.0``). A pause fails such an assert, and its number excuses the run's own slowness.

Kinds of value, within a function (its nested functions included, whose writes to
``seen["x"]`` or ``self.t0`` the enclosing one reads) and across the functions of a module
(what one returns, a caller gets):

* a *reading*: a call of ``time.monotonic``, ``time.time``, ``time.perf_counter`` (and their
  ``_ns``), however imported, or a name, attribute or item assigned one;
* *later* and *earlier*: a reading plus or minus something (``start + 5``, ``killed - 1.0``);
* a *duration*: a difference of times, other arithmetic on one, a function of numbers given
  one (``abs(t1 - t0)``, ``np.mean``; any other call returns what it returns), a name made of
  a word such as ``took``, ``elapsed`` or ``wall`` (its value may come from another module, as
  may a reading's named ``down_at``);
* a *span*: ``t_up - t_down``, two times of any origin (a log's, another process's): a pause
  may delay either, so no bound of it holds, from below or above.

Each comparison ``small <= large`` (``<``, ``>``, ``>=`` turned so) is a bound of ``large -
small`` from below, allowed unless that difference can shrink when the machine pauses between
the readings: a duration on the small side, a later on the large side over a reading or a
value, an earlier on the small side, or times mixed with durations. A lower bound holds where
the earlier reading is the test's own, taken before what it times began. ``==`` and ``!=`` on
any amount are reported too, and a span in any comparison.
"""

from __future__ import annotations

import ast
import itertools
from collections.abc import Iterable, Iterator
from pathlib import Path

CLOCKS = frozenset({"monotonic", "monotonic_ns", "time", "time_ns", "perf_counter", "perf_counter_ns"})
AMOUNT_WORDS = frozenset({"took", "elapsed", "wall", "waited"})
#: The one file that measures the machine's pauses itself: its figures are what the tests' bounds
#: are stated in (it asserts nothing on them).
EXEMPT = frozenset({"witness.py"})

READING, LATER, EARLIER, DURATION, SPAN = "reading", "later", "earlier", "duration", "span"
TIMES = (READING, LATER, EARLIER)
Kind = str | None


def _named_kind(name: str) -> Kind:
    """What a name of unknown origin says it holds: ``took``, ``elapsed``: a duration; ``down_at``,
    ``killed_at``: a reading (a constant in capitals, such as ``LATE_AT``, is neither)."""
    if not name or name.isupper():
        return None
    words = name.lower().strip("_").split("_")
    if words[-1] == "at" and len(words) > 1:
        return READING
    if AMOUNT_WORDS & set(words) and words[-1] not in ("time", "stamp"):
        return DURATION
    return None


def _time_name(node: ast.expr) -> bool:
    """``t``, ``t0``, ``t_up``: a name read as a time whatever assigned it."""
    if not isinstance(node, ast.Name):
        return False
    name = node.id
    return name == "t" or (name[0] == "t" and (name[1:].isdigit() or name[1:2] == "_"))


class _Module:
    """The clock names a module imports and what each of its functions returns."""

    def __init__(self, tree: ast.Module):
        self.time_modules = {"time"}
        self.clock_names: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name == "time":
                        self.time_modules.add(alias.asname or "time")
            elif isinstance(node, ast.ImportFrom) and node.module == "time":
                self.clock_names |= {a.asname or a.name for a in node.names if a.name in CLOCKS}
        self.returns: dict[str, Kind | tuple[Kind, ...]] = {}

    def is_clock(self, call: ast.Call) -> bool:
        f = call.func
        if isinstance(f, ast.Name):
            return f.id in self.clock_names
        return (
            isinstance(f, ast.Attribute)
            and f.attr in CLOCKS
            and isinstance(f.value, ast.Name)
            and f.value.id in self.time_modules
        )


class _Scope:
    """The kinds of the names, attributes and items a function (or the module) assigns."""

    def __init__(self, module: _Module, outer: dict[str, str] | None = None):
        self.module = module
        self.env: dict[str, str] = dict(outer or {})

    def _key(self, node: ast.expr) -> str:
        return ast.unparse(node)

    def kind(self, node: ast.expr | None) -> Kind:
        if node is None:
            return None
        if isinstance(node, ast.Call):
            return self._called(node)
        if isinstance(node, ast.Name | ast.Attribute | ast.Subscript):
            found = self.env.get(self._key(node))
            if found is None and isinstance(node, ast.Subscript):
                found = self.env.get(self._key(node.value) + "[]")  # seen[k] of a seen["x"] = reading
            named = node.id if isinstance(node, ast.Name) else node.attr if isinstance(node, ast.Attribute) else ""
            return found if found is not None else _named_kind(named)
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.Sub) and _time_name(node.left) and _time_name(node.right):
                return SPAN
            return _arithmetic(node.op, self.kind(node.left), self.kind(node.right))
        if isinstance(node, ast.UnaryOp):
            k = self.kind(node.operand)
            return SPAN if k == SPAN else (DURATION if k else None)
        if isinstance(node, ast.IfExp):
            kinds = {self.kind(node.body), self.kind(node.orelse)} - {None}
            return kinds.pop() if len(kinds) == 1 else (DURATION if kinds else None)
        if isinstance(node, ast.NamedExpr):
            return self.kind(node.value)
        return None

    def _called(self, node: ast.Call) -> Kind:
        if self.module.is_clock(node):
            return READING
        ret = self._returned(node)
        if ret is not None and not isinstance(ret, tuple):
            return ret
        parts = [*node.args, *(k.value for k in node.keywords)]
        kinds = {self.kind(a) for a in parts} - {None}
        if not _numeric(node.func):
            return None  # a call given times (clock.sleep_until(deadline)) returns what it returns
        if SPAN in kinds or DURATION in kinds:
            return SPAN if SPAN in kinds else DURATION  # abs(t1 - t0), round(took, 3), np.mean(took)
        return READING if kinds == {READING} else (DURATION if kinds else None)  # max(t0, t1); abs(t - x)

    def _returned(self, call: ast.Call) -> Kind | tuple[Kind, ...]:
        f = call.func
        name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
        return self.module.returns.get(name) if name else None

    def bind(self, target: ast.expr, value: ast.expr | None, kind: Kind = None) -> None:
        """What ``target = value`` tells (``kind`` given: the value's, already known)."""
        if isinstance(target, ast.Tuple | ast.List):
            if isinstance(value, ast.Tuple | ast.List) and len(value.elts) == len(target.elts):
                for t, v in zip(target.elts, value.elts, strict=True):
                    self.bind(t, v)
                return
            ret = self._returned(value) if isinstance(value, ast.Call) else None
            each = ret if isinstance(ret, tuple) and len(ret) == len(target.elts) else (None,) * len(target.elts)
            for t, k in zip(target.elts, each, strict=True):
                self.bind(t, None, k)
            return
        if isinstance(target, ast.Starred):
            return
        k = kind if value is None else self.kind(value)
        if k is None:
            return
        self.env[self._key(target)] = k
        if isinstance(target, ast.Subscript):
            self.env[self._key(target.value) + "[]"] = k

    def learn(self, body: Iterable[ast.AST]) -> None:
        """Every assignment in ``body``, nested functions' included, until nothing changes
        (an assignment may come after its use in the source: a loop)."""
        nodes = [n for stmt in body for n in ast.walk(stmt)]
        while True:
            before = dict(self.env)
            for n in nodes:
                if isinstance(n, ast.Assign):
                    for t in n.targets:
                        self.bind(t, n.value)
                elif isinstance(n, ast.AnnAssign | ast.NamedExpr) and n.value is not None:
                    self.bind(n.target, n.value)
                elif isinstance(n, ast.AugAssign) and self.kind(n.value):
                    self.env[self._key(n.target)] = DURATION
            if self.env == before:
                return

    def returned(self, fn: ast.FunctionDef | ast.AsyncFunctionDef) -> Kind | tuple[Kind, ...]:
        """What ``fn`` returns: a kind, or one per element of the tuple it returns."""
        found: Kind | tuple[Kind, ...] = None
        for n in ast.walk(fn):
            if isinstance(n, ast.Return) and n.value is not None:
                if isinstance(n.value, ast.Tuple):
                    kinds = tuple(self.kind(e) for e in n.value.elts)
                    found = kinds if any(kinds) else found
                elif (k := self.kind(n.value)) is not None:
                    found = k
        return found


#: Functions of numbers: what they give of a time is a time, of a duration a duration.
NUMERIC = frozenset({"abs", "round", "float", "int", "max", "min", "sum", "sorted"})
NUMERIC_MODULES = frozenset({"math", "np", "numpy", "statistics"})


def _numeric(func: ast.expr) -> bool:
    if isinstance(func, ast.Name):
        return func.id in NUMERIC
    return isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and func.value.id in NUMERIC_MODULES


def _arithmetic(op: ast.operator, left: Kind, right: Kind) -> Kind:
    if left is None and right is None:
        return None
    if SPAN in (left, right):
        return SPAN
    if isinstance(op, ast.Add) and {left, right} <= {READING, LATER, None} and None in (left, right):
        return LATER  # start + 5
    if isinstance(op, ast.Sub) and left == READING and right is None:
        return EARLIER  # killed - 1.0
    return DURATION  # t1 - t0, (t1 - t0) / n, a reading minus a value of unknown origin


def _shrinks(small: Kind, large: Kind) -> bool:
    """Whether ``small <= large`` bounds an amount a pause can shrink (see the module's doc)."""
    if small in (DURATION, EARLIER):
        return True
    if large == DURATION:
        return small is not None
    if large == LATER:
        return True
    return small == LATER and large == EARLIER


def _timed(scope: _Scope, cmp: ast.Compare) -> bool:
    sides = [cmp.left, *cmp.comparators]
    for (left, right), op in zip(itertools.pairwise(sides), cmp.ops, strict=True):
        kl, kr = scope.kind(left), scope.kind(right)
        if SPAN in (kl, kr):
            return True  # two times of the run's: a pause may move either, no bound holds
        if isinstance(op, ast.Lt | ast.LtE) and _shrinks(kl, kr):
            return True
        if isinstance(op, ast.Gt | ast.GtE) and _shrinks(kr, kl):
            return True
        if isinstance(op, ast.Eq | ast.NotEq) and {kl, kr} & {LATER, EARLIER, DURATION}:
            return True
    return False


DEFS = (ast.FunctionDef, ast.AsyncFunctionDef)


def _functions(tree: ast.Module) -> Iterator[ast.FunctionDef | ast.AsyncFunctionDef]:
    """The module's top-level functions and methods: each one scope with its nested ones."""
    for node in tree.body:
        if isinstance(node, DEFS):
            yield node
        elif isinstance(node, ast.ClassDef):
            yield from (n for n in node.body if isinstance(n, DEFS))


def timed_asserts(source: str, filename: str = "<source>") -> list[str]:
    """``FILE:LINE: <the comparison>`` for each assert of ``source`` bounding a wall-clock amount
    a pause can shrink."""
    tree = ast.parse(source, filename)
    module = _Module(tree)
    loose = [n for n in tree.body if not isinstance(n, (*DEFS, ast.ClassDef))]  # the module's own statements
    top = _Scope(module)
    top.learn(loose)
    scopes: list[tuple[ast.AST, _Scope]] = []
    for _ in range(3):  # what a function returns feeds its callers, which may return it again
        scopes = [(stmt, top) for stmt in loose]
        for fn in _functions(tree):
            scope = _Scope(module, top.env)
            scope.learn(fn.body)
            scopes.append((fn, scope))
            for inner in ast.walk(fn):
                if isinstance(inner, DEFS):
                    module.returns[inner.name] = scope.returned(inner)
    found: dict[int, str] = {}
    for where, scope in scopes:
        for node in ast.walk(where):
            if isinstance(node, ast.Assert):
                for cmp in (n for n in ast.walk(node.test) if isinstance(n, ast.Compare)):
                    if _timed(scope, cmp):
                        found[cmp.lineno] = f"{filename}:{cmp.lineno}: {ast.unparse(cmp)}"
    return [found[line] for line in sorted(found)]


def scan(paths: Iterable[Path], root: Path) -> list[str]:
    """``timed_asserts`` of every file, named relative to ``root``; the exempt helper left out."""
    found = []
    for path in sorted(paths):
        if path.name in EXEMPT:
            continue
        found += timed_asserts(path.read_text(), str(path.relative_to(root)))
    return found
