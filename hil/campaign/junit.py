"""JUnit XML of a ``hil test`` suite, in the layout GitLab, Jenkins and GitHub reporters read.

::

    <testsuites name="hil test" tests= failures= errors= skipped= time=>
      <testsuite name=SCENARIO_FILE tests= failures= errors= skipped= time=>
        <properties>  bus, controller, duration
        <testcase classname=SCENARIO_STEM name=CRITERION time=>     one per criterion
          <failure message="measured X, limit <= Y" type="criterion">  |  <skipped message=REASON/>
        <testcase classname=SCENARIO_STEM name="run">               only for a run that failed
          <error message=WHY type=EXCEPTION>traceback, if any</error>
        <system-out>the run's printed summary</system-out>
"""

from __future__ import annotations

import os
import re
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from contextlib import suppress
from pathlib import Path

from hil.campaign.suite import ScenarioRun
from hil.errors import UserError

# Characters XML 1.0 cannot hold at all, not even escaped (e.g. NUL in an exception's text).
_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def _text(s: str) -> str:
    return _NOT_XML.sub("\ufffd", s)


def _seconds(s: float) -> str:
    return f"{s:.3f}"


def _suite(run: ScenarioRun, bus: str, duration: float | None) -> ET.Element:
    c = run.counts()
    cases = len(run.results) + c["errors"]
    suite = ET.Element(
        "testsuite",
        name=_text(run.name),
        tests=str(cases),
        failures=str(c["failed"]),
        errors=str(c["errors"]),
        skipped=str(c["skipped"]),
        time=_seconds(run.seconds),
    )
    props = ET.SubElement(suite, "properties")
    sc = run.scenario
    for name, value in (
        ("bus", bus),
        ("controller", sc.controller),
        ("duration", f"{duration if duration is not None else sc.duration:g}"),
    ):
        ET.SubElement(props, "property", name=name, value=_text(value))
    # A criterion has no time of its own: the run's is shared so that the sums match the suite's.
    each = _seconds(run.seconds / cases) if cases else _seconds(0.0)
    stem = _text(sc.path.stem)
    for r in run.results:
        case = ET.SubElement(suite, "testcase", classname=stem, name=_text(r.criterion.describe()), time=each)
        if r.skipped:
            ET.SubElement(case, "skipped", message=r.reason)
        elif not r.passed:
            failure = ET.SubElement(case, "failure", message=r.message(), type="criterion")
            failure.text = f"{r.criterion.subject()}: {r.message()}"
    if run.error is not None:
        case = ET.SubElement(suite, "testcase", classname=stem, name="run", time=each)
        error = ET.SubElement(case, "error", message=_text(run.error), type=run.error_type)
        error.text = _text(run.error_detail or run.error)
    ET.SubElement(suite, "system-out").text = _text(run.summary)
    return suite


def junit_tree(runs: Sequence[ScenarioRun], bus: str, duration: float | None = None) -> ET.Element:
    suites = [_suite(r, bus, duration) for r in runs]
    root = ET.Element("testsuites", name="hil test")
    for key in ("tests", "failures", "errors", "skipped"):
        root.set(key, str(sum(int(s.get(key, "0")) for s in suites)))
    root.set("time", _seconds(sum(r.seconds for r in runs)))
    root.extend(suites)
    return root


def check_writable(path: Path) -> None:
    """Refuse, before any run, a report path that could not be written at the end."""
    if path.is_dir():
        raise UserError(f"--junit {path}: is a directory, expected a file name")
    if not path.parent.is_dir():
        raise UserError(f"--junit {path}: no such directory '{path.parent}'")


def write_junit(runs: Sequence[ScenarioRun], path: Path, bus: str, duration: float | None = None) -> None:
    """Write the report atomically: a CI job never picks up half a file."""
    root = junit_tree(runs, bus, duration)
    ET.indent(root)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            ET.ElementTree(root).write(fh, encoding="utf-8", xml_declaration=True)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would hide it from an uploader running as another user
        os.replace(tmp, path)
    except BaseException:
        with suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
