"""udp_multicast may only be used in a private loopback-only network namespace."""

from __future__ import annotations

import os

import pytest

from hil.links.can.bus import in_private_netns


def require_private_netns() -> None:
    """Refuse to run a udp test outside ``tests/netns.sh``: a failure in CI, a skip elsewhere."""
    if in_private_netns():
        return
    msg = "udp multicast test refused: not in a private loopback-only namespace; run under tests/netns.sh"
    if os.environ.get("CI"):
        pytest.fail(msg)
    pytest.skip(msg)
