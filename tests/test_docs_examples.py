"""The documentation's shell examples run as written, the site builds strictly, the README is a
front page.

Convention (docs/development.md, "Runnable examples in the documentation"): a fenced block
with the info string ``console`` is run; its lines starting with ``$ `` are commands (a line
ending in ``\\`` continues on the next, a leading ``> `` there dropped), every other line is
sample output and is not checked. A command's trailing ``# exit N`` comment is the exit code
it must give (default 0). Blocks of any other kind (``sh``, ``toml``, plain) are never run.
Each block runs in its own fresh temporary directory, in bash with ``set -e``, with ``configs``
linked to the checkout's ``configs/``.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})[ \t]*(?P<info>[^`\s]*)")
EXPECT = re.compile(r"#\s*exit\s+(?P<code>\d+)\s*$")
SETUP_COMMANDS = (
    "pip install -e . && hil run configs/paper_sec5_2.toml",
    "pip install -e '.[test]' && tests/run-all.sh",
)
README_MAX_LINES = 300
BLOCK_TIMEOUT = 120  # s; all blocks together take well under a minute


@dataclass(frozen=True)
class Command:
    line: int  # 1-based line in the file
    text: str
    expect: int


@dataclass(frozen=True)
class Block:
    path: Path
    line: int  # the opening fence
    commands: tuple[Command, ...]

    @property
    def id(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def _fenced_blocks(path: Path) -> list[tuple[int, str, list[tuple[int, str]]]]:
    """(line of the opening fence, info string, [(line, text)]) of every fenced block."""
    blocks = []
    lines = path.read_text().splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, fence, indent = i + 1, m.group("fence"), len(m.group("indent"))
        body = []
        i += 1
        while i < len(lines):
            close = FENCE.match(lines[i])
            if close and close.group("fence")[0] == fence[0] and len(close.group("fence")) >= len(fence) \
                    and not lines[i].strip()[len(close.group("fence")):].strip():
                break
            text = lines[i]
            # the block's own indentation (a block inside a list item) is not part of it
            body.append((i + 1, text[indent:] if text[:indent].strip() == "" else text))
            i += 1
        blocks.append((start, m.group("info").lower(), body))
        i += 1
    return blocks


def _commands(body: list[tuple[int, str]]) -> tuple[Command, ...]:
    out: list[Command] = []
    pending: tuple[int, str] | None = None
    for lineno, text in body:
        if pending is not None:
            line, acc = pending
            text = text[2:] if text.startswith("> ") else text
            acc += "\n" + text
        elif text.startswith("$ "):
            line, acc = lineno, text[2:]
        else:
            continue  # sample output
        if acc.endswith("\\"):
            pending = (line, acc)
            continue
        pending = None
        m = EXPECT.search(acc)
        out.append(Command(line, acc, int(m.group("code")) if m else 0))
    if pending is not None:
        line, acc = pending
        out.append(Command(line, acc.rstrip("\\"), 0))
    return tuple(out)


def collect_blocks() -> list[Block]:
    found = []
    for path in DOC_FILES:
        for line, info, body in _fenced_blocks(path):
            if info != "console":
                continue
            commands = _commands(body)
            if commands:
                found.append(Block(path, line, commands))
    return found


BLOCKS = collect_blocks()


def _script(block: Block) -> str:
    """One bash script: the commands in order, in this shell (a ``cd`` or a variable carries on);
    stop at the first whose exit code is not the one written."""
    parts = ["set -e", "set -o pipefail"]
    for n, cmd in enumerate(block.commands):
        where = f"{block.path.relative_to(ROOT)}:{cmd.line}"
        echo = shlex.quote("+ " + cmd.text.splitlines()[0])
        fail = shlex.quote(f"{where}: command {n + 1} of the block exited ")
        parts += [
            f"printf '%s\\n' {echo} >&2",
            "rc=0",
            "{ " + cmd.text,
            "} || rc=$?",
            f'if [ "$rc" != {cmd.expect} ]; then printf \'%s%s, expected {cmd.expect}\\n\' {fail} "$rc" >&2; exit 99; fi',
        ]
    return "\n".join(parts) + "\n"


def _hil_env() -> dict[str, str]:
    env = dict(os.environ)
    # hil from this checkout even when it is not installed (the tests also run from a plain checkout)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    env["NO_MKDOCS_2_WARNING"] = "1"
    env.setdefault("MPLBACKEND", "Agg")
    return env


def test_examples_found():
    """The collection itself: README's tour is there, and the convention's parts are exercised."""
    ids = [b.id for b in BLOCKS]
    assert any(i.startswith("README.md:") for i in ids), ids
    assert any(c.expect != 0 for b in BLOCKS for c in b.commands), "no '# exit N' example left"
    assert all(b.commands for b in BLOCKS)


def test_collector_convention():
    text = "\n".join(
        [
            "```console",
            "$ echo one \\",
            "> two   # exit 0",
            "output line, ignored",
            "$ false  # exit 1",
            "```",
            "```sh",
            "$ not run",
            "```",
        ]
    )
    body = [(n + 2, t) for n, t in enumerate(text.splitlines()[1:5])]
    cmds = _commands(body)
    assert [c.text for c in cmds] == ["echo one \\\ntwo   # exit 0", "false  # exit 1"]
    assert [c.expect for c in cmds] == [0, 1]
    assert cmds[0].line == 2


@pytest.mark.timeout(BLOCK_TIMEOUT + 30)
@pytest.mark.parametrize("block", BLOCKS, ids=[b.id for b in BLOCKS])
def test_console_block(block: Block, tmp_path: Path):
    if shutil.which("hil") is None and any(c.text.startswith("hil ") for c in block.commands):
        pytest.fail("no 'hil' command on PATH: install the checkout (pip install -e '.[test]')")  # not a skip
    (tmp_path / "configs").symlink_to(ROOT / "configs", target_is_directory=True)
    try:
        proc = subprocess.run(
            ["bash", "-c", _script(block)],
            cwd=tmp_path,
            env=_hil_env(),
            capture_output=True,
            text=True,
            timeout=BLOCK_TIMEOUT,
        )
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"{block.id}: the block took more than {BLOCK_TIMEOUT} s\n{e.stderr or ''}")
    if proc.returncode != 0:
        pytest.fail(
            f"console block at {block.id} failed (exit {proc.returncode})\n"
            f"--- stdout (tail)\n{proc.stdout[-4000:]}\n--- stderr (tail)\n{proc.stderr[-4000:]}",
            pytrace=False,
        )


def test_mkdocs_build_strict(tmp_path: Path):
    import mkdocs  # noqa: F401 - the test extra's: missing, the test fails rather than skips
    import mkdocstrings  # noqa: F401

    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env=_hil_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "WARNING" not in out, out
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "api" / "index.html").is_file()


def test_readme_is_a_front_page():
    text = (ROOT / "README.md").read_text()
    n = len(text.splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines, at most {README_MAX_LINES}: move text to docs/"
    blocks = {tuple(t for _, t in body) for _, info, body in _fenced_blocks(ROOT / "README.md") if info == "sh"}
    for cmd in SETUP_COMMANDS:
        assert cmd in text, f"README.md lost the set-up command {cmd!r}"
        assert (cmd,) in blocks, f"{cmd!r} is not alone in a ```sh block of README.md"


def test_readme_links_to_every_page():
    text = (ROOT / "README.md").read_text()
    for page in sorted((ROOT / "docs").glob("*.md")):
        assert f"(docs/{page.name}" in text, f"README.md does not link docs/{page.name}"
