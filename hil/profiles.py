"""E2E profiles: the frame layouts the bridge can speak, each described by one DBC file.

A profile is chosen by ``[hil] e2e_profile``; both nodes of a loop must use the same one
(a frame of the other profile fails its CRC). This module knows only names and files, so
that reading a scenario does not need cantools; ``hil.codec`` reads the files.

* ``crc8`` (default): ``configs/hil.dbc``, CRC-8 SAE J1850 in byte 0, as AUTOSAR E2E
  profile 1; value signals of 24 and 16 bits.
* ``crc16``: ``configs/hil_crc16.dbc``, CRC-16/CCITT-FALSE in bytes 0-1 (the CRC of AUTOSAR
  E2E profile 5), which a random frame passes 256 times less often; value signals of 20, 16
  and 14 bits.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Final

# The one place DBC files are looked up. Next to the package, as the source tree (and an
# editable install) has them; a wheel must ship configs/ there too.
_CONFIGS: Final = Path(__file__).resolve().parent.parent / "configs"

PROFILES: Final[Mapping[str, Path]] = MappingProxyType(
    {"crc8": _CONFIGS / "hil.dbc", "crc16": _CONFIGS / "hil_crc16.dbc"}
)
"""Profile name -> the DBC file that defines its frame layout."""

DEFAULT_PROFILE: Final = "crc8"
