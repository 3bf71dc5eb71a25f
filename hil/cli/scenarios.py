"""``hil scenarios``: the built-in scenarios, which every CONFIG argument may name."""

from __future__ import annotations

import argparse

from hil.exitcodes import OK


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "scenarios",
        help="list the built-in scenarios (the paper's), which CONFIG may name",
        description="List the scenarios installed with the package: name, the first comment line of "
        "the file, and its path. Every command taking a scenario file takes such a name too "
        "(e.g. 'hil run paper_sec5_2'); an existing file of that name wins.",
    )
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    from hil.scenario.config import builtin_scenarios, scenario_description

    found = builtin_scenarios()
    width = max(map(len, found), default=0)
    for name, path in found.items():
        print(f"{name:<{width}}  {scenario_description(path)}\n{'':<{width}}  {path}")
    return OK
