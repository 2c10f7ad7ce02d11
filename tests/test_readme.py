"""README.md stays true: its Python blocks and its ``geoprop-fk`` commands run as written.

The Python blocks run in order as one session (a block may use names from the blocks above it),
in a subprocess; the ``geoprop-fk`` command lines of the bash blocks run in order. Both run in a
temporary folder that links the repo's read-only inputs (``.venv``, ``robots/``) and holds a copy
of ``calib/``, so nothing is written into the checkout.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"

#: Set-up lines of the README that this test does not run: they ARE the set-up that made the
#: environment this test runs in (venv, pip, Debian packages), and CI runs ``make test`` itself;
#: ``make demo``'s main job is run below as ``geoprop-fk demo``.
SETUP_LINES = ("make demo", "make test")

#: README lines that another test runs (at a tiny size): the SO-101 LeRobot script takes ~15 min
#: at its default size; tests/test_so101_lerobot.py runs it end to end.
COVERED_ELSEWHERE = ("bash examples/so101_lerobot.sh", "bash examples/so101_lerobot.sh --wrist")

#: Prefixes of the command lines that are executed.
COMMAND_PREFIXES = (".venv/bin/geoprop-fk", "geoprop-fk", ".venv/bin/lerobot-train")

#: Linked into the command folder (read only); ``calib/`` is copied because commands write there.
LINKED_INPUTS = (".venv", "robots")
COPIED_INPUTS = ("calib",)

_FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```[ \t]*$", re.S | re.M)


@dataclass(frozen=True)
class Block:
    """A fenced code block: its language, text and the README line of its first code line."""

    lang: str
    code: str
    line: int


def readme_blocks(text: str, lang: str) -> list[Block]:
    """Fenced blocks of ``lang`` in document order."""
    return [
        Block(m.group(1), m.group(2), text.count("\n", 0, m.start(2)) + 1)
        for m in _FENCE.finditer(text)
        if m.group(1) == lang
    ]


def shell_commands(block: Block) -> list[tuple[int, str]]:
    """(README line, command) per command of a bash block; a trailing backslash continues a line.

    Blank lines and whole-line comments are dropped; a trailing comment stays (bash ignores it).
    """
    commands: list[tuple[int, str]] = []
    pending, start = "", 0
    for offset, raw in enumerate(block.code.splitlines()):
        line = raw.strip()
        if not pending:
            if not line or line.startswith("#"):
                continue
            start = block.line + offset
        if line.endswith("\\"):
            pending += line[:-1].rstrip() + " "
            continue
        commands.append((start, pending + line))
        pending = ""
    if pending:
        commands.append((start, pending.rstrip()))
    return commands


def written_paths(command: str) -> list[str]:
    """Relative paths that a command says it writes (``--out X``, ``--png X``)."""
    return re.findall(r"--(?:out|png)[ =](\S+)", _strip_comment(command))


def _strip_comment(command: str) -> str:
    return command.split("#", 1)[0].strip()


def _env() -> dict[str, str]:
    env = dict(os.environ, HF_HUB_OFFLINE="1", HF_DATASETS_OFFLINE="1", MUJOCO_GL="egl", WANDB_MODE="disabled")
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def _tail(text: str, n: int = 4000) -> str:
    return text if len(text) <= n else "..." + text[-n:]


# The runner executes each block with its README line numbers, so a traceback points into README.md.
_RUNNER = """
import json, sys, traceback
blocks = json.loads(sys.argv[1])
session = {"__name__": "__main__"}
for number, (line, code) in enumerate(blocks, 1):
    try:
        exec(compile("\\n" * (line - 1) + code, "README.md", "exec"), session)
    except BaseException:
        traceback.print_exc()
        print(f"README python block {number} (README.md line {line}) failed", file=sys.stderr)
        sys.exit(1)
"""


def test_shell_commands_join_continuations() -> None:
    block = Block("bash", "# comment\na --x 1 \\\n    --y 2   # note\n\nb\n", 10)
    assert shell_commands(block) == [(11, "a --x 1 --y 2   # note"), (14, "b")]


def test_written_paths() -> None:
    assert written_paths("x --out a/b.zarr --png c.png  # --out not/this") == ["a/b.zarr", "c.png"]


def _command_folder(tmp_path: Path) -> Path:
    """A folder with the repo's read-only inputs linked and ``calib/`` copied: README code run
    there reads what it would read in the checkout and writes only there."""
    for name in LINKED_INPUTS:
        (tmp_path / name).symlink_to(REPO / name)
    for name in COPIED_INPUTS:
        shutil.copytree(REPO / name, tmp_path / name)
    return tmp_path


def test_readme_python_blocks_run(tmp_path: Path) -> None:
    blocks = readme_blocks(README.read_text(), "python")
    assert blocks, "README.md has no ```python blocks"
    payload = json.dumps([(b.line, b.code) for b in blocks])
    folder = _command_folder(tmp_path)
    result = subprocess.run(
        [sys.executable, "-c", _RUNNER, payload],
        cwd=folder,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    if result.returncode != 0:
        pytest.fail(f"README.md python blocks failed:\n{_tail(result.stderr)}", pytrace=False)
    assert (folder / "outputs").is_dir()  # what the blocks write landed here, not in the checkout


@pytest.mark.slow
def test_readme_commands_run(tmp_path: Path) -> None:
    commands = [c for b in readme_blocks(README.read_text(), "bash") for c in shell_commands(b)]
    unknown = [
        (n, c)
        for n, c in commands
        if not c.startswith(COMMAND_PREFIXES) and _strip_comment(c) not in SETUP_LINES + COVERED_ELSEWHERE
    ]
    assert not unknown, f"README bash lines this test neither runs nor lists as set-up: {unknown}"
    runnable = [(n, c) for n, c in commands if c.startswith(COMMAND_PREFIXES)]
    assert runnable, "README.md has no geoprop-fk commands"
    _command_folder(tmp_path)
    for line, command in runnable:
        result = subprocess.run(
            ["bash", "-c", command],
            cwd=tmp_path,
            env=_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            timeout=300,
        )
        if result.returncode != 0:
            pytest.fail(
                f"README.md line {line}: `{command}` exited {result.returncode}:\n{_tail(result.stdout)}",
                pytrace=False,
            )
        missing = [path for path in written_paths(command) if not (tmp_path / path).exists()]
        assert not missing, f"README.md line {line}: `{command}` did not write {missing} (in {tmp_path})"
