"""``--set KEY=VALUE``: change one value of a parsed scenario document, then re-validate it.

A key is checked against what the scenario *format* knows (the field tables of
``hil.scenario.config``, the controllers' parameter tables, ``[hil]``'s sub-tables), not against
what one file happens to contain: a table the file lacks but the format knows is created
(``hil.safe_command`` on a file without ``[hil]``), and a misspelt key is refused at once,
naming it, instead of being written into the document and maybe never read.

Two further checks belong to replaying a recorded run (``hil replay``):

* a key of a controller the recorded run did not use (``controller.ismc.k`` on an ANNEFTCS
  log) changes nothing that is replayed, so accepting it would report an unchanged run as
  the answer to a question that was never asked;
* a key that changes what the recorded inputs mean (the sample period, the plant, the
  fault, the initial state): a cycle-record replay feeds the recorded states whatever the
  scenario says, so such a key is only honest with ``--closed-loop``, which re-simulates.

Every refusal is a ``UserError``: one line naming the key and why, exit code 2.
``hil sweep`` (``hil.campaign``) uses ``apply_overrides`` without the replay checks.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware_model import CONTROLLERS
from firmware_model.anneftcs import _FIELDS as _ANNEFTCS_FIELDS
from firmware_model.ismc import _FIELDS as _ISMC_FIELDS
from firmware_model.params import Field
from hil.errors import ConfigError, UserError
from hil.scenario.config import (
    _BABBLING_FIELDS,
    _E2E_FIELDS,
    _HIL_FIELDS,
    _ID_KEYS,
    _PLANT_FIELDS,
    _PLAUSIBILITY_FIELDS,
    _RUN_FIELDS,
    Scenario,
    scenario_from_dict,
)

EXAMPLE = "controller.anneftcs.k=14"


class _Open:
    """A table whose keys its own reader checks (``[hil.dbc]``): any key below is passed on."""


OPEN = _Open()
LEAF = Field("value")  # a value the format knows whose content its reader checks (fault.pieces)

#: The controllers' parameter tables, by controller name (every one of ``CONTROLLERS``).
CONTROLLER_FIELDS: dict[str, Mapping[str, Field]] = {"anneftcs": _ANNEFTCS_FIELDS, "ismc": _ISMC_FIELDS}
assert set(CONTROLLER_FIELDS) == set(CONTROLLERS), "a controller without a parameter table here"


def _mavlink_fields() -> Mapping[str, Any]:
    """The ``[mavlink]`` keys, read from ``MavlinkSettings`` (pymavlink only when asked)."""
    from dataclasses import fields

    from hil.links.mavlink.codec import MavlinkSettings

    return {f.name: LEAF for f in fields(MavlinkSettings) if f.name != "signing_key"}


def _schema() -> dict[str, Any]:
    """The scenario format as a tree: a Mapping is a table, a ``Field`` a value, ``OPEN`` free."""
    subtables = {
        "ids": dict.fromkeys(_ID_KEYS, LEAF),
        "e2e": _E2E_FIELDS,
        "plausibility": _PLAUSIBILITY_FIELDS,
        "babbling": _BABBLING_FIELDS,
        "dbc": OPEN,
    }
    return {
        "run": _RUN_FIELDS,
        "plant": _PLANT_FIELDS,
        "fault": {"profile": LEAF, "pieces": LEAF},
        "controller": CONTROLLER_FIELDS,
        "criteria": LEAF,  # an array of tables: set whole, e.g. criteria=[{metric="rms_y", ...}]
        "hil": {**_HIL_FIELDS, **subtables},
        "mavlink": _mavlink_fields,  # called when a key reaches it
    }


#: Keys a cycle-record replay cannot honour (what the recorded inputs mean), with why.
#: A prefix ending in '.' covers a whole table.
CLOSED_LOOP_ONLY: dict[str, str] = {
    "run.ts": "the recorded states were sampled at the recorded run's period",
    "run.substeps": "the recorded states come from the recorded plant integration",
    "run.x0": "the recorded states start from the recorded initial state",
    "run.duration": "the replay feeds the recorded cycles, as many as were recorded",
    "run.controller": "the recorded inputs are those the recorded run's controller answered",
    "plant": "the recorded states come from the recorded plant",
    "fault": "the recorded states come from the recorded fault",
}


@dataclass(frozen=True)
class Override:
    """One parsed ``KEY=VALUE``: the dotted key, its parts and the TOML value."""

    text: str
    key: str
    parts: tuple[str, ...]
    value: Any


def parse_assignment(assignment: str) -> Override:
    """``KEY=VALUE`` with a dotted key and a TOML value (a bare word is taken as a string)."""
    key, sep, raw = assignment.partition("=")
    key = key.strip()
    parts = tuple(p.strip() for p in key.split("."))
    if not sep or not key or not all(parts):
        raise UserError(f"--set '{assignment}': expected KEY=VALUE, e.g. {EXAMPLE}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return Override(assignment, key, parts, value)


def check_known(o: Override) -> None:
    """Refuse a key the scenario format does not know, naming it and what is known there."""
    node: Any = _schema()
    for i, part in enumerate(o.parts):
        if callable(node):
            node = node()
        if node is OPEN:
            return
        where = ".".join(o.parts[:i]) or "the scenario"
        if not isinstance(node, Mapping):
            raise UserError(
                f"--set {o.key}: '{where}' is a value, not a table: no key '{part}' in it"
            )
        if part not in node:
            known = ", ".join(sorted(node))
            what = f"table [{where}]" if i else "scenario"
            raise UserError(f"--set {o.key}: unknown key '{part}' of the {what}; expected one of {known}")
        node = node[part]
        if isinstance(node, Field) and node.kind == "table":  # [hil] ids/e2e/... are named in _HIL_FIELDS
            node = OPEN


def check_replay(o: Override, controller: str, closed_loop: bool) -> None:
    """Refuse what a replay of a ``controller`` run cannot honour (see the module docstring).

    ``controller`` is the one the replay runs: the recorded run's, or with ``--closed-loop``
    a ``run.controller`` override's; "" (a config without one, refused by validation) skips
    that check.
    """
    if o.parts[0] == "controller":
        if len(o.parts) < 2:
            raise UserError(f"--set {o.key}: set one [controller.NAME] key, e.g. {EXAMPLE}")
        if controller and o.parts[1] != controller:
            hint = f"; --set run.controller={o.parts[1]} re-simulates that one" if closed_loop else ""
            raise UserError(
                f"--set {o.key}: the run uses controller '{controller}', not '{o.parts[1]}': "
                f"this key changes nothing that is replayed{hint}"
            )
    if closed_loop:
        return
    for prefix, why in CLOSED_LOOP_ONLY.items():
        if o.key == prefix or o.key.startswith(prefix + ".") or prefix.startswith(o.key + "."):
            raise UserError(
                f"--set {o.key}: changes what the recorded inputs mean ({why}); "
                f"re-simulate instead with --closed-loop"
            )


def set_dotted(doc: dict[str, Any], key: str, value: Any) -> None:
    """Write ``value`` at the dotted ``key`` of a parsed scenario, in place: tables the file
    lacks (left to their defaults, e.g. ``[hil.e2e]``) are created, a number indexes an array
    of tables (``criteria.0.max``); ``UserError`` when the key walks through a value."""
    node: Any = doc
    parts = key.split(".")
    for i, part in enumerate(parts):
        where = ".".join(parts[:i]) or "the scenario"
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise UserError(f"--set {key}: {where} is an array of {len(node)}; expected an index 0..{len(node) - 1}")
            idx: Any = int(part)
        elif isinstance(node, dict):
            idx = part
        else:
            raise UserError(f"--set {key}: {where} is a value ({node!r}), not a table")
        if i == len(parts) - 1:
            node[idx] = copy.deepcopy(value)
        else:
            if isinstance(node, dict) and part not in node:
                node[part] = {}
            node = node[idx]


def set_value(doc: dict[str, Any], o: Override) -> None:
    """Write ``o`` into ``doc``, creating the tables on its way that the file lacks."""
    set_dotted(doc, o.key, o.value)


def apply_overrides(
    doc: dict[str, Any],
    assignments: Sequence[str],
    path: Path,
    text: bytes = b"",
    model_dir: Path | None = None,
    *,
    replay_of: str | None = None,
    closed_loop: bool = False,
) -> Scenario:
    """Apply every ``KEY=VALUE`` of ``assignments`` to ``doc`` (in place) and re-validate.

    With ``replay_of`` (the recorded run's controller) the replay checks apply as well;
    ``closed_loop`` then admits the keys that need a re-simulation. The whole document is
    validated once, after all of them: a change may need two keys at once (plant g and q).
    """
    parsed = [parse_assignment(a) for a in assignments]
    for o in parsed:
        check_known(o)
    if replay_of is not None:
        run = [o.value for o in parsed if o.key == "run.controller" and isinstance(o.value, str)]
        controller = run[-1] if closed_loop and run else replay_of
        for o in parsed:
            check_replay(o, controller, closed_loop)
    for o in parsed:
        set_value(doc, o)
    try:
        return scenario_from_dict(path, doc, text, model_dir=model_dir)
    except ConfigError as exc:
        if not parsed:
            raise
        sets = " ".join(f"--set {o.text}" for o in parsed)
        raise UserError(f"{exc} (after {sets})") from None
