"""``geoprop-fk inspect DATASET``: keys, episodes, steps, cameras and how many joint values lie
outside the limits; a damaged dataset is one error line naming the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from geoprop_fk.cli import main
from geoprop_fk.data import EpisodeWriter
from geoprop_fk.kinematics import RobotModel


def write_store(path: Path, n_degrees_rows: int) -> tuple[Path, int]:
    """Two panda episodes at home; the last ``n_degrees_rows`` rows in degrees. Returns
    (path, joint values outside the limits)."""
    robot = RobotModel.from_spec("panda")
    q = np.repeat(robot.home().double().numpy()[None], 10, axis=0)
    if n_degrees_rows:
        q[-n_degrees_rows:] = np.rad2deg(q[-n_degrees_rows:])
    writer = EpisodeWriter(
        path,
        {
            "env": "tabletop",
            "task": "press_button",
            "robot": "panda",
            "joint_names": list(robot.joint_names),
            "cameras": {"front": {}, "side": {}},
            "image_size": [8, 8],
        },
    )
    for sl in (slice(0, 4), slice(4, 10)):
        writer.add_episode(
            {"qpos": q[sl], "action": q[sl], "img_front": np.ones((sl.stop - sl.start, 8, 8, 3), np.uint8)}
        )
    return writer.save(), int(robot.outside_limits(q).sum())


@pytest.mark.parametrize("n_degrees_rows", [0, 3])
def test_inspect_reports_the_dataset_and_the_values_outside_the_limits(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], n_degrees_rows: int
) -> None:
    path, outside = write_store(tmp_path / "d.zarr", n_degrees_rows)
    assert (outside > 0) == (n_degrees_rows > 0)
    assert main(["inspect", str(path)]) == 0
    text = capsys.readouterr().out
    assert "2 episodes, 10 steps" in text and "robot panda" in text and "task press_button" in text
    assert "data/qpos: shape (10, 8) float64" in text and "data/img_front: shape (10, 8, 8, 3) uint8" in text
    assert "cameras: ['front', 'side']" in text
    assert (
        f"joint values outside the limits: {outside} of 80, more than 0.1 outside: {outside} "
        "(data/qpos against panda's limits)"
    ) in text


def test_inspect_names_a_missing_chunk_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = write_store(tmp_path / "d.zarr", 0)
    (path / "data/action/c/0/0").unlink()
    assert main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "key 'data/action' is missing chunk file data/action/c/0/0" in err[0]
