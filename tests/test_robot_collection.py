"""Every URDF example-robot-data ships, with its links as the EE, against MuJoCo's FK.

For each URDF: every leaf link, the root link and a fixed sample of three other links (the slow
test: every link) becomes the EE of a ``RobotModel`` with the default joint list, and its FK at
random in-limit configurations must equal MuJoCo's ``mj_kinematics`` of the same URDF (mimic
joints set by their rule, as a robot's controller would: MuJoCo's URDF import ignores <mimic>).
This covers the fingertips behind mimic joints whose master is off the path (PR2, Talos, TIAGo
Pro, Alex grippers) and links reached through fixed joints only (iris, every root link).
"""

from __future__ import annotations

import random
from functools import cache
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
import yourdfpy

from geoprop_fk.assets import example_robot_data_dir
from geoprop_fk.exceptions import RobotDescriptionError
from geoprop_fk.kinematics import RobotModel
from geoprop_fk.sim.urdf_import import load_urdf_in_mujoco

#: URDFs that are not robots at all (relative to example-robot-data's robots/ folder).
NOT_A_ROBOT = {
    "ur_description/urdf/ur3.urdf": "a xacro macro stub: no <link>, no robot name",
}
#: URDFs MuJoCo cannot compile (compared with yourdfpy instead). With the kinematics-only import
#: (meshes, inertia, transmissions dropped) MuJoCo 3.3.0 compiles all of example-robot-data 6.0.0.
MUJOCO_CANNOT_LOAD: dict[str, str] = {}
#: URDFs with a <mimic> of a joint that does not exist: those joints are driven on their own.
DANGLING_MIMIC = {
    "alex_description/urdf/alex_psyonic_hands.urdf": "Left_index_q2 mimics 'index_q1' (Left_index_q1 exists)",
}

N_CONFIGS = 3
TOL = 1e-10
ROOT = example_robot_data_dir()
URDFS = sorted(str(p.relative_to(ROOT)) for p in ROOT.rglob("*.urdf"))
ROBOT_URDFS = [u for u in URDFS if u not in NOT_A_ROBOT]

pytestmark = pytest.mark.filterwarnings("ignore:.*mimics .*which is not a movable joint:UserWarning")


@cache
def _urdf(rel: str) -> yourdfpy.URDF:
    """The reference parse (yourdfpy, its own parser path: geometry kept, no meshes loaded)."""
    return yourdfpy.URDF.load(str(ROOT / rel), load_meshes=False, build_collision_scene_graph=False)


def _links(rel: str, every_link: bool) -> list[str]:
    robot = _urdf(rel).robot
    links = [link.name for link in robot.links]
    if every_link:
        return links
    parents = {j.parent for j in robot.joints}
    children = {j.child for j in robot.joints}
    chosen = [n for n in links if n not in parents or n not in children]  # leaves and the root
    others = [n for n in links if n not in chosen]
    return chosen + random.Random(rel).sample(others, min(3, len(others)))


def _tree_values(rel: str, q: dict[str, float]) -> dict[str, float]:
    """Joint values by name with every mimic joint set from its master (mimic chains followed)."""
    joints = {j.name: j for j in _urdf(rel).robot.joints}
    values = dict(q)
    for _ in range(len(joints)):  # enough passes for any chain
        for name, joint in joints.items():
            mimic = joint.mimic
            if name not in q and mimic is not None and mimic.joint in values:
                mult = 1.0 if mimic.multiplier is None else mimic.multiplier
                offset = 0.0 if mimic.offset is None else mimic.offset
                values[name] = mult * values[mimic.joint] + offset
    return values


def _mujoco_reference(rel: str, mj_model: object) -> object:
    data = mujoco.MjData(mj_model)

    def T_world_link(link: str, q: dict[str, float]) -> np.ndarray:
        data.qpos[:] = mj_model.qpos0
        for name, value in _tree_values(rel, q).items():
            joint_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if joint_id >= 0:  # fixed joints carrying a <mimic> tag are not MuJoCo joints
                data.qpos[mj_model.jnt_qposadr[joint_id]] = value
        mujoco.mj_kinematics(mj_model, data)
        T = np.eye(4)
        T[:3, :3] = data.body(link).xmat.reshape(3, 3)
        T[:3, 3] = data.body(link).xpos
        return T

    return T_world_link


