"""The main job (``geoprop-fk demo``) runs and reports bad input in one line."""

from __future__ import annotations

import pytest

from geoprop_fk.cli import main


def test_demo_prints_poses_and_pixels(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--n", "3"]) == 0
    out = capsys.readouterr().out
    assert "robot panda" in out
    assert out.count("pixel = (") == 3


def test_demo_bad_camera_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["demo", "--camera", "missing.json"]) == 2
    err = capsys.readouterr().err
    assert "camera file not found: missing.json" in err and "Traceback" not in err
