"""Joint states far outside the URDF limits (degrees for radians, 100 rad) are refused on load."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from geoprop_fk.data import DemoWindowDataset, EpisodeStore, EpisodeWriter
from geoprop_fk.exceptions import JointInputError
from geoprop_fk.kinematics import RobotModel


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return RobotModel.from_spec("panda")


def write_panda_store(path: Path, qpos: np.ndarray, joint_names: list[str]) -> Path:
    writer = EpisodeWriter(path, {"env": "tabletop", "robot": "panda", "joint_names": joint_names})
    writer.add_episode({"qpos": qpos, "action": qpos.copy()})
    return writer.save()


def home_trajectory(robot: RobotModel, n: int = 6) -> np.ndarray:
    return np.repeat(robot.home().double().numpy()[None], n, axis=0)


def test_joint_states_inside_the_limits_open(tmp_path: Path, panda: RobotModel) -> None:
    path = write_panda_store(tmp_path / "ok.zarr", home_trajectory(panda), list(panda.joint_names))
    assert EpisodeStore(path).count_outside_limits()[:2] == (0, 6 * panda.num_joints)


def test_degrees_instead_of_radians_are_refused_on_open(tmp_path: Path, panda: RobotModel) -> None:
    q_deg = np.rad2deg(home_trajectory(panda))
    path = write_panda_store(tmp_path / "deg.zarr", q_deg, list(panda.joint_names))
    expected_outside = int(panda.outside_limits(q_deg, margin=0.1).sum())
    assert expected_outside > 0
    with pytest.raises(JointInputError, match=rf"deg.zarr' data/qpos: {expected_outside} of {q_deg.size} joint values"):
        EpisodeStore(path)
    with pytest.raises(JointInputError, match="outside the joint limits of panda"):
        DemoWindowDataset(path)
    # Opening without the check still works (to inspect the damage), and counts it.
    outside, total, _ = EpisodeStore(path, check_limits=False).count_outside_limits()
    assert (outside, total) == (int(panda.outside_limits(q_deg).sum()), q_deg.size)


def test_joints_are_matched_by_name(tmp_path: Path, panda: RobotModel) -> None:
    """A store whose joint order differs from the robot's is checked joint by joint by name."""
    q = home_trajectory(panda)
    reversed_names = list(panda.joint_names)[::-1]
    path = write_panda_store(tmp_path / "rev.zarr", q[:, ::-1].copy(), reversed_names)
    assert EpisodeStore(path).count_outside_limits()[0] == 0
    assert panda.outside_limits(q[:, ::-1].copy()).any()  # read in the robot's order it would be outside


def test_a_robot_that_is_not_a_spec_is_not_checked(tmp_path: Path) -> None:
    writer = EpisodeWriter(tmp_path / "mw.zarr", {"env": "metaworld", "robot": "sawyer"})
    writer.add_episode({"qpos": np.full((4, 7), 100.0), "action": np.zeros((4, 4))})
    store = EpisodeStore(writer.save())
    assert store.count_outside_limits()[2].startswith("not checked: robot 'sawyer' is not a spec")
