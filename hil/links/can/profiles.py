"""E2E profiles: the frame layouts the bridge can speak, each described by one DBC file.

A profile is chosen by ``[hil] e2e_profile``; both nodes of a loop must use the same one
(a frame of the other profile fails its CRC). This module knows only names and files, so
that reading a scenario does not need cantools; ``hil.links.can.codec`` reads the files. It also
knows where they are: ``CONFIGS_DIR``, the package data that holds the built-in scenarios too.

* ``crc8`` (default): ``hil/configs/hil.dbc``, CRC-8 SAE J1850 in byte 0, as AUTOSAR E2E
  profile 1; value signals of 24 and 16 bits.
* ``crc16``: ``hil/configs/hil_crc16.dbc``, CRC-16/CCITT-FALSE in bytes 0-1 (the CRC of AUTOSAR
  E2E profile 5), which a random frame passes 256 times less often; value signals of 20, 16
  and 14 bits.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Final


def _configs_dir() -> Path:
    """``hil/configs``, package data: the same directory in a wheel, an editable install and a
    checkout on ``PYTHONPATH`` (whose top-level ``configs`` is a symlink to it)."""
    found = resources.files("hil") / "configs"
    # A real directory, not just a Traversable: cantools opens the DBC by name, and the plant
    # child process re-reads a built-in scenario by its path. pip never installs into a zip.
    if not isinstance(found, Path) or not found.is_dir():
        raise ImportError(f"hil: the package data directory hil/configs is missing ({found})")
    return found.resolve()


CONFIGS_DIR: Final[Path] = _configs_dir()
"""The one place the DBC files and the built-in scenarios are looked up."""

PROFILES: Final[Mapping[str, Path]] = MappingProxyType(
    {"crc8": CONFIGS_DIR / "hil.dbc", "crc16": CONFIGS_DIR / "hil_crc16.dbc"}
)
"""Profile name -> the DBC file that defines its frame layout."""

DEFAULT_PROFILE: Final = "crc8"
