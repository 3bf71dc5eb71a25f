"""The Foxglove/Lichtblick layout shipped with hil (``hil-layout.json``, package data).

Panels: y (x1) and x2, u with its parts, the fault and its estimate, fhat and f' (the true
fault's derivative, Foxglove's ``.@derivative``), the mode as state transitions, the health
figures, the event log (``foxglove.Log``) and the raw frames of either transport. Every
message path in it names a channel hil publishes, live and in the MCAP alike, so the same
layout serves a live run (``--live``) and a log file.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from importlib import resources
from typing import Any, Final

from hil.live.server import topics_for
from hil.log.recorder import schema_of

LAYOUT_FILE: Final = "hil-layout.json"
MODIFIERS: Final = ("@derivative",)
"""Foxglove's message path modifiers the layout uses (a plot of a field's derivative)."""
PATH_KEYS: Final = ("value", "topicPath", "topicToRender")
"""The keys of a panel's config that hold a message path or a topic."""


def layout_text() -> str:
    return resources.files("hil.live").joinpath(LAYOUT_FILE).read_text(encoding="utf-8")


def load_layout() -> dict[str, Any]:
    return json.loads(layout_text())


def message_paths(layout: dict[str, Any]) -> Iterator[tuple[str, str]]:
    """(panel id, path) of every message path or topic in the layout's panels."""

    def walk(panel: str, node: Any) -> Iterator[tuple[str, str]]:
        if isinstance(node, dict):
            for k, v in node.items():
                if k in PATH_KEYS and isinstance(v, str):
                    yield panel, v
                else:
                    yield from walk(panel, v)
        elif isinstance(node, list):
            for v in node:
                yield from walk(panel, v)

    for panel, config in layout.get("configById", {}).items():
        yield from walk(panel, config)


def published_topics() -> tuple[str, ...]:
    return tuple(dict.fromkeys(topics_for(False) + topics_for(True)))


def unresolved(layout: dict[str, Any]) -> list[str]:
    """What in the layout does not resolve against hil's channels and their schemas."""
    problems = []
    topics = sorted(published_topics(), key=len, reverse=True)
    for panel, path in message_paths(layout):
        topic = next((t for t in topics if path == t or path.startswith(t + ".")), None)
        if topic is None:
            problems.append(f"{panel}: {path}: no channel hil publishes")
            continue
        fields = [f for f in path[len(topic) + 1 :].split(".") if f] if path != topic else []
        while fields and fields[-1] in MODIFIERS:
            fields.pop()
        node: Any = schema_of(topic)
        for name in fields:
            props = node.get("properties", {}) if isinstance(node, dict) else {}
            if name not in props:
                problems.append(f"{panel}: {path}: {topic}'s schema has no field {name!r}")
                break
            node = props[name]
    return problems
