"""A plain install: package data, built-in scenarios by name, models next to their scenario.

The wheel test builds the wheel from a copy of the checkout (a build inside it would leave a
``build/`` whose stale files a later wheel would ship) and installs it with ``--no-deps
--force-reinstall`` into a fresh virtual environment made with ``--system-site-packages``:
numpy, matplotlib and the rest come from this interpreter instead of being downloaded again,
while ``hil`` itself, found first in the venv's own site-packages, is the wheel's (the test
checks where it was imported from). Every command runs without ``PYTHONPATH`` from a
directory outside the checkout. ``.ci/run`` does the same in a venv without system packages.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import NamedTuple

import pytest

from hil.cli import main
from hil.errors import ConfigError
from hil.links.can.profiles import CONFIGS_DIR, PROFILES
from hil.scenario.config import builtin_scenarios, load_scenario, scenario_description
from tests.conftest import CONFIGS, ROOT
from tests.netns_guard import require_private_netns

BUILTIN = ("paper_sec5_1_ismc", "paper_sec5_2", "tuned_sec5_2")
PACKAGE_DATA = {"hil.dbc", "hil_crc16.dbc", "paper_sec5_1_ismc.toml", "paper_sec5_2.toml", "tuned_sec5_2.toml"}
# Not part of the package: caches, build output, logs of earlier runs.
# *.so: the wheel's native plant is built from its C source, not copied from an editable build.
_NOT_SOURCE = shutil.ignore_patterns(
    "*.so", ".git", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis", "runs"
)


def _without_pythonpath() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def _check(*cmd: str | Path) -> None:
    subprocess.run([str(c) for c in cmd], check=True, capture_output=True, text=True, timeout=300)


class Install(NamedTuple):
    wheel: Path
    venv: Path
    elsewhere: Path  # an empty directory outside the checkout, to run from

    def hil(self, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
        """``hil ARGS`` of the venv, without ``PYTHONPATH``, from ``elsewhere`` unless told."""
        return subprocess.run(
            [str(self.venv / "bin" / "hil"), *args],
            capture_output=True,
            text=True,
            cwd=cwd or self.elsewhere,
            env=_without_pythonpath(),
            timeout=120,
        )


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Install:
    """A fresh venv holding the wheel built from (a copy of) this checkout."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    shutil.copytree(ROOT, src, symlinks=True, ignore=_NOT_SOURCE)
    # No build isolation: the suite's private network namespace has no network to fetch
    # setuptools with; this interpreter's (the [test] extra's) builds the wheel.
    _check(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", tmp, src)
    (wheel,) = tmp.glob("hil-*.whl")
    venv = tmp / "venv"
    _check(sys.executable, "-m", "venv", "--system-site-packages", venv)
    _check(venv / "bin" / "pip", "install", "-q", "--no-deps", "--force-reinstall", wheel)
    (tmp / "elsewhere").mkdir()
    return Install(wheel, venv, tmp / "elsewhere")


def test_wheel_ships_the_dbcs_and_the_paper_scenarios_and_reads_them_from_site_packages(installed):
    names = zipfile.ZipFile(installed.wheel).namelist()
    assert {Path(n).name for n in names if n.startswith("hil/configs/")} == PACKAGE_DATA
    probe = "import hil, hil.links.can.profiles as p; print(hil.__file__); print(*p.PROFILES.values(), sep='\\n')"
    out = subprocess.run(
        [str(installed.venv / "bin" / "python"), "-c", probe],
        capture_output=True,
        text=True,
        check=True,
        cwd=installed.elsewhere,
        env=_without_pythonpath(),
    ).stdout.split()
    assert len(out) == 3 and all(Path(p).is_relative_to(installed.venv.resolve()) for p in out)
    assert all("/site-packages/hil/" in p for p in out) and all(Path(p).is_file() for p in out)


def test_installed_hil_runs_the_builtin_sec5_2_by_name_from_outside_the_checkout(installed):
    done = installed.hil("run", "paper_sec5_2", "--bus", "virtual", "--lockstep", "--no-log")
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("PASS") == 6 and "FAIL" not in done.stdout


def test_installed_hil_scenarios_lists_every_builtin_scenario_in_site_packages(installed):
    done = installed.hil("scenarios")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert [line.split()[0] for line in lines[::2]] == list(BUILTIN)
    assert all(Path(line.strip()).is_file() and "/site-packages/hil/" in line for line in lines[1::2])


def test_installed_hil_still_runs_configs_path_from_the_checkout_and_refuses_it_elsewhere(installed):
    args = ("run", "configs/paper_sec5_2.toml", "--bus", "virtual", "--lockstep", "--no-log")
    done = installed.hil(*args, cwd=ROOT)
    assert done.returncode == 0 and done.stdout.count("PASS") == 6, done.stderr
    done = installed.hil(*args)
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        "hil: error: configs/paper_sec5_2.toml: cannot read file (No such file or directory); "
        "built-in scenarios: paper_sec5_1_ismc, paper_sec5_2, tuned_sec5_2 (hil scenarios)"
    ]


