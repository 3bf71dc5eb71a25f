"""Every user mistake is one ``hil: error:`` line on stderr and exit code 2, never a traceback.

Each case runs ``python -m hil`` as a subprocess, so that a traceback would really show.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.conftest import CONFIGS, ROOT

SEC52 = CONFIGS / "paper_sec5_2.toml"
GOOD = SEC52.read_text()


def with_plant(table: str) -> str:
    """The Sec. 5.2 scenario with its [plant] model line replaced."""
    return GOOD.replace('model = "system21"', table, 1)


def user_model(g: str, q: str = "Q") -> str:
    return with_plant(f'g = "tests.custom_plant:{g}"\nq = "tests.custom_plant:{q}"')


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple[str, ...]
    needle: str
    """Must appear in the error line; ``{tmp}``, ``{log}`` ... are filled in as in argv."""
    files: dict[str, str | bytes] = field(default_factory=dict)
    """Written into the test's directory before the run."""


def case(id: str, *argv: str, needle: str, files: dict[str, str | bytes] | None = None) -> Case:
    return Case(id, argv, needle, files or {})


RUN = ("run", "{sec52}", "--bus", "virtual", "--no-log")

CASES = [
    # --duration: a finite number of seconds, at least one sample period
    case("duration-inf", *RUN, "--duration", "inf", needle="--duration must be > 0 s and finite, got inf"),
    case("duration-nan", "control", "{sec52}", "--bus", "virtual", "--duration", "nan", needle="got nan"),
    case("plant-duration-inf", "plant", "{sec52}", "--bus", "virtual", "--duration", "inf", needle="got inf"),
    case("duration-negative", *RUN, "--duration", "-1", needle="--duration must be > 0 s and finite, got -1"),
    case(
        "duration-shorter-than-Ts",
        *RUN,
        "--duration",
        "0.001",
        needle="--duration 0.001: shorter than one sample period (Ts = 0.01 s in {sec52})",
    ),
    case(
        "duration-too-many-periods",
        *RUN,
        "--duration",
        "1e307",
        needle="--duration 1e+307: too long for Ts = 0.01 s in {sec52}",
    ),
    case("duration-not-a-number", *RUN, "--duration", "abc", needle="invalid float value: 'abc'"),
    # --cpu: with --realtime, a CPU this process may use
    case("cpu-negative", *RUN, "--realtime", "--cpu", "-1", needle="--cpu -1: expected a CPU number >= 0"),
    case("cpu-not-allowed", *RUN, "--realtime", "--cpu", "4096", needle="--cpu 4096: not a CPU this process"),
    case("cpu-without-realtime", *RUN, "--cpu", "0", needle="--cpu 0: only with --realtime"),
    case(
        "udp-group-octet-out-of-range",
        *("run", "{sec52}", "--bus", "udp:239.1.2.300", "--no-log"),
        needle="'239.1.2.300' is not an IPv4 multicast group",
    ),
    # output files and directories, checked before the run
    case(
        "report-out-is-a-file", "report", "{log}", "-o", "{log}", needle="{log}: is a file, not a directory"
    ),
    case(
        "report-out-under-a-file",
        "report",
        "{log}",
        "-o",
        "{log}/r",
        needle="{log} is a file, not a directory",
    ),
    case(
        "report-out-cannot-be-created",
        "report",
        "{log}",
        "-o",
        "/proc/hil-r",
        needle="cannot create directory",
    ),
    case("plot-unknown-format", "sim", "{sec52}", "--plot", "{tmp}/f.xyz", needle="unsupported format 'xyz'"),
    case(
        "plot-no-extension",
        "sim",
        "{sec52}",
        "--plot",
        "{tmp}/fig",
        needle="--plot {tmp}/fig: no file extension",
    ),
    case("out-is-a-directory", "sim", "{sec52}", "--out", "{tmp}", needle="--out {tmp}: is a directory"),
    case(
        "out-under-a-file",
        "sim",
        "{sec52}",
        "--out",
        "{log}/x.csv",
        needle="{log} is a file, not a directory",
    ),
    case(
        "out-cannot-be-written",
        "sim",
        "{sec52}",
        "--out",
        "/proc/x.csv",
        needle="--out /proc/x.csv: cannot write",
    ),
    case("out-disk-full", "sim", "{sec52}", "--out", "/dev/full", needle="No space left on device"),
    case("log-disk-full", "sim", "{sec52}", "--log", "/dev/full", needle="No space left on device"),
    case(
        "out-is-the-config",
        *("sim", "{tmp}/c.toml", "--out", "{tmp}/c.toml"),
        needle="is an input of this command",
        files={"c.toml": GOOD},
    ),
    case("export-out-is-the-log", "export", "{log}", "--format", "csv", "-o", "{log}", needle="is an input"),
    case(
        "export-out-cannot-be-created",
        *("export", "{log}", "--format", "csv", "-o", "/proc/no/dir/x.csv"),
        needle="cannot create directory /proc/no",
    ),
    # the user's plant model
    case(
        "user-G-raises",
        *("sim", "{tmp}/c.toml"),
        needle="[plant]: controller 'anneftcs' at t = 0.00 s: model 'custom': G(1.0, -1.0) raised "
        "RuntimeError: drift table not loaded",
        files={"c.toml": user_model("G_raises")},
    ),
    case(
        "Q-is-zero",
        *("sim", "{tmp}/c.toml", "--controller", "ismc"),
        needle="= 0.0: the input gain must be non-zero",
        files={"c.toml": user_model("G", "Q_zero_near_origin")},
    ),
    case(
        "G-is-nan",
        *("sim", "{tmp}/c.toml"),
        needle="G(1.0, -1.0) = nan: the drift must be a finite number",
        files={"c.toml": user_model("G_nan")},
    ),
    case(
        "user-G-raises-in-hil-run",
        *("run", "{tmp}/c.toml", "--bus", "virtual", "--lockstep", "--no-log", "--duration", "0.1"),
        needle="{tmp}/c.toml: [plant]: ",
        files={"c.toml": user_model("G_raises")},
    ),
    case(
        "plant-G-raises",
        *("plant", "{tmp}/c.toml", "--bus", "virtual", "--duration", "0.05"),
        needle="plant at t = 0.00 s: model 'custom': G(1.0, -1.0) raised RuntimeError",
        files={"c.toml": user_model("G_raises")},
    ),
    case(
        "model-factory-needs-arguments",
        *("sim", "{tmp}/c.toml"),
        needle="calling tests.custom_plant:G() raised TypeError",
        files={"c.toml": with_plant('model = "tests.custom_plant:G"')},
    ),
    case(
        "model-module-does-not-compile",
        *("sim", "{tmp}/c.toml"),
        needle="cannot import module 'broken_model' (SyntaxError",
        files={"c.toml": with_plant('model = "broken_model:MODEL"'), "broken_model.py": "def G(:\n"},
    ),
    case(
        "config-duration-too-many-periods",
        *("sim", "{tmp}/c.toml"),
        needle="[run] duration: 1e+307 s is too long for ts = 0.01 s",
        files={"c.toml": GOOD.replace("duration = 30.0", "duration = 1e307", 1)},
    ),
    # config files that are not config files
    case("config-is-a-directory", "sim", "{tmp}", needle="{tmp}: cannot read file (Is a directory)"),
    case(
        "config-is-binary",
        *("sim", "{tmp}/c.toml"),
        needle="{tmp}/c.toml: not valid TOML",
        files={"c.toml": bytes(range(256))},
    ),
    # replay and its --set overrides
    case("replay-set-without-equals", "replay", "{log}", "--set", "nonsense", needle="--set 'nonsense'"),
    case(
        "replay-set-bad-value",
        *("replay", "{log}", "--closed-loop", "--set", "run.ts=abc"),
        needle="'ts': expected a sample period in s > 0, got 'abc' (after --set run.ts=abc)",
    ),
    case(
        "replay-set-no-such-table",
        *("replay", "{log}", "--set", "no.such.key=1"),
        needle="--set no.such.key: unknown key 'no' of the scenario",
    ),
    case(
        "replay-set-plant-without-closed-loop",
        *("replay", "{log}", "--set", "plant.model=system17"),
        needle="--set plant.model: changes what the recorded inputs mean",
    ),
    case(
        "replay-set-model-that-raises",
        *("replay", "{log}", "--closed-loop", "--set", "plant.model=tests.custom_plant:MODEL_G_RAISES"),
        needle="{log}:config.toml: [plant]: controller 'anneftcs' at t = 0.00 s: model 'custom_g_raises': "
        "G(1.0, -1.0) raised RuntimeError",
    ),
    case("replay-not-mcap", "replay", "{sec52}", needle="not an MCAP file"),
    case("replay-record-incomplete", "replay", "{sparse}", needle="cycle record 0 has no field 'stepped'"),
    case("replay-record-mistyped", "replay", "{mistyped}", needle="'stepped' is 'yes', expected a boolean"),
    case("replay-record-without-state", "replay", "{stateless}", needle="used a state but holds no x1, x2"),
    case("report-record-incomplete", "report", "{sparse}", "-o", "{tmp}/r", needle="has no field 'stepped'"),
    # argparse's own mistakes follow the same rule
    case("unknown-command", "bogus", needle="invalid choice: 'bogus'"),
    case("report-without-out", "report", "{log}", needle="required: -o/--out"),
]


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    """A real simulation log, and logs with one bad cycle record: lacking most fields, with a
    mistyped field, stepped without a state."""
    from hil.log.recorder import CYCLE_FIELDS, Recorder

    d = tmp_path_factory.mktemp("logs")
    log = d / "sim.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "hil", "sim", str(SEC52), "--log", str(log)],
        capture_output=True,
        text=True,
        env=_env(d),
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    written = {"log": log}
    complete = {
        name: {"string": "RUN", "boolean": True}.get(typ, 0) for name, (typ, _) in CYCLE_FIELDS.items()
    }
    for name, record in (
        ("sparse", {"cycle": 0, "t": 0.0, "u": 0.0, "mode": "RUN"}),
        ("mistyped", {**complete, "stepped": "yes"}),
        ("stateless", {**complete, "x1": None}),
    ):
        written[name] = d / f"{name}.mcap"
        with Recorder(written[name], attachments={"config.toml": SEC52.read_bytes()}) as rec:
            rec.cycle(record)
    return written


def _env(tmp: Path) -> dict[str, str]:
    # This worktree's hil, the tests package (custom_plant) and the test's own modules.
    path = os.pathsep.join([str(ROOT), str(tmp), os.environ.get("PYTHONPATH", "")])
    return dict(os.environ, PYTHONPATH=path)


@pytest.mark.parametrize("c", CASES, ids=[c.id for c in CASES])
def test_user_mistake_is_one_error_line_and_exit_2(tmp_path, logs, c):
    for name, content in c.files.items():
        (tmp_path / name).write_bytes(content if isinstance(content, bytes) else content.encode())
    # Each case gets its own copies, so a regression that overwrites a log spoils only its case.
    values = {"tmp": tmp_path, "sec52": SEC52, **{k: shutil.copy(v, tmp_path) for k, v in logs.items()}}
    argv = [a.format(**values) for a in c.argv]
    proc = subprocess.run(
        [sys.executable, "-m", "hil", *argv],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=_env(tmp_path),
        timeout=60,
    )
    lines = proc.stderr.splitlines()
    assert "Traceback" not in proc.stderr
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].strip(), proc.stderr
    assert lines[0].startswith("hil: error: ")
    assert c.needle.format(**values) in lines[0]
