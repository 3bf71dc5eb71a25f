"""The ``hil`` command line: one module per command over ``hil.cli.common``.

Each command module has ``add_parser(sub)``, which registers its arguments and its
``command(args) -> exit code``; this module only puts them in order and runs the one asked
for. Every user mistake is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from hil import __version__
from hil.errors import BusDown, UserError
from hil.exitcodes import BUS_DOWN, EPILOG, USAGE

COMMANDS = ("sim", "sweep", "run", "test", "control", "plant", "probe", "scenarios", "replay", "report", "export",
            "layout")  # fmt: skip
"""The commands (modules of ``hil.cli``) in the order ``hil --help`` lists them; imported
when the parser is built, so ``hil --version`` loads none of them."""


def build_parser() -> argparse.ArgumentParser:
    from hil.cli.common import Parser

    parser = Parser(
        prog="hil",
        description="Hardware-in-the-loop bridge for the ANNEFTCS fault-tolerant controller "
        "(sliding mode control with an on-line RBF estimator of the fault change rate).",
        epilog=EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(f"hil.cli.{name}").add_parser(sub)
    return parser


def one_line_warnings(quiet: bool) -> None:
    """hil's own warnings (a signing key file others can read, ...) as one ``hil: warning:``
    line, not Python's two-line dump; none in a ``hil run`` plant child (its parent said it)."""
    import warnings

    show = warnings.showwarning

    def one_line(message, category, filename, lineno, file=None, line=None):
        if not category.__module__.startswith("hil."):
            return show(message, category, filename, lineno, file, line)
        if not quiet:
            print(f"hil: warning: {message}", file=sys.stderr)

    warnings.showwarning = one_line


def _model_errors() -> tuple[type[BaseException], ...]:
    """firmware_model's errors, once it is loaded: a command that never loaded it cannot have
    raised them, and ``hil --version`` should not pay its import."""
    fm = sys.modules.get("firmware_model")
    return (fm.ParamError, fm.ModelError) if fm is not None else ()


def main(argv: Sequence[str] | None = None) -> int:
    if list(sys.argv[1:] if argv is None else argv) == ["--version"]:
        print(f"hil {__version__}")  # what the parser's --version prints, without building it
        return 0
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "lockstep", False) is None and getattr(args, "firmware", None) != "pil":
        args.lockstep = False  # unsaid: real time (hil run --firmware pil decides its own default)
    one_line_warnings(quiet=getattr(args, "parent_pid", None) is not None)
    try:
        return args.func(args)
    except BusDown as exc:  # hil plant: its bus stayed down (hil run/control say it in _finish)
        print(f"hil: error: {exc}", file=sys.stderr)
        return BUS_DOWN
    except KeyboardInterrupt:
        print("hil: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # Output piped into e.g. `head`: stop quietly, as other Unix tools do.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:
        if not isinstance(exc, (UserError, *_model_errors())):
            raise
        print(f"hil: error: {exc}", file=sys.stderr)
        return USAGE
