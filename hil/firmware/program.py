"""The firmware programs: where their sources are, whether one is stale, building it, what it can run.

The firmware is C in ``firmware/`` of a checkout (not part of the installed package): with an
editable install (``pip install -e``) it sits beside this package. Two builds of the same node:

- ``sil``: ``firmware/build/host/hil-fw-sil``, a host program (``make -C firmware sil``);
- ``pil``: ``firmware/build/mps2-an500/hil-fw-pil.elf``, the image for QEMU's mps2-an500
  Cortex-M7 (``make -C firmware pil``).

Here each is built by ``python -m firmware.build --sil|--pil`` (the Makefile's flags and
sources, no make needed) when it is missing or older than any of its sources. The firmware
carries only the built-in scenarios' parameters, generated from them (``firmware/gen_params.py``);
a scenario that differs from its built-in namesake in what the firmware was generated from is
refused, not run with other numbers than the ones it says.
"""

from __future__ import annotations

import contextlib
import fcntl
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from hil.errors import UserError
from hil.scenario.config import Scenario, builtin_scenarios, load_scenario

CHECKOUT = Path(__file__).resolve().parents[2]
FIRMWARE_DIR = CHECKOUT / "firmware"
BUILD_FILES = ("Makefile", "build.py")  # the flags and the recipe


@dataclass(frozen=True)
class Target:
    """One build of the firmware: what it is called, where it goes, what it is built from and with."""

    name: str  # "sil" or "pil": the --firmware value
    program: Path
    source_dirs: tuple[str, ...]  # under firmware/: a newer file there makes the program stale
    compiler: str  # firmware/build.py's (and the Makefile's)
    packages: str  # where the compiler comes from (apt)


SIL = Target("sil", FIRMWARE_DIR / "build" / "host" / "hil-fw-sil", ("core", "node", "port/host", "generated"),
             "gcc", "gcc")  # fmt: skip
PIL = Target("pil", FIRMWARE_DIR / "build" / "mps2-an500" / "hil-fw-pil.elf",
             ("core", "node", "port/mps2-an500", "generated"), "arm-none-eabi-gcc",
             "gcc-arm-none-eabi libnewlib-arm-none-eabi")  # fmt: skip
TARGETS = {t.name: t for t in (SIL, PIL)}
PROGRAM = SIL.program  # the SIL program (tests)

# The [hil] settings the firmware node was generated from (firmware/gen_params.py node_values).
NODE_SETTINGS = ("max_state_age", "recover_cycles", "safe_command", "resend_interval", "e2e_profile", "ids",
                 "e2e", "plausibility", "dbc")  # fmt: skip


def _shown(path: Path) -> str:
    with contextlib.suppress(ValueError):
        return str(path.relative_to(CHECKOUT))
    return str(path)


def firmware_dir(target: Target = SIL) -> Path:
    """``firmware/`` of the checkout hil runs from; ``UserError`` when hil is not run from one."""
    if not (FIRMWARE_DIR / "Makefile").is_file() or not (FIRMWARE_DIR / "build.py").is_file():
        raise UserError(
            f"--firmware {target.name} needs the firmware's C sources, firmware/ of a hil checkout; there is none "
            f"at {FIRMWARE_DIR} (install hil from a checkout: pip install -e .)"
        )
    return FIRMWARE_DIR


def sources(target: Target = SIL, fw: Path = FIRMWARE_DIR) -> list[Path]:
    """Every file ``target`` is built from."""
    found = [fw / name for name in BUILD_FILES]
    for sub in target.source_dirs:
        found += sorted(p for p in (fw / sub).rglob("*") if p.suffix in (".c", ".h", ".ld"))
    return found


def stale(program: Path = SIL.program, fw: Path = FIRMWARE_DIR, target: Target = SIL) -> str | None:
    """Why ``program`` must be built (missing, or older than a named source), or None."""
    if not program.exists():
        return "missing"
    built = program.stat().st_mtime
    newer = [p for p in sources(target, fw) if p.stat().st_mtime > built]
    return f"older than {_shown(newer[0])}" if newer else None


@contextlib.contextmanager
def _locked(program: Path) -> Iterator[None]:
    """One build at a time (test workers, two runs started together)."""
    program.parent.mkdir(parents=True, exist_ok=True)
    with open(program.parent / f".{program.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def ensure_program(program: Path | None = None, target: Target = SIL) -> Path:
    """``target``'s program (at ``program``, default its own place), built first when it is
    missing or stale; ``UserError`` (one line) without the compiler or when the build fails
    (the compiler's output goes to stderr before it)."""
    program = target.program if program is None else program
    fw = firmware_dir(target)
    why = stale(program, fw, target)
    if why is None:
        return program
    if shutil.which(target.compiler) is None:
        raise UserError(
            f"--firmware {target.name}: {target.compiler} is not installed, and {_shown(program)} is {why}: "
            f"the firmware is C and must be compiled (install it, e.g. apt-get install {target.packages})"
        )
    with _locked(program):
        why = stale(program, fw, target)  # another run may have built it meanwhile
        if why is None:
            return program
        print(f"hil: building the firmware ({_shown(program)} is {why})", file=sys.stderr)
        proc = subprocess.run(
            [sys.executable, "-m", "firmware.build", f"--{target.name}", str(program)],
            cwd=fw.parent, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise UserError(
            f"--firmware {target.name}: building {_shown(program)} failed (the compiler's output is above)"
        )
    return program


def _firmware_view(sc: Scenario) -> tuple[object, ...]:
    """What the firmware's generated parameters depend on."""
    hil = tuple(getattr(sc.hil, name) for name in NODE_SETTINGS)
    return sc.controller, sc.ts, sc.model, dict(sc.controller_tables), hil


def builtin_name(sc: Scenario, target: Target = SIL) -> str:
    """The built-in scenario whose generated parameters run ``sc``: its namesake, else any
    built-in that agrees with it in all the firmware was generated from (a scenario of one's own
    with another fault, plant, duration or criteria runs on them); ``UserError`` when none does."""
    known = builtin_scenarios()
    mine = _firmware_view(sc)
    name = sc.path.stem
    if name in known and _firmware_view(load_scenario(known[name])) == mine:
        return name
    same = [n for n, path in known.items() if n != name and _firmware_view(load_scenario(path)) == mine]
    if same:
        return same[0]
    what = ("[run] controller, ts, the model, [controller.*], the [hil] settings of the controller node")
    if name in known:
        raise UserError(
            f"--firmware {target.name}: {sc.path} differs from the built-in scenario {name} in what the firmware's "
            f"parameters were generated from ({what}); run the built-in one, or add this one to hil/configs and "
            "regenerate (python -m firmware.gen_params)"
        )
    raise UserError(
        f"--firmware {target.name}: {sc.path}: the firmware carries the built-in scenarios' parameters only "
        f"({', '.join(known)}), generated from them (firmware/gen_params.py), and this scenario agrees with none "
        f"of them in {what}; the fault, the plant, the duration and the criteria may differ"
    )