def test_top_level_configs_is_a_relative_symlink_to_the_package_data():
    assert os.readlink(ROOT / "configs") == "hil/configs"
    assert CONFIGS.resolve() == CONFIGS_DIR == ROOT / "hil" / "configs"
    assert {p.name for p in CONFIGS_DIR.iterdir() if p.is_file()} == PACKAGE_DATA
    assert set(PROFILES.values()) == {CONFIGS_DIR / "hil.dbc", CONFIGS_DIR / "hil_crc16.dbc"}


def test_builtin_scenarios_are_the_paper_s_two_and_the_tuned_design_with_their_first_comment_line():
    found = builtin_scenarios()
    assert found == {name: CONFIGS_DIR / f"{name}.toml" for name in BUILTIN}
    assert (
        scenario_description(found["paper_sec5_2"])
        == "Paper Sec. 5.2: ANNEFTCS on system (21) with fault (22)."
    )


@pytest.mark.parametrize("name", ["paper_sec5_2", "paper_sec5_2.toml"])
def test_a_builtin_name_with_or_without_toml_loads_the_packaged_file(tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    sc = load_scenario(name)
    assert sc.path == CONFIGS_DIR / "paper_sec5_2.toml" and sc.duration == 30.0


def test_an_existing_file_wins_over_the_builtin_of_that_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("paper_sec5_2.toml").write_text(
        (CONFIGS / "paper_sec5_2.toml").read_text().replace("duration = 30.0", "duration = 5.0")
    )
    sc = load_scenario("paper_sec5_2.toml")
    assert sc.path == Path("paper_sec5_2.toml") and sc.duration == 5.0


def test_a_path_with_a_directory_is_never_taken_for_a_builtin_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=r"^configs/paper_sec5_2.toml: cannot read file"):
        load_scenario("configs/paper_sec5_2.toml")


