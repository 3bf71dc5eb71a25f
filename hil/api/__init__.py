"""The Python API of ``hil``: scenarios, runs, their figures and assertions.

The stable names are exported from ``hil`` itself (``hil.Scenario``, ``hil.run``, ...)::

    import hil

    sc = hil.Scenario.load("paper_sec5_2").with_(**{"controller.anneftcs.k": 20})
    r = hil.run(sc, bus="virtual", lockstep=True, log="k20.mcap")
    assert r.passed, r.criteria
    assert r.settles(within=1.5, band=0.05, after=10.0)
    assert r.max_abs("y", 8, 10) <= 0.05
    assert r.never("SAFE")
"""

from hil.api.core import CriteriaCounts, CriterionOutcome, Replay, Run, execute, link_spec, replay, run, sim
from hil.api.scenario import Scenario
from hil.api.trace import Check, Figure, RunTrace
from hil.errors import BusDown, ConfigError, UserError

__all__ = [
    "BusDown",
    "Check",
    "ConfigError",
    "CriteriaCounts",
    "CriterionOutcome",
    "Figure",
    "Replay",
    "Run",
    "RunTrace",
    "Scenario",
    "UserError",
    "execute",
    "link_spec",
    "replay",
    "run",
    "sim",
]
