from __future__ import annotations

from pathlib import Path

import pytest

from hil.scenario.config import Scenario, load_scenario

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="session")
def sec52() -> Scenario:
    return load_scenario(CONFIGS / "paper_sec5_2.toml")


@pytest.fixture(scope="session")
def sec51() -> Scenario:
    return load_scenario(CONFIGS / "paper_sec5_1_ismc.toml")
