"""A scenario for Python: ``Scenario.load(name_or_path)`` and ``.with_(**dotted_overrides)``.

The overrides go through the machinery of ``--set`` (``hil.scenario.overrides``): the same
keys, the same checks, the same messages. The validated scenario the runners take is
``.config`` (a ``hil.scenario.config.Scenario``); with overrides its ``text`` (the log's
attached config) is the changed document, so ``hil replay`` of such a run rebuilds the
controller as it ran.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hil.errors import ConfigError, UserError
from hil.scenario import config as _config
from hil.scenario.overrides import apply_overrides


def toml_value(value: Any) -> str:
    """``value`` written as a TOML value (what ``--set KEY=VALUE`` takes after the ``=``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: the same escapes
    if isinstance(value, Path):
        return json.dumps(str(value))
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise UserError(f"cannot write {value!r} ({type(value).__name__}) as a scenario value")


def _key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(i, Mapping) for i in v)


def toml_document(doc: Mapping[str, Any]) -> str:
    """A parsed scenario written back as TOML (``tomllib.loads`` gives ``doc`` again)."""
    lines: list[str] = []

    def table(node: Mapping[str, Any], prefix: tuple[str, ...]) -> None:
        plain = [(k, v) for k, v in node.items() if not isinstance(v, Mapping) and not _is_table_array(v)]
        if prefix and (plain or not node):
            lines.append(f"[{'.'.join(map(_key, prefix))}]")
        lines.extend(f"{_key(k)} = {toml_value(v)}" for k, v in plain)
        if plain:
            lines.append("")
        for k, v in node.items():
            if isinstance(v, Mapping):
                table(v, (*prefix, k))
            elif _is_table_array(v):
                for item in v:
                    lines.append(f"[[{'.'.join(map(_key, (*prefix, k)))}]]")
                    lines.extend(f"{_key(ik)} = {toml_value(iv)}" for ik, iv in item.items())
                    lines.append("")

    table(doc, ())
    return "\n".join(lines).rstrip() + "\n"


class Scenario:
    """A validated scenario file (or built-in scenario) and the overrides applied to it.

    Make one with ``Scenario.load("paper_sec5_2")`` (a built-in name, as ``hil scenarios``
    lists them) or ``Scenario.load("my.toml")``; ``with_`` gives a changed copy. ``config``
    is the validated ``hil.scenario.config.Scenario`` every runner takes.

    :ivar config: the validated scenario (``hil.scenario.config.Scenario``)
    :ivar overrides: the ``KEY=VALUE`` overrides applied, in order, as ``--set`` takes them
    """

    def __init__(self, config: _config.Scenario, doc: Mapping[str, Any], overrides: tuple[str, ...] = ()):
        self.config = config
        self._doc = doc
        self.overrides = overrides

    @classmethod
    def load(cls, path_or_builtin: str | Path) -> Scenario:
        """Read and validate a scenario file, or a built-in scenario by name.

        :param path_or_builtin: a TOML file, or a built-in name (``paper_sec5_2``)
        :raises hil.errors.ConfigError: the file is missing, unreadable or invalid (the
            message ``hil run`` prints)
        """
        if isinstance(path_or_builtin, Scenario):
            return path_or_builtin
        sc = _config.load_scenario(path_or_builtin)
        return cls(sc, tomllib.loads(sc.text.decode("utf-8")))

    @classmethod
    def of(cls, scenario: Scenario | _config.Scenario | str | Path) -> Scenario:
        """``scenario`` as a ``Scenario``: loaded when a path or name, wrapped when validated."""
        if isinstance(scenario, Scenario):
            return scenario
        if isinstance(scenario, _config.Scenario):
            return cls(scenario, tomllib.loads(scenario.text.decode("utf-8")) if scenario.text else {})
        return cls.load(scenario)

    def with_(self, **dotted: Any) -> Scenario:
        """A copy with the values at the dotted keys changed: the keys of ``--set``.

        Python cannot take a dotted name as a keyword, so pass a dict:
        ``sc.with_(**{"controller.anneftcs.k": 20, "run.duration": 12.0})``. A key the
        scenario format does not know, or a value the validation refuses, raises the
        ``UserError`` that ``--set`` prints.

        :param dotted: dotted key -> value (numbers, strings, booleans, lists, tables)
        :raises hil.errors.UserError: unknown key or refused value, with the ``--set`` message
        """
        assignments = tuple(f"{k}={toml_value(v)}" for k, v in dotted.items())
        doc = copy.deepcopy(dict(self._doc))
        path = self.config.path
        sc = apply_overrides(doc, list(assignments), path, b"", model_dir=path.parent.absolute())
        sc = dataclasses.replace(sc, text=toml_document(doc).encode())
        return Scenario(sc, doc, self.overrides + assignments)

    @property
    def path(self) -> Path:
        """The scenario file (a built-in's inside the package)."""
        return self.config.path

    @property
    def name(self) -> str:
        """The file's stem (``paper_sec5_2``)."""
        return self.config.path.stem

    @property
    def duration(self) -> float:
        return self.config.duration

    @property
    def ts(self) -> float:
        return self.config.ts

    @property
    def controller(self) -> str:
        return self.config.controller

    def document(self) -> dict[str, Any]:
        """The parsed TOML document, overrides applied (a copy)."""
        return copy.deepcopy(dict(self._doc))

    def __repr__(self) -> str:
        sets = "".join(f", --set {a}" for a in self.overrides)
        return f"Scenario({str(self.config.path)!r}{sets})"


__all__ = ["ConfigError", "Scenario", "UserError", "toml_document", "toml_value"]