def test_neither_file_nor_builtin_gives_one_line_error_listing_the_builtin_names(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    assert main(["sim", "nosuch"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "hil: error: nosuch: cannot read file (No such file or directory); "
        "built-in scenarios: paper_sec5_1_ismc, paper_sec5_2, tuned_sec5_2 (hil scenarios)"
    ]


@pytest.mark.parametrize("command", ["run", "control", "plant", "test"])
def test_every_bus_command_takes_a_builtin_name(tmp_path, monkeypatch, capsys, command):
    # The scenario loads, so the run stops only at the missing interface, which comes later.
    monkeypatch.chdir(tmp_path)
    assert main([command, "paper_sec5_2", "--bus", "socketcan:vcan7"]) == 2
    (err,) = capsys.readouterr().err.splitlines()
    assert err.startswith("hil: error:") and "vcan7" in err and "cannot read" not in err


def test_hil_test_runs_a_builtin_given_by_both_its_names_once(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = [
        "test",
        "paper_sec5_2",
        "paper_sec5_2.toml",
        "--bus",
        "virtual",
        "--duration",
        "1",
        "--allow-skip",
    ]
    assert main(argv) == 0
    assert "1 scenario(s)" in capsys.readouterr().out


def test_hil_scenarios_prints_name_description_and_path_and_exits_0(capsys):
    assert main(["scenarios"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "paper_sec5_1_ismc  Paper Sec. 5.1: the integral SMC of Yang et al. (2013) on system (17) with fault (18).",
        f"                   {CONFIGS_DIR / 'paper_sec5_1_ismc.toml'}",
        "paper_sec5_2       Paper Sec. 5.2: ANNEFTCS on system (21) with fault (22).",
        f"                   {CONFIGS_DIR / 'paper_sec5_2.toml'}",
        "tuned_sec5_2       A tuned ANNEFTCS design for Sec. 5.2 (system 21, fault 22), found by a study.",
        f"                   {CONFIGS_DIR / 'tuned_sec5_2.toml'}",
    ]


# A user's model in the scenario's directory (the module name is this test's own, so that
# no other test's import of a module of that name interferes).
NEIGHBOUR = "hil_test_neighbour_plant"
PLANT_SOURCE = (ROOT / "tests" / "custom_plant.py").read_text()


def _scenario_with_model(directory: Path, plant: str) -> Path:
    directory.mkdir(exist_ok=True)
    text = (CONFIGS / "paper_sec5_2.toml").read_text()
    assert 'model = "system21"' in text
    path = directory / "mine.toml"
    path.write_text(text.replace('model = "system21"', plant, 1))
    return path


@pytest.fixture
def neighbour(tmp_path):
    """A scenario directory holding the user's model module; unimported again afterwards."""
    (tmp_path / "scen").mkdir()
    (tmp_path / "scen" / f"{NEIGHBOUR}.py").write_text(PLANT_SOURCE)
    yield tmp_path / "scen"
    sys.modules.pop(NEIGHBOUR, None)


@pytest.mark.parametrize(
    "plant", [f'model = "{NEIGHBOUR}:MODEL"', f'g = "{NEIGHBOUR}:G"\nq = "{NEIGHBOUR}:Q"']
)
def test_model_next_to_the_scenario_imports_without_pythonpath_and_leaves_sys_path(neighbour, plant):
    path_before = list(sys.path)
    sc = load_scenario(_scenario_with_model(neighbour, plant))
    assert sc.model.G(1.0, 1.0) == -6.0 and sc.model.Q(0.0, 0.0) == 2.0
    assert sys.path == path_before


def test_missing_import_inside_the_neighbour_names_that_module_not_the_neighbour(neighbour):
    (neighbour / f"{NEIGHBOUR}.py").write_text(PLANT_SOURCE + "\nimport no_such_dependency_of_the_model\n")
    path = _scenario_with_model(neighbour, f'model = "{NEIGHBOUR}:MODEL"')
    with pytest.raises(ConfigError, match="no_such_dependency_of_the_model") as err:
        load_scenario(path)
    assert str(err.value).startswith(f"{path}: [plant] model: cannot import module '{NEIGHBOUR}'")


def test_plant_child_process_finds_the_model_next_to_the_scenario_too(neighbour, tmp_path):
    # udp: the plant emulator is a child process, which re-reads the scenario by its path.
    require_private_netns()
    path = _scenario_with_model(neighbour, f'model = "{NEIGHBOUR}:MODEL"')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "hil",
            "run",
            str(path),
            *("--bus", "udp", "--lockstep", "--duration", "1"),
            "--no-log",
            "--allow-skip",
        ],
        capture_output=True,
        text=True,
        cwd=elsewhere,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),  # the checkout only, not the scenario's directory
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "cycles: 100 run" in done.stdout and "plant: 100 steps" in done.stderr


def test_the_wheel_ships_the_native_plant_built_from_its_c_source_and_the_installed_hil_uses_it(installed):
    # setup.py builds hil/sim/_native.c where a compiler is found (optional: without one the
    # wheel is pure Python, and tests/test_native_plant.py says so by skipping).
    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("the native plant is not built (no C compiler at install)")
    names = zipfile.ZipFile(installed.wheel).namelist()
    assert [n for n in names if n.startswith("hil/sim/_native") and n.endswith(".so")]
    probe = "import hil.sim.plant as p, hil.sim._native as n; print(p.native_available(), n.__file__)"
    out = subprocess.run(
        [str(installed.venv / "bin" / "python"), "-c", probe],
        capture_output=True, text=True, check=True, cwd=installed.elsewhere, env=_without_pythonpath(),
    ).stdout.split()  # fmt: skip
    assert out[0] == "True" and "/site-packages/hil/sim/_native" in out[1]
