"""Watch a run live: a Foxglove WebSocket server with the log's channels (``hil ... --live``).

* ``server.py``: ``--live [HOST:]PORT`` parsed, the Foxglove SDK's server started (read-only:
  no capabilities), one channel per topic of the MCAP log with the recorder's own schemas.
* ``health.py``: the ``/hil/health`` figures (mode, cycles, overruns, SAFE cycles, frames by
  reason, lateness and state age over the last second).
* ``status.py``: the one status line on a terminal during real-time runs.
* ``session.py``: what joins them to a run: hooks that only append to a bounded queue, one
  publisher thread that shapes records exactly as the recorder does, publishes and feeds the
  health channel to the log.
* ``layout.py`` and ``hil-layout.json``: the Foxglove/Lichtblick layout shipped with hil.

The loop comes first: a hook costs an append; a full queue drops (counted in the health
channel), a slow client's own backlog is bounded by the server, and a server that fails
mid-run is an event, never a failed run.
"""

from typing import Final

DEFAULT_HOST: Final = "127.0.0.1"
DEFAULT_PORT: Final = 8765
DEFAULT: Final = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
"""Where ``--live`` serves without an address. Here, not in ``server.py``, so that building
the command line (``--help`` names it) does not load the recorder and mcap."""
