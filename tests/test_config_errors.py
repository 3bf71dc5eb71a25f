"""Bad scenario files are refused with one line naming the file and key; exit code 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hil.cli import main
from tests.conftest import CONFIGS

GOOD = (CONFIGS / "paper_sec5_2.toml").read_text()


def edit(old: str, new: str) -> str:
    assert old in GOOD, old
    return GOOD.replace(old, new, 1)


CASES = [
    ("ts_zero", edit("ts = 0.01 ", "ts = 0.0 "), "ts"),
    ("ts_negative", edit("ts = 0.01 ", "ts = -0.01 "), "ts"),
    ("sigma_zero", edit("sigma = 2.0", "sigma = 0.0"), "sigma"),
    ("no_centres", edit("centres = 10", "centres = 0"), "centres"),
    ("centres_float", edit("centres = 10", "centres = 10.5"), "centres"),
    ("unknown_key", edit("k = 15.0", "k = 15.0\nkk = 1.0"), "kk"),
    ("unknown_section", GOOD + "\n[plotting]\nx = 1\n", "plotting"),
    ("missing_k", edit("k = 15.0\n", ""), "'k'"),
    ("wrong_type", edit("c1 = 12.0 ", 'c1 = "twelve" '), "c1"),
    ("x0_short", edit("x0 = [1.0, -1.0]", "x0 = [1.0]"), "x0"),
    ("bad_model", edit('model = "system21"', 'model = "system99"'), "system99"),
    ("bad_model_import", edit('model = "system21"', 'model = "no_such_pkg.mod:G"'), "no_such_pkg"),
    ("bad_profile", edit('profile = "paper_eq22"', 'profile = "eq99"'), "eq99"),
    ("zmax_below_zmin", edit("z_max = [1.0, 1.0, 3.0]", "z_max = [1.0, -2.0, 3.0]"), "z_max"),
    ("duration_negative", edit("duration = 30.0", "duration = -3.0"), "duration"),
    ("controller_unknown", edit('controller = "anneftcs"', 'controller = "pid"'), "controller"),
    ("criterion_metric", edit('metric = "rms_y"', 'metric = "rms_q"'), "metric"),
    ("criterion_no_bound", edit("max = 0.08\n", ""), "max"),
    ("not_toml", "this is [ not toml", "TOML"),
    (
        "piece_end_before_start",
        edit('profile = "paper_eq22"', "[[fault.pieces]]\nkind='ramp'\nstart=5.0\nend=2.0\nslope=1.0"),
        "end",
    ),
]


@pytest.mark.parametrize("name,text,needle", CASES, ids=[c[0] for c in CASES])
def test_bad_config_gives_one_line_error_naming_file_and_key_exit_2(tmp_path, capsys, name, text, needle):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    code = main(["sim", str(path)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"hil: error: {path}")
    assert needle in lines[0]
    assert "Traceback" not in err


def test_missing_config_file_is_one_line_error(tmp_path, capsys):
    assert main(["sim", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nope.toml" in err and "cannot read" in err


def test_bad_config_through_the_console_entry_point_prints_no_traceback(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(edit("sigma = 2.0", "sigma = -2.0"))
    proc = subprocess.run([sys.executable, "-m", "hil", "sim", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "sigma" in proc.stderr and "> 0" in proc.stderr and "Traceback" not in proc.stderr
