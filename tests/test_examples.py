"""Every script in examples/ runs as written from the repo root, and its training loss goes down."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
LOSS_LINE = re.compile(r"^\[(?P<name>[^\]]+)\] step\s+(?P<step>\d+) loss (?P<loss>[-+0-9.eE]+|nan|inf)$", re.M)


def losses_by_policy(output: str) -> dict[str, list[tuple[int, float]]]:
    """'[name] step N loss X' lines -> {name: [(step, loss), ...]} in printed order."""
    out: dict[str, list[tuple[int, float]]] = {}
    for m in LOSS_LINE.finditer(output):
        out.setdefault(m["name"], []).append((int(m["step"]), float(m["loss"])))
    return out


def assert_losses_decrease(script: str, output: str) -> None:
    """Every policy of the script printed >= 2 losses and its last one is below its first."""
    losses = losses_by_policy(output)
    assert losses, f"{script} printed no '[name] step N loss X' lines:\n{output[-2000:]}"
    for name, series in losses.items():
        assert len(series) >= 2, f"{script} [{name}]: only one loss printed: {series}"
        (first_step, first), (last_step, last) = series[0], series[-1]
        assert last_step > first_step, f"{script} [{name}]: steps not increasing: {series}"
        assert last == last and last < first, f"{script} [{name}]: loss did not decrease: {series}"


def test_loss_lines_are_parsed() -> None:
    text = "[a] step   0 loss 1.5\n[b] step 0 loss 2.0\n[a] step  39 loss 0.25\nother line\n"
    assert losses_by_policy(text) == {"a": [(0, 1.5), (39, 0.25)], "b": [(0, 2.0)]}


@pytest.mark.parametrize(
    "output",
    [
        "no losses here\n",
        "[a] step 0 loss 1.0\n",
        "[a] step 0 loss 1.0\n[a] step 9 loss 1.5\n",
        "[a] step 0 loss 1.0\n[a] step 9 loss nan\n",
    ],
    ids=["none", "single", "increasing", "nan"],
)
def test_loss_check_refuses_bad_output(output: str) -> None:
    with pytest.raises(AssertionError):
        assert_losses_decrease("x.py", output)


def test_there_are_examples() -> None:
    assert EXAMPLES, f"no scripts in {ROOT / 'examples'}"


@pytest.mark.slow
@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
def test_example_runs_and_loss_decreases(script: Path) -> None:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(
        [sys.executable, str(script.relative_to(ROOT))],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, (
        f"{script.name} exited with {proc.returncode}:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    )
    assert_losses_decrease(script.name, proc.stdout)
