"""LeRobot feature names and units <-> robot spec joints (robots/*.yaml ``lerobot`` section)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.data.lerobot_names import StateMappingError, StateNameMap
from geoprop_fk.exceptions import RobotSpecError
from geoprop_fk.kinematics import available_specs, load_spec

SO101_FEATURES = [
    "shoulder_pan.pos",
    "shoulder_lift.pos",
    "elbow_flex.pos",
    "wrist_flex.pos",
    "wrist_roll.pos",
    "gripper.pos",
]


@pytest.mark.parametrize("name", available_specs())
def test_every_spec_loads_and_maps(name: str) -> None:
    spec = load_spec(name)
    names = StateNameMap.from_spec(spec)
    assert names.joint_names == list(spec.joint_names)
    if spec.lerobot is None:
        assert names.is_identity and names.feature_names == list(spec.joint_names)
    else:
        assert [f.joint for f in spec.lerobot] == list(spec.joint_names)


def test_so101_names_and_units_follow_lerobots_follower() -> None:
    names = StateNameMap.from_spec("so101")
    assert names.feature_names == SO101_FEATURES
    assert names.units == ["deg"] * 5 + ["percent"]


def test_degrees_and_percent_against_numpy() -> None:
    names = StateNameMap.from_spec("so101")
    gripper = load_spec("so101").lerobot[-1]
    lo, hi = gripper.range
    rng = np.random.default_rng(0)
    deg = rng.uniform(-150, 150, size=(7, 3, 5))
    pct = rng.uniform(0, 100, size=(7, 3, 1))
    q = names.to_robot(np.concatenate([deg, pct], -1))
    np.testing.assert_allclose(q[..., :5], np.deg2rad(deg), rtol=0, atol=1e-12)
    np.testing.assert_allclose(q[..., 5:], lo + pct / 100.0 * (hi - lo), rtol=0, atol=1e-12)
    np.testing.assert_allclose(names.to_robot(np.array([0, 0, 0, 0, 0, 100.0]))[-1], hi, atol=1e-12)


def test_round_trip_numpy_and_torch_and_reordered_names() -> None:
    names = StateNameMap.from_spec("so101")
    q = np.random.default_rng(1).uniform(-1.5, 1.5, size=(4, 6))
    values, feature_names = names.from_robot(q)
    assert feature_names == SO101_FEATURES
    np.testing.assert_allclose(names.to_robot(values, feature_names), q, atol=1e-12)
    perm = [5, 2, 0, 4, 1, 3]  # a dataset that stores the features in another order
    shuffled = [feature_names[i] for i in perm]
    np.testing.assert_allclose(names.to_robot(values[:, perm], shuffled), q, atol=1e-12)
    qt = torch.as_tensor(q, dtype=torch.float32)
    vt, _ = names.from_robot(qt)
    assert vt.dtype == torch.float32
    torch.testing.assert_close(names.to_robot(vt), qt, atol=2e-6, rtol=0)


def test_unmappable_names_are_refused_listing_both_sides() -> None:
    names = StateNameMap.from_spec("so101")
    dataset_names = [
        "main_shoulder_pan",
        "shoulder_lift.pos",
        "elbow_flex.pos",
        "wrist_flex.pos",
        "wrist_roll.pos",
        "gripper.pos",
    ]
    with pytest.raises(StateMappingError) as err:
        names.to_robot(np.zeros(6), dataset_names)
    message = str(err.value)
    assert "main_shoulder_pan" in message  # the dataset side
    assert "shoulder_pan.pos" in message and "'shoulder_pan'" in message  # expected names and joints
    assert "missing ['shoulder_pan.pos']" in message


def test_identity_map_without_lerobot_section() -> None:
    names = StateNameMap.from_spec("panda")
    q = np.linspace(-1, 1, 8)
    np.testing.assert_array_equal(names.to_robot(q, names.joint_names), q)
    with pytest.raises(StateMappingError, match="panda_joint1"):
        names.to_robot(np.zeros(6), SO101_FEATURES)


def _spec_with(tmp_path: Path, section: str) -> Path:
    text = (Path(load_spec("so101").source).read_text()).split("lerobot:")[0]
    path = tmp_path / "robot.yaml"
    urdf = load_spec("so101").description_path
    path.write_text(text.replace("example-robot-data://so_arm_description/urdf/so101.urdf", str(urdf)) + section)
    return path


@pytest.mark.parametrize(
    ("section", "message"),
    [
        ("lerobot:\n  state:\n    - {joint: shoulder_pan, name: a, unit: deg}\n", "lacks the joints"),
        ("lerobot:\n  state:\n    - {joint: nope, name: a, unit: deg}\n", "joint 'nope' is not in joint_names"),
        ("lerobot:\n  state:\n    - {joint: gripper, name: g, unit: furlong}\n", "unit 'furlong'"),
        ("lerobot:\n  state:\n    - {joint: gripper, name: g, unit: percent}\n", "missing required key 'range'"),
    ],
)
def test_bad_lerobot_sections_are_refused(tmp_path: Path, section: str, message: str) -> None:
    with pytest.raises(RobotSpecError, match=message):
        load_spec(_spec_with(tmp_path, section))


def test_offset_and_signed_percent(tmp_path: Path) -> None:
    entries = [f"    - {{joint: {j}, name: {j}, unit: deg, offset: 0.5}}\n" for j in load_spec("so101").joint_names[:5]]
    entries.append("    - {joint: gripper, name: gripper, unit: signed_percent, range: [-1.0, 3.0]}\n")
    names = StateNameMap.from_spec(_spec_with(tmp_path, "lerobot:\n  state:\n" + "".join(entries)))
    q = names.to_robot(np.array([0, 0, 0, 0, 180.0, -100.0]))
    np.testing.assert_allclose(q, [0.5, 0.5, 0.5, 0.5, 0.5 + np.pi, -1.0], atol=1e-12)
    np.testing.assert_allclose(names.to_robot(np.array([0, 0, 0, 0, 0, 100.0]))[-1], 3.0, atol=1e-12)
