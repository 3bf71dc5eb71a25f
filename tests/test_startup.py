"""Start-up: a command imports only what it uses. ``hil --version`` and ``hil run --help``
must not load the sweep engine, Dask, matplotlib, pymavlink or the report code, which a
``hil run`` over CAN never needs (each costs tenths of a second at every start)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("dask", "distributed", "matplotlib", "pymavlink", "pyarrow", "hil.campaign.sweep", "hil.diagnose.report")


def _modules_after(*argv: str) -> set[str]:
    code = (
        "import json, sys\n"
        "from hil.cli import main\n"
        "try:\n"
        f"    main({list(argv)!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(json.dumps(sorted(sys.modules)), file=sys.stderr)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    return set(json.loads(done.stderr.strip().splitlines()[-1]))


@pytest.mark.parametrize("argv", [("--version",), ("run", "--help"), ("sweep", "--help")], ids=" ".join)
def test_the_command_line_starts_without_the_heavy_packages(argv: tuple[str, ...]) -> None:
    loaded = _modules_after(*argv)
    heavy = sorted(m for m in loaded if m.split(".")[0] in HEAVY or m in HEAVY)
    assert heavy == [], heavy


def test_the_check_sees_an_import_when_there_is_one() -> None:
    # Importing the report module by hand must show matplotlib, or the test above proves nothing.
    code = "import sys, json; import hil.diagnose.report; print(json.dumps(sorted(sys.modules)), file=sys.stderr)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "matplotlib" in json.loads(done.stderr.strip().splitlines()[-1])


def test_hil_version_loads_no_command_no_model_and_no_numpy() -> None:
    # `hil --version` is the start-up floor: the interpreter, hil/__init__, hil.cli and the
    # two small modules its error handling names; 13 command modules and numpy stay unloaded.
    loaded = _modules_after("--version")
    ours = sorted(m for m in loaded if m.split(".")[0] in ("hil", "firmware_model", "numpy"))
    assert ours == ["hil", "hil.cli", "hil.errors", "hil.exitcodes"], ours
