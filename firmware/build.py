"""Compile the firmware with the system compiler (no make needed).

The flags and sources are read from firmware/Makefile's ``CFLAGS :=``, ``SOURCES :=``,
``NODE_SOURCES :=`` and ``HOST_SOURCES :=`` lines, so what a test or ``hil run --firmware sil``
builds is what ``make`` builds: one list, not two.

    python -m firmware.build [OUT_DIR]     # OUT_DIR/libfwcore.so (default firmware/build/host)
    python -m firmware.build --sil [PATH]  # the SIL program (default firmware/build/host/hil-fw-sil)
    python -m firmware.build --pil [PATH]  # the PIL image (default firmware/build/mps2-an500/hil-fw-pil.elf)
    python -m firmware.build --node-lib DIR  # DIR/libfwnode.so: core + node, for ctypes (tests)

The SIL program and the node library are written under a temporary name and renamed into
place: a second build running at the same time (test workers) never runs a half-written file.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

HERE = Path(__file__).resolve().parent
MAKEFILE = HERE / "Makefile"
LIBRARY = "libfwcore.so"
NODE_LIBRARY = "libfwnode.so"
SIL_PROGRAM = HERE / "build" / "host" / "hil-fw-sil"
PIL_IMAGE = HERE / "build" / "mps2-an500" / "hil-fw-pil.elf"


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


def node_sources() -> list[Path]:
    """The node's sources (frames, E2E, receiver, node, SLCAN, the generated frame layer)."""
    return [HERE / s for s in make_variable("NODE_SOURCES")]


def host_sources() -> list[Path]:
    """The host port of the SIL program."""
    return [HERE / s for s in make_variable("HOST_SOURCES")]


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


def _compile(out: Path, cc: str | None, flags: Sequence[str], files: Sequence[Path]) -> Path:
    """``cc`` with the Makefile's flags, ``flags`` and ``files`` into ``out``, renamed into place."""
    cc = cc or find_compiler()
    if cc is None or shutil.which(cc) is None:
        raise BuildError(f"{cc or 'gcc'} is not installed: the firmware is C")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    cmd = [cc, *cflags(), *flags, "-o", str(tmp), *map(str, files), "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise BuildError(f"{' '.join(cmd)}\nexit {proc.returncode}\n{proc.stdout}{proc.stderr}")
        if proc.stderr.strip():  # -Werror makes any warning an error; anything else said is news
            raise BuildError(f"{' '.join(cmd)}\nthe compiler said:\n{proc.stderr}")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def build_sil(out: Path = SIL_PROGRAM, cc: str | None = None, extra_flags: Sequence[str] = ()) -> Path:
    """The SIL program (core + node + host port) at ``out``; ``BuildError`` on failure.
    ``extra_flags``: a test build's (``-DFW_FAULT_AFTER_STEPS=N``: a firmware that crashes)."""
    return _compile(out, cc, extra_flags, [*sources(), *node_sources(), *host_sources()])


def build_pil(out: Path = PIL_IMAGE, extra_flags: Sequence[str] = ()) -> Path:
    """The PIL image (core + node + the mps2-an500 port) at ``out``; ``BuildError`` on failure.
    ``extra_flags``: a test build's (``-DFW_FAULT_AFTER_STEPS=N``: a firmware that faults)."""
    # The linker script's path is relative to firmware/, as in the Makefile.
    ldflags = [str(HERE / w) if w.startswith("port/") else w for w in make_variable("PIL_LDFLAGS")]
    files = [*sources(), *node_sources(), *(HERE / s for s in make_variable("PIL_SOURCES"))]
    flags = [*make_variable("PIL_CFLAGS"), *extra_flags, *ldflags]
    return _compile(out, make_variable("PIL_CC")[0], flags, files)


def build_node_shared(out_dir: Path, cc: str | None = None) -> Path:
    """``out_dir/libfwnode.so``: the core and the node without a port, for ctypes."""
    return _compile(out_dir / NODE_LIBRARY, cc, ("-fPIC", "-shared"), [*sources(), *node_sources()])


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        if args[:1] == ["--sil"]:
            print(build_sil(Path(args[1]) if len(args) > 1 else SIL_PROGRAM))
        elif args[:1] == ["--pil"]:
            print(build_pil(Path(args[1]) if len(args) > 1 else PIL_IMAGE))
        elif args[:1] == ["--node-lib"] and len(args) == 2:
            print(build_node_shared(Path(args[1])))
        else:
            print(build_shared(Path(args[0]) if args else HERE / "build" / "host"))
    except BuildError as exc:
        print(f"build: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
