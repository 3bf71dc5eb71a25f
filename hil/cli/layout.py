"""``hil layout``: the Foxglove/Lichtblick layout shipped with hil, for a live run and a log alike."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.cli.common import writable_file, writing


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "layout",
        help="write the Foxglove/Lichtblick layout for hil's channels (import it in the app)",
        description="Write the layout shipped with hil: y and x2, u, the fault and its estimate, fhat and "
        "f', the mode as state transitions, the health figures, the event log and the raw frames. "
        "It opens in Foxglove and Lichtblick for a live run (--live) and for an MCAP log alike: "
        "Layouts > Import from file.",
    )
    p.add_argument("-o", "--output", metavar="FILE.json", help="write it there (default: standard output)")
    p.set_defaults(func=command)


def command(args: argparse.Namespace) -> int:
    from hil.live.layout import layout_text

    text = layout_text()
    if args.output is None:
        sys.stdout.write(text)
        return 0
    path = Path(args.output)
    writable_file("-o", path)
    with writing(f"-o {path}"):
        path.write_text(text, encoding="utf-8")
    print(f"layout: {path}", file=sys.stderr)
    return 0
