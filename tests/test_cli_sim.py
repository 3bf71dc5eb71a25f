"""`hil sim`: table, CSV, plot and compare."""

from __future__ import annotations

import csv

from hil.cli import main
from tests.conftest import CONFIGS


def test_sim_prints_phase_table_and_judges_all_6_criteria(capsys):
    code = main(["sim", str(CONFIGS / "paper_sec5_2.toml")])
    out = capsys.readouterr().out
    assert code == 0
    assert "10-20" in out and "20-30" in out and out.count("PASS") == 6 and "FAIL" not in out
    assert "6 criteria: 6 judged, 6 passed, 0 failed, 0 not judged" in out.splitlines()


def test_sim_writes_every_sample_to_csv(tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert main(["sim", str(CONFIGS / "paper_sec5_2.toml"), "--out", str(out)]) == 0
    rows = list(csv.reader(out.open()))
    assert rows[0] == ["t", "f", "x1", "x2", "u", "s", "fhat", "fault_estimate", "u1", "u2"]
    assert len(rows) == 3001
    assert float(rows[1001][0]) == 10.0 and float(rows[1001][1]) == 2.0
    assert float(rows[1][2]) == 1.0


def test_sim_plot_and_compare_draw_both_controllers(tmp_path, capsys):
    png = tmp_path / "cmp.png"
    assert main(["sim", str(CONFIGS / "paper_sec5_1_ismc.toml"), "--compare", "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "== anneftcs" in out and "== ismc" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 40_000


def test_sim_of_two_configs_overlays_them(tmp_path, capsys):
    png = tmp_path / "two.png"
    args = [
        "sim",
        str(CONFIGS / "paper_sec5_2.toml"),
        str(CONFIGS / "paper_sec5_1_ismc.toml"),
        "--plot",
        str(png),
    ]
    assert main(args) == 0
    assert png.stat().st_size > 40_000


def test_sim_exits_1_when_a_criterion_fails(tmp_path, capsys):
    text = (CONFIGS / "paper_sec5_2.toml").read_text().replace("max = 0.08", "max = 0.0001")
    path = tmp_path / "strict.toml"
    path.write_text(text)
    assert main(["sim", str(path)]) == 1
    out = capsys.readouterr().out
    assert "FAIL  rms_y" in out
    assert "6 criteria: 6 judged, 5 passed, 1 failed, 0 not judged" in out.splitlines()
