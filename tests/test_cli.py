"""The command line: the main job renders the tabletop and writes the overlay; errors are one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from geoprop_fk.cli import main


def test_demo_writes_the_overlay(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import cv2

    out = tmp_path / "overlay.png"
    assert main(["demo", "--n", "3", "--size", "96", "--steps", "5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "robot panda" in text and text.count("pixel = (") == 3 and f"wrote {out}" in text
    img = cv2.imread(str(out))[..., ::-1]  # RGB
    assert img.shape == (192, 192, 3)  # 96 px drawn at scale 2
    red = (img[..., 0] > 200) & (img[..., 1] < 60) & (img[..., 2] < 60)
    orange = (img[..., 0] > 230) & (np.abs(img[..., 1].astype(int) - 140) < 20) & (img[..., 2] < 30)
    assert red.sum() > 3 and orange.sum() > 10


def test_collect_and_overlay_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "collect",
                "--task",
                "press_button",
                "--n",
                "1",
                "--size",
                "16",
                "--out",
                str(tmp_path / "d.zarr"),
                "--quiet",
            ]
        )
        == 0
    )
    assert "1 demos" in capsys.readouterr().out
    assert main(["overlay", "--task", "push_puck", "--size", "64", "--out", str(tmp_path / "o.png")]) == 0
    assert (tmp_path / "o.png").stat().st_size > 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--camera", "missing.json"], "camera file not found: missing.json"),
        (["collect", "--task", "stack", "--out", "x.zarr"], "unknown tabletop task 'stack'; known tasks"),
    ],
)
def test_bad_input_is_one_clear_line(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
