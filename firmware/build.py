"""Compile the firmware core into a shared library with the system compiler (no make needed).

The flags and sources are read from firmware/Makefile's ``CFLAGS :=`` and ``SOURCES :=``
lines, so the library a test builds is the one ``make`` builds: one list, not two.

    python -m firmware.build [OUT_DIR]     # OUT_DIR/libfwcore.so (default firmware/build/host)
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

HERE = Path(__file__).resolve().parent
MAKEFILE = HERE / "Makefile"
LIBRARY = "libfwcore.so"


class BuildError(RuntimeError):
    """The compiler is missing or refused the sources; the message carries its output."""


def make_variable(name: str, makefile: Path = MAKEFILE) -> list[str]:
    """The words of a single-line ``NAME := ...`` assignment in the Makefile."""
    for line in makefile.read_text(encoding="utf-8").splitlines():
        key, sep, value = line.partition(":=")
        if sep and key.strip() == name:
            return value.split()
    raise BuildError(f"{makefile}: no line '{name} := ...'")


def cflags() -> list[str]:
    return make_variable("CFLAGS")


def sources() -> list[Path]:
    return [HERE / s for s in make_variable("SOURCES")]


def find_compiler() -> str | None:
    """The system gcc (the host build's compiler, as the Makefile's), or None."""
    return shutil.which("gcc")


def build_shared(out_dir: Path, cc: str | None = None, extra_flags: Sequence[str] = ()) -> Path:
    """Compile and link ``out_dir/libfwcore.so``; return its path. ``BuildError`` on failure."""
    cc = cc or find_compiler()
    if cc is None:
        raise BuildError("gcc is not installed: the firmware core is C")
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / LIBRARY
    cmd = [cc, *cflags(), *extra_flags, "-fPIC", "-shared", "-o", str(out), *map(str, sources()), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(cmd)}\nexit {proc.returncode}\n{proc.stdout}{proc.stderr}")
    if proc.stderr.strip():  # -Werror makes any warning an error; anything else said is news
        raise BuildError(f"{' '.join(cmd)}\nthe compiler said:\n{proc.stderr}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    out_dir = Path(args[0]) if args else HERE / "build" / "host"
    try:
        print(build_shared(out_dir))
    except BuildError as exc:
        print(f"build: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
