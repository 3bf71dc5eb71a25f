"""The versions and origin of a run, as the log's ``hil`` metadata record holds them."""

from __future__ import annotations

import platform
import socket
import subprocess
from collections.abc import Mapping
from importlib import metadata as _importlib_metadata
from pathlib import Path

import hil


def _version(dist: str) -> str:
    try:
        return _importlib_metadata.version(dist)
    except Exception:
        return "unknown"


def _git_commit() -> str:
    """HEAD of the source tree the ``hil`` package was imported from, else "unknown"."""
    pkg = Path(hil.__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--show-toplevel", "HEAD"],
            cwd=pkg,
            capture_output=True,
            text=True,
            timeout=2,
            check=True,
        ).stdout.split()
        top, commit = Path(out[0]), out[1]
        # An installed package may sit inside some unrelated repository: only trust a
        # repository whose hil/ is this very package.
        if (top / "hil" / "__init__.py").resolve() != Path(hil.__file__).resolve():
            return "unknown"
        return commit
    except Exception:
        return "unknown"


def run_metadata(extra: Mapping[str, object] | None = None) -> dict[str, str]:
    """Versions and origin of this run, for the recorder's ``metadata``; ``extra`` wins.

    Keys: ``hil_version, git_commit, python, numpy, python_can, mcap, host`` plus ``extra``
    (the caller adds seed, bus, controller ...). Every value is a string.
    """
    meta = {
        "hil_version": hil.__version__,
        "git_commit": _git_commit(),
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "python_can": _version("python-can"),
        "mcap": _version("mcap"),
        "host": socket.gethostname(),
    }
    meta.update({str(k): str(v) for k, v in (extra or {}).items()})
    return meta
