"""The house's shape, checked from the source: no import circles, a small top level, and the
directions of docs/architecture.md (firmware alone, nodes blind to transports and scenarios).

Every ``import`` and ``from ... import`` counts, wherever it stands: at the top, inside a
function (a lazy import is still a dependency) or under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("hil", "firmware_model")


def _modules() -> dict[str, Path]:
    found = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
        # A C extension (hil/sim/_native.c builds hil.sim._native) is a module that imports
        # nothing of the project: a leaf, not its package.
        for path in sorted((ROOT / pkg).rglob("*.c")):
            found[".".join(path.relative_to(ROOT).with_suffix("").parts)] = path
    return found


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module an imported name lands in (``hil.values.PlantState`` -> ``hil.values``)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(module: str) -> set[str]:
    path = MODULES[module]
    if path.suffix == ".c":
        return set()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            # ``from a import b``: the module a.b where b is one, else a (b defined there)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        for target in targets:
            hit = _resolve(target)
            if hit and hit != module:
                out.add(hit)
    return out


GRAPH = {m: _imports(m) for m in MODULES}


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _reaches(start: str, prefixes: tuple[str, ...]) -> list[tuple[str, str]]:
    """(importer, imported) edges from ``start``'s own modules into modules under ``prefixes``."""
    return sorted(
        (m, t)
        for m, targets in GRAPH.items()
        if m == start or m.startswith(start + ".")
        for t in targets
        if t.startswith(prefixes)
    )


def test_the_walk_sees_the_whole_house() -> None:
    # A walk that found nothing would pass everything below: it must see the known edges.
    assert len(MODULES) >= 60
    assert "hil.values" in GRAPH["hil.links.can.codec"]
    assert "hil.links.can.codec" in GRAPH["hil.links.can.port"]
    assert sum(len(v) for v in GRAPH.values()) >= 150


def test_no_import_circles_anywhere() -> None:
    assert _circles(GRAPH) == []


def test_the_circle_finder_finds_a_planted_circle() -> None:
    planted = {k: set(v) for k, v in GRAPH.items()}
    planted["hil.values"].add("hil.nodes.controller")  # controller -> ... -> values -> controller
    assert any("hil.values" in c and "hil.nodes.controller" in c for c in _circles(planted))


def test_at_most_ten_modules_directly_in_hil() -> None:
    top = sorted(p.name for p in (ROOT / "hil").glob("*.py"))
    assert len(top) <= 10, top


def test_firmware_model_stands_alone() -> None:
    assert _reaches("firmware_model", ("hil",)) == []


def test_nodes_import_no_transport_and_no_scenario() -> None:
    # The nodes see a Port (hil.links.base) and the neutral values; the runner, which joins a
    # scenario to its links and nodes, and its half that starts the plant child
    # (hil.nodes.plantproc: a scenario's path and settings make the child's command), and the
    # plant's run as a rig (hil.nodes.plantrun: the scenario's criteria on the plant's truth)
    # are the exceptions by design.
    edges = [
        (m, t)
        for m, t in _reaches("hil.nodes", ("hil.links.can", "hil.links.mavlink", "hil.links.checks", "hil.scenario"))
        if m not in ("hil.nodes.runner", "hil.nodes.plantproc", "hil.nodes.plantrun")
    ]
    assert edges == []


def test_transports_do_not_import_each_other_or_the_nodes() -> None:
    assert _reaches("hil.links.mavlink", ("hil.links.can", "hil.nodes")) == []
    assert _reaches("hil.links.can", ("hil.links.mavlink", "hil.nodes")) == []
    assert _reaches("hil.links.checks", ("hil.links.can", "hil.links.mavlink", "hil.nodes", "hil.scenario")) == []


def test_the_values_module_imports_nothing_of_the_project() -> None:
    assert GRAPH["hil.values"] == set()