def _yourdfpy_reference(rel: str) -> object:
    urdf = _urdf(rel)

    def T_world_link(link: str, q: dict[str, float]) -> np.ndarray:
        urdf.update_cfg({n: v for n, v in q.items() if n in urdf.actuated_joint_names})
        return urdf.get_transform(frame_to=link, frame_from=urdf.base_link)

    return T_world_link


def _check_links(rel: str, links: list[str], reference: object) -> None:
    gen = torch.Generator().manual_seed(0)
    for link in links:
        model = RobotModel.from_urdf(ROOT / rel, [link], dtype=torch.float64)
        q = model.sample_configurations(N_CONFIGS, gen)
        T = model(q).matrix[:, 0].numpy()
        for i in range(N_CONFIGS):
            T_ref = reference(link, dict(zip(model.joint_names, q[i].tolist(), strict=True)))
            err = np.abs(T[i] - T_ref).max()
            assert err <= TOL, f"{rel}: EE {link!r}, joints {model.joint_names}, q {q[i].tolist()}: off by {err:.3g}"


def _reference(rel: str) -> object:
    if rel in MUJOCO_CANNOT_LOAD:
        return _yourdfpy_reference(rel)
    return _mujoco_reference(rel, load_urdf_in_mujoco(ROOT / rel))


@pytest.mark.parametrize("rel", ROBOT_URDFS)
def test_leaf_root_and_sampled_links_match_mujoco(rel: str) -> None:
    _check_links(rel, _links(rel, every_link=False), _reference(rel))


@pytest.mark.slow
@pytest.mark.parametrize("rel", ROBOT_URDFS)
def test_every_link_matches_mujoco(rel: str) -> None:
    _check_links(rel, _links(rel, every_link=True), _reference(rel))


def test_the_lists_of_exceptions_are_current() -> None:
    assert set(NOT_A_ROBOT) | set(MUJOCO_CANNOT_LOAD) | set(DANGLING_MIMIC) <= set(URDFS)
    for rel in NOT_A_ROBOT:
        with pytest.raises(RobotDescriptionError, match=r"invalid URDF|no links"):
            RobotModel.from_urdf(ROOT / rel, ["base_link"])
    cannot_load = set()
    for rel in ROBOT_URDFS:
        try:
            load_urdf_in_mujoco(ROOT / rel)
        except RobotDescriptionError:
            cannot_load.add(rel)
    assert cannot_load == set(MUJOCO_CANNOT_LOAD)


def test_dangling_mimic_warns_and_is_driven() -> None:
    rel = next(iter(DANGLING_MIMIC))
    with pytest.warns(UserWarning, match=r"'Left_index_q2' mimics 'index_q1'.*independent joint"):
        model = RobotModel.from_urdf(ROOT / rel, ["Left_index_L2"])
    assert "Left_index_q2" in model.joint_names


def test_yourdfpy_reference_agrees_with_mujoco() -> None:
    """The fallback reference itself is right (on the PR2's mimic-driven fingertips)."""
    rel = "pr2_description/urdf/pr2.urdf"
    links = ["r_gripper_r_finger_tip_link", "l_gripper_l_parallel_link", "base_laser_link"]
    _check_links(rel, links, _yourdfpy_reference(rel))


@pytest.mark.parametrize(
    ("rel", "link"),
    [
        ("iris_description/robots/iris_simple.urdf", "iris__rotor_0"),  # no movable joint at all
        ("hector_description/robots/quadrotor_base.urdf", "base_link"),  # no joint at all
        ("panda_description/urdf/panda.urdf", "panda_link0"),
    ],
)
def test_fixed_only_links_give_a_constant_pose_and_gradients(rel: str, link: str) -> None:
    model = RobotModel.from_urdf(ROOT / rel, [link], dtype=torch.float64)
    assert model.num_joints == 0
    q = torch.zeros(2, 5, 0, dtype=torch.float64, requires_grad=True)
    T = model(q).matrix
    assert T.shape == (2, 5, 1, 4, 4)
    assert torch.equal(T, T[:1, :1].expand_as(T))
    T.sum().backward()
    assert q.grad is not None and q.grad.shape == q.shape


def test_collection_is_found() -> None:
    assert len(URDFS) >= 60, f"found only {len(URDFS)} URDFs under {ROOT}"
    assert Path(ROOT / "panda_description/urdf/panda.urdf").is_file()
