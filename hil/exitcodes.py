"""Exit codes of the ``hil`` commands, and the one rule that turns criteria into a code.

A run whose criteria were all skipped (not judged) checked nothing; CI must not read that
as a pass, so it has a code of its own unless the caller says skipping is fine
(``--allow-skip``). A skipped criterion is neither passed nor failed: the code follows the
judged ones (``hil.scenario.criteria.CriteriaCounts``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the CLI imports this module first thing: keep it free of numpy
    from hil.scenario.criteria import CriterionResult

OK = 0
FAILED = 1  # a criterion failed, or the plant emulator did (hil test: or a scenario's run)
USAGE = 2  # usage, configuration or bus error: one line on stderr
ALL_SKIPPED = 3  # every criterion was skipped: nothing was checked
BUS_DOWN = 4  # the bus went down mid-run and did not come back within [hil] bus_down_timeout
INTERRUPTED = 130  # SIGINT/SIGTERM, after the safe command

EPILOG = (
    "Exit codes: 0 pass, 1 a criterion failed (or the plant emulator did; in hil test, or a "
    "scenario's run), 2 usage, configuration or bus error, 3 every criterion was skipped (nothing "
    "was checked; --allow-skip makes it 0), 4 the bus went down and stayed down longer than [hil] "
    "bus_down_timeout (summary and log still written), 130 interrupted."
)


def criteria_exit_code(results: Sequence[CriterionResult], allow_skip: bool = False) -> int:
    """1 when a judged one fails; 3 when there are criteria and none was judged (unless
    ``allow_skip``); else 0.

    No criteria at all is 0: the callers print a notice, as a scenario without criteria is a
    plain run, not a test that skipped.
    """
    if any(r.failed for r in results):
        return FAILED
    if results and not any(r.judged for r in results) and not allow_skip:
        return ALL_SKIPPED
    return OK


def no_criteria_notice(scenario: object, controller: str) -> str:
    return f"hil: notice: {scenario}: no [[criteria]] for {controller}: nothing was checked"


def all_skipped_notice() -> str:
    return "hil: every criterion was skipped, nothing was checked: exit 3 (--allow-skip makes it 0)"
