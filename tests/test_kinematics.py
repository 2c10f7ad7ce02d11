"""RobotModel: FK against MuJoCo and yourdfpy, derivatives, batch shapes, names, bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yourdfpy

from geoprop_fk.exceptions import JointInputError, RobotDescriptionError, RobotSpecError
from geoprop_fk.kinematics import RobotModel, available_specs
from tests.urdf_samples import (
    FINGERS_EXTRA,
    MIMIC_EXTRA,
    NO_JOINTS,
    SENSOR_EXTRA,
    WHEEL_EXTRA,
    two_link,
    with_j2_limit,
    with_joint_type,
)

SPECS = available_specs()
N_CONFIGS = 50


def test_all_required_specs_ship() -> None:
    required = {"panda", "ur5", "so101", "xarm7", "z1", "kinova", "baxter", "tiago_dual"}
    assert required <= set(SPECS)


def _mujoco_poses(model: RobotModel, q: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """EE positions (N, A, 3), rotations (N, A, 3, 3), quats wxyz (N, A, 4) from MuJoCo."""
    import mujoco

    from geoprop_fk.sim.urdf_import import load_urdf_in_mujoco

    mj_model = load_urdf_in_mujoco(model.spec.description_path)
    data = mujoco.MjData(mj_model)
    pos = np.zeros((len(q), model.num_arms, 3))
    rot = np.zeros((len(q), model.num_arms, 3, 3))
    quat = np.zeros((len(q), model.num_arms, 4))
    for i, qi in enumerate(q.numpy()):
        data.qpos[:] = 0.0
        values = dict(zip(model.joint_names, qi, strict=True))
        # MuJoCo's URDF import ignores <mimic>: set mimic joints by their rule, as a robot would.
        for name, (master, mult, off) in model.tree.mimics.items():
            if master in values:
                values[name] = mult * values[master] + off
        for name, value in values.items():
            data.qpos[mj_model.joint(name).qposadr[0]] = value
        mujoco.mj_kinematics(mj_model, data)
        for a, link in enumerate(model.ee_links):
            pos[i, a] = data.body(link).xpos
            rot[i, a] = data.body(link).xmat.reshape(3, 3)
            quat[i, a] = data.body(link).xquat
    return pos, rot, quat


@pytest.mark.parametrize("spec", SPECS)
def test_fk_matches_mujoco_float64(spec: str, rng: torch.Generator) -> None:
    model = RobotModel.from_spec(spec, dtype=torch.float64)
    q = model.sample_configurations(N_CONFIGS, rng)
    poses = model(q)
    pos_mj, rot_mj, quat_mj = _mujoco_poses(model, q)
    assert np.abs(poses.position.numpy() - pos_mj).max() <= 1e-10
    assert np.abs(poses.rotation.numpy() - rot_mj).max() <= 1e-10
    quat_mj *= np.sign(quat_mj[..., :1] + 1e-300)  # MuJoCo's xquat is wxyz too; fix the sign w >= 0
    assert np.abs(poses.quat_wxyz.numpy() - quat_mj).max() <= 1e-9


@pytest.mark.parametrize("spec", SPECS)
def test_fk_matches_yourdfpy(spec: str, rng: torch.Generator) -> None:
    model = RobotModel.from_spec(spec, dtype=torch.float64)
    urdf = yourdfpy.URDF.load(str(model.spec.description_path), load_meshes=False, build_collision_scene_graph=False)
    q = model.sample_configurations(N_CONFIGS, rng)
    T = model(q).matrix.numpy()
    for i in range(N_CONFIGS):
        urdf.update_cfg(dict(zip(model.joint_names, q[i].tolist(), strict=True)))
        for a, link in enumerate(model.ee_links):
            T_ref = urdf.get_transform(frame_to=link, frame_from=urdf.base_link)
            assert np.abs(T[i, a] - T_ref).max() <= 1e-10, (spec, link, i)


def test_fk_agrees_with_pytorch_kinematics_to_float32(rng: torch.Generator) -> None:
    """pytorch-kinematics parses origins in float32: agreement only to ~1e-6 m is expected."""
    import pytorch_kinematics as pk
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core as pk_xml

    pk_xml.on_error = lambda *_: None  # silence its 'Unknown attribute' spam
    model = RobotModel.from_spec("panda", dtype=torch.float64)
    chain = pk.build_serial_chain_from_urdf(model.spec.description_path.read_bytes(), "panda_hand_tcp")
    chain = chain.to(dtype=torch.float64)
    q = model.sample_configurations(20, rng)
    names = chain.get_joint_parameter_names()
    q_pk = q[:, [model.joint_names.index(n) for n in names]]
    T_pk = chain.forward_kinematics(q_pk).get_matrix()
    err = (model(q).matrix[:, 0] - T_pk).abs().max().item()
    assert 1e-12 < err < 1e-5  # not bit-equal (float32 origins there), but the same kinematics


def test_float32_to_float64_move_is_exact(rng: torch.Generator) -> None:
    model32 = RobotModel.from_spec("panda")
    model64 = RobotModel.from_spec("panda", dtype=torch.float64)
    moved = model32.to(torch.float64)
    assert moved.dtype == torch.float64
    q = model64.sample_configurations(10, rng)
    assert torch.equal(moved(q).matrix, model64(q).matrix)
    assert model64.to(torch.float32)(q.float()).matrix.dtype == torch.float32


@pytest.mark.parametrize("shape", [(), (5,), (3, 4)])
def test_batch_shapes(shape: tuple[int, ...], rng: torch.Generator) -> None:
    model = RobotModel.from_spec("baxter", dtype=torch.float64)
    q = model.sample_configurations(int(np.prod(shape)) if shape else 1, rng).reshape(*shape, model.num_joints)
    pos, quat, T = model(q)
    assert pos.shape == (*shape, 2, 3)
    assert quat.shape == (*shape, 2, 4)
    assert T.shape == (*shape, 2, 4, 4)
    flat = model(q.reshape(-1, model.num_joints)).matrix
    assert torch.allclose(T.reshape(-1, 2, 4, 4), flat, atol=1e-14)
    assert torch.allclose(quat.norm(dim=-1), torch.ones(()).double())


def test_quaternion_is_wxyz_and_matches_matrix(rng: torch.Generator) -> None:
    from pytorch_kinematics.transforms.rotation_conversions import quaternion_to_matrix

    model = RobotModel.from_spec("panda", dtype=torch.float64)
    poses = model(model.sample_configurations(16, rng))
    assert torch.allclose(quaternion_to_matrix(poses.quat_wxyz), poses.rotation, atol=1e-12)
    assert (poses.quat_wxyz[..., 0] >= 0).all()
    zero = model(torch.zeros(model.num_joints, dtype=torch.float64))
    # At q = 0 the Panda TCP is the base rotated by pi about (cos 22.5deg, sin 22.5deg, 0) (the
    # URDF's -pi/4 hand yaw): w = z = 0 in wxyz order.
    c, s = math.cos(math.pi / 8), math.sin(math.pi / 8)
    expected = torch.tensor([[0.0, c, s, 0.0]], dtype=torch.float64)  # (0,1,0,0) * (c,0,0,-s)
    assert torch.allclose(zero.quat_wxyz, expected, atol=1e-9) or torch.allclose(zero.quat_wxyz, -expected, atol=1e-9)


def test_gradcheck_joint_values(rng: torch.Generator) -> None:
    model = RobotModel.from_spec("panda", dtype=torch.float64)
    q = model.sample_configurations(3, rng).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: model(x).matrix, (q,))
    assert torch.autograd.gradcheck(lambda x: model.proprio(x), (q,))


def test_second_derivatives_are_correct(rng: torch.Generator) -> None:
    model = RobotModel.from_spec("tiago_dual", dtype=torch.float64)  # prismatic torso + revolute
    q = model.sample_configurations(2, rng).requires_grad_(True)
    assert torch.autograd.gradgradcheck(lambda x: model(x).position, (q,))


def test_gradient_wrt_base_pose(rng: torch.Generator) -> None:
    model = RobotModel.from_spec("ur5", dtype=torch.float64)
    q = model.sample_configurations(4, rng)
    T_base = torch.eye(4, dtype=torch.float64)
    T_base[:3, 3] = torch.tensor([0.1, -0.2, 0.3])
    T_base.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda T: model(q, T_world_base=T).position, (T_base,))
    shifted = model(q, T_world_base=T_base.detach()).position
    assert torch.allclose(shifted - model(q).position, torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64))


def test_set_base_pose_moves_the_ee_and_back(rng: torch.Generator) -> None:
    """FK skips the base product for an identity base pose: set_base_pose must switch it on and off."""
    model = RobotModel.from_spec("ur5", dtype=torch.float64)
    q = model.sample_configurations(3, rng)
    home = model(q).position
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, -0.25]
    model.set_base_pose(T)
    assert torch.allclose(model(q).position - home, torch.tensor([0.5, 0.0, -0.25], dtype=torch.float64))
    model.set_base_pose(np.eye(4))
    assert torch.equal(model(q).position, home)


def test_base_pose_from_spec_is_applied(tmp_path: Path, rng: torch.Generator) -> None:
    text = (Path(__file__).parent.parent / "robots" / "ur5.yaml").read_text()
    text = text.replace("arms:", "base_pose: {position: [1.0, 2.0, 3.0], quat_wxyz: [0.0, 0.0, 0.0, 1.0]}\narms:")
    (tmp_path / "ur5_moved.yaml").write_text(text)
    moved = RobotModel.from_spec(tmp_path / "ur5_moved.yaml", dtype=torch.float64)
    ref = RobotModel.from_spec("ur5", dtype=torch.float64)
    q = ref.sample_configurations(5, rng)
    p_ref = ref(q).position
    expected = torch.stack((1.0 - p_ref[..., 0], 2.0 - p_ref[..., 1], 3.0 + p_ref[..., 2]), -1)  # yaw pi
    assert torch.allclose(moved(q).position, expected, atol=1e-12)


def test_mimic_joint_follows_master() -> None:
    model = RobotModel.from_urdf(two_link(MIMIC_EXTRA), ["finger"], joint_names=["j2", "j1"], dtype=torch.float64)
    assert model.joint_names == ["j2", "j1"]
    th1, th2 = 0.3, -0.7
    pos = model(torch.tensor([th2, th1], dtype=torch.float64)).position[0]
    d = 0.5 * th1 + 0.02
    expected = torch.tensor(
        [
            0.5 * math.cos(th1) + d * math.cos(th1 + th2),
            0.5 * math.sin(th1) + d * math.sin(th1 + th2),
            0.1,
        ],
        dtype=torch.float64,
    )
    assert torch.allclose(pos, expected, atol=1e-14)


def _rot_z(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _l2_frame(th1: float, th2: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Origin (3,) and rotation (3, 3) of the two-link arm's link l2."""
    origin = torch.tensor([0.5 * math.cos(th1), 0.5 * math.sin(th1), 0.1], dtype=torch.float64)
    return origin, _rot_z(th1 + th2)


def test_mimic_master_off_the_path_joins_the_default_joints() -> None:
    """finger_b mimics finger_a, whose joint is not on finger_b's path: the master is driven."""
    model = RobotModel.from_urdf(two_link(FINGERS_EXTRA), ["finger_b"], dtype=torch.float64)
    assert model.joint_names == ["j1", "j2", "finger_a_joint"]
    th1, th2, q_a = 0.4, -1.1, 0.03
    origin, R = _l2_frame(th1, th2)
    q_b = -q_a + 0.01
    expected = origin + R @ torch.tensor([0.1, q_b, 0.0], dtype=torch.float64)
    pos = model(torch.tensor([th1, th2, q_a], dtype=torch.float64)).position[0]
    assert torch.allclose(pos, expected, atol=1e-14)


def test_mimic_chain_composes() -> None:
    """finger_c mimics finger_b, which mimics finger_a: q_c = 2 (0.01 - q_a) + 0.003."""
    model = RobotModel.from_urdf(two_link(FINGERS_EXTRA), ["finger_c"], dtype=torch.float64)
    assert model.joint_names == ["j1", "j2", "finger_a_joint"]
    th1, th2, q_a = -0.2, 0.7, 0.015
    origin, R = _l2_frame(th1, th2)
    q_b = -q_a + 0.01
    q_c = 2.0 * q_b + 0.003
    expected = origin + R @ torch.tensor([0.1 + q_c, q_b, 0.0], dtype=torch.float64)
    pos = model(torch.tensor([th1, th2, q_a], dtype=torch.float64)).position[0]
    assert torch.allclose(pos, expected, atol=1e-14)
    # Driving the middle joint directly also works: finger_b_joint is then the master of finger_c.
    direct = RobotModel.from_urdf(
        two_link(FINGERS_EXTRA), ["finger_c"], joint_names=["j1", "j2", "finger_b_joint"], dtype=torch.float64
    )
    assert torch.allclose(direct(torch.tensor([th1, th2, q_b], dtype=torch.float64)).position[0], expected, atol=1e-14)


def test_mimic_of_a_missing_joint_is_an_independent_joint() -> None:
    with pytest.warns(UserWarning, match=r"finger_d_joint.*mimics 'no_such_joint'.*independent"):
        model = RobotModel.from_urdf(two_link(FINGERS_EXTRA), ["finger_d"], dtype=torch.float64)
    assert model.joint_names == ["j1", "j2", "finger_d_joint"]
    assert "finger_d_joint" not in model.tree.mimics
    th1, th2, q_d = 0.3, 0.2, -0.5
    origin, _ = _l2_frame(th1, th2)
    T = model(torch.tensor([th1, th2, q_d], dtype=torch.float64)).matrix[0]
    assert torch.allclose(T[:3, 3], origin, atol=1e-14)
    assert torch.allclose(T[:3, :3], _rot_z(th1 + th2 + q_d), atol=1e-14)


def _sensor_pose() -> torch.Tensor:
    """T_base_sensor of SENSOR_EXTRA: translate (0, 0.2, 0.3), yaw 1.0, then x 0.1 and roll 0.5."""
    T_mount = torch.eye(4, dtype=torch.float64)
    T_mount[:3, :3] = _rot_z(1.0)
    T_mount[:3, 3] = torch.tensor([0.0, 0.2, 0.3])
    c, s = math.cos(0.5), math.sin(0.5)
    T_sensor = torch.eye(4, dtype=torch.float64)
    T_sensor[:3, :3] = torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    T_sensor[:3, 3] = torch.tensor([0.1, 0.0, 0.0])
    return T_mount @ T_sensor


@pytest.mark.parametrize("shape", [(), (5,), (2, 3)])
def test_ee_behind_fixed_joints_only_has_its_constant_pose(shape: tuple[int, ...]) -> None:
    model = RobotModel.from_urdf(two_link(SENSOR_EXTRA), ["sensor"], dtype=torch.float64)
    assert model.joint_names == []
    T = model(torch.zeros(*shape, 0, dtype=torch.float64)).matrix
    assert T.shape == (*shape, 1, 4, 4)
    assert torch.allclose(T, _sensor_pose().expand(*shape, 1, 4, 4), atol=1e-15)
    T_base = torch.eye(4, dtype=torch.float64)
    T_base[:3, 3] = torch.tensor([1.0, 2.0, 3.0])
    moved = model(torch.zeros(*shape, 0, dtype=torch.float64), T_world_base=T_base).matrix
    assert torch.allclose(moved, (T_base @ _sensor_pose()).expand(*shape, 1, 4, 4), atol=1e-15)
    p = model.proprio(torch.zeros(*shape, 0, dtype=torch.float64))  # no gripper joint: opening 0
    assert p.shape == (*shape, 1, 8) and torch.equal(p[..., 7], torch.zeros(*shape, 1, dtype=torch.float64))


def test_fixed_only_ee_keeps_gradients_working(rng: torch.Generator) -> None:
    alone = RobotModel.from_urdf(two_link(SENSOR_EXTRA), ["sensor"], dtype=torch.float64)
    q0 = torch.zeros(4, 0, dtype=torch.float64, requires_grad=True)
    alone(q0).position.sum().backward()  # would raise if the output had no autograd graph
    assert q0.grad is not None and q0.grad.shape == (4, 0)
    T_base = torch.eye(4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda T: alone(q0.detach(), T_world_base=T).position, (T_base,))
    both = RobotModel.from_urdf(two_link(SENSOR_EXTRA), ["sensor", "tip"], dtype=torch.float64)
    q = both.sample_configurations(3, rng).requires_grad_(True)
    T = both(q).matrix
    assert torch.allclose(T[:, 0], _sensor_pose().expand(3, 4, 4), atol=1e-15)
    (grad,) = torch.autograd.grad(T[:, 0].sum(), q, allow_unused=False)
    assert torch.equal(grad, torch.zeros_like(q))
    assert torch.autograd.gradcheck(lambda x: both(x).matrix, (q,))


def test_urdf_without_joints_is_a_rigid_body() -> None:
    model = RobotModel.from_urdf(NO_JOINTS, ["base"], dtype=torch.float64)
    assert model.num_joints == 0
    assert torch.equal(model(torch.zeros(3, 0, dtype=torch.float64)).matrix, torch.eye(4).double().expand(3, 1, 4, 4))
    assert model.sample_configurations(2).shape == (2, 0)


def test_joint_order_is_mapped_by_name(rng: torch.Generator) -> None:
    spec_model = RobotModel.from_spec("so101", dtype=torch.float64)
    path = spec_model.spec.description_path
    reversed_names = list(reversed(spec_model.joint_names))
    rev = RobotModel.from_urdf(path, ["gripper_frame_link"], joint_names=reversed_names, dtype=torch.float64)
    q = spec_model.sample_configurations(8, rng)
    assert torch.allclose(rev(q.flip(-1)).matrix, spec_model(q).matrix, atol=1e-14)
    # so101's URDF lists joints tip-first; the spec's policy order is base-first.
    assert spec_model.tree.all_joint_names[0] == "gripper"
    assert spec_model.joint_names[0] == "shoulder_pan"


def test_proprio_layout_and_gripper() -> None:
    model = RobotModel.from_spec("panda", dtype=torch.float64)
    q = torch.zeros(2, model.num_joints, dtype=torch.float64)
    q[1, -1] = 0.04  # fully open
    p = model.proprio(q)
    assert p.shape == (2, 1, 8)
    assert torch.allclose(p[..., :3], model(q).position)
    assert torch.allclose(p[..., 3:7], model(q).quat_wxyz)
    assert p[0, 0, 7] == 0.0 and p[1, 0, 7] == 1.0
    override = model.proprio(q, gripper=torch.full((2, 1), 0.25, dtype=torch.float64))
    assert torch.all(override[..., 7] == 0.25)
    assert RobotModel.from_spec("ur5").proprio(torch.zeros(6))[..., 7].item() == 0.0  # no gripper


def test_mjcf_model_matches_mujoco(rng: torch.Generator) -> None:
    import mujoco

    xml = """
    <mujoco><compiler boundmass="0.01" boundinertia="0.0001"/><worldbody>
      <body name="b1" pos="0 0 0.2" quat="0.9238795 0 0.3826834 0">
        <joint name="h1" type="hinge" axis="0 0 1" pos="0.05 0 0" ref="0.5"/>
        <body name="b2" pos="0.3 0 0" euler="0.1 0.2 0.3">
          <joint name="s1" type="slide" axis="1 1 0" range="-0.1 0.1" ref="0.03"/>
          <joint name="h2" type="hinge" axis="0 1 0" pos="0 0 0.1"/>
          <site name="tip" pos="0.1 0.02 -0.03" quat="0.7071068 0.7071068 0 0"/>
        </body>
      </body>
    </worldbody></mujoco>"""
    model = RobotModel.from_mjcf(xml, ["tip", "b2"], dtype=torch.float64)
    mj = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(mj)
    q = model.sample_configurations(20, rng)
    T = model(q).matrix.numpy()
    for i in range(20):
        for name, value in zip(model.joint_names, q[i].tolist(), strict=True):
            data.qpos[mj.joint(name).qposadr[0]] = value
        mujoco.mj_kinematics(mj, data)
        assert np.abs(T[i, 0, :3, 3] - data.site("tip").xpos).max() < 1e-12
        assert np.abs(T[i, 0, :3, :3] - data.site("tip").xmat.reshape(3, 3)).max() < 1e-12
        assert np.abs(T[i, 1, :3, 3] - data.body("b2").xpos).max() < 1e-12


# ---------------------------------------------------------------- joint limits
def test_outside_limits_marks_values_past_the_urdf_limits() -> None:
    model = RobotModel.from_urdf(two_link(WHEEL_EXTRA), ["wheel"], dtype=torch.float64)
    assert model.joint_names == ["j1", "j2", "wheel_joint"]  # j1, j2 in [-3, 3]; the wheel is continuous
    q = torch.tensor([[0.0, 0.0, 0.0], [3.05, -3.2, 100.0], [-3.5, 2.9, -1e6]], dtype=torch.float64)
    expected = torch.tensor([[False, False, False], [True, True, False], [True, False, False]])
    assert torch.equal(model.outside_limits(q), expected)
    with_margin = torch.tensor([[False, False, False], [False, True, False], [True, False, False]])
    assert torch.equal(model.outside_limits(q, margin=0.1), with_margin)  # 3.05 is within 3 + 0.1
    assert torch.equal(model.outside_limits(q.numpy()), expected)  # numpy in, same answer
    assert torch.equal(model.outside_limits(q.float()), expected)  # any float dtype, not only the model's
    assert model.outside_limits(q.reshape(3, 1, 3).expand(3, 4, 3)).shape == (3, 4, 3)
    with pytest.raises(JointInputError, match=r"shape \(\.\.\., 3\).*got shape \(3, 2\)"):
        model.outside_limits(q[:, :2])


def test_outside_limits_of_one_sided_and_empty_limits() -> None:
    """A missing lower/upper leaves that side open; lower >= upper is no limit (as for sampling)."""
    one_sided = RobotModel.from_urdf(with_j2_limit('<limit upper="1" effort="1" velocity="1"/>'), ["tip"])
    q = torch.tensor([[0.0, -50.0], [0.0, 1.5]])
    assert torch.equal(one_sided.outside_limits(q), torch.tensor([[False, False], [False, True]]))
    assert not one_sided.outside_limits(one_sided.sample_configurations(100)).any()
    empty = RobotModel.from_urdf(with_j2_limit('<limit lower="0" upper="0" effort="1" velocity="1"/>'), ["tip"])
    assert not empty.outside_limits(torch.tensor([[0.0, 7.0]])).any()


@pytest.mark.parametrize("spec", ["panda", "tiago_dual"])
def test_sampled_configurations_are_inside_and_limits_match_yourdfpy(spec: str, rng: torch.Generator) -> None:
    model = RobotModel.from_spec(spec, dtype=torch.float64)
    q = model.sample_configurations(200, rng)
    assert not model.outside_limits(q).any()
    model.check_limits(q, margin=0.0)  # no error
    urdf = yourdfpy.URDF.load(str(model.spec.description_path), load_meshes=False, build_collision_scene_graph=False)
    for j, name in enumerate(model.joint_names):
        joint = urdf.joint_map[name]
        just_above = torch.zeros(model.num_joints, dtype=torch.float64)
        just_above[j] = (joint.limit.upper if joint.type != "continuous" else 1e9) + 1e-6
        assert bool(model.outside_limits(just_above)[j]) == (joint.type != "continuous"), name


def test_check_limits_counts_and_names_the_worst_joint() -> None:
    model = RobotModel.from_urdf(two_link(WHEEL_EXTRA), ["wheel"], dtype=torch.float64)
    q = np.array([[0.0, 0.0, 0.0], [3.05, -3.2, 100.0], [-3.5, 2.9, -1e6]])
    with pytest.raises(
        JointInputError,
        match=r"joint values: 2 of 9 joint values are outside .*margin 0\.1.*worst: 'j1' = -3\.5 at batch index \(2,\), "
        r"limits \[-3, 3\]$",
    ):
        model.check_limits(q, what="joint values")
    model.check_limits(q[:2], margin=0.25)  # within the margin: no error
    model.check_limits(torch.tensor([0.0, 0.0, 1e6]))  # continuous joints are never outside


def test_check_limits_hints_at_degrees_and_millimetres(rng: torch.Generator) -> None:
    model = RobotModel.from_spec("panda", dtype=torch.float64)
    q = model.sample_configurations(50, rng)
    q_deg = q.clone()
    q_deg[:, :7] = torch.rad2deg(q[:, :7])  # the arm in degrees, the finger still in metres
    with pytest.raises(JointInputError, match=r"outside.*degrees instead of radians\?$") as err:
        model.check_limits(q_deg, what="qpos")
    assert str(err.value).startswith("qpos: ")
    assert "millimetres" not in str(err.value)
    q_mm = q.clone()
    q_mm[:, 7] = q[:, 7] * 1000.0 + 1.0  # finger in millimetres (+1 so that none is exactly 0)
    with pytest.raises(JointInputError, match=r"millimetres instead of metres\?$") as err:
        model.check_limits(q_mm)
    assert "degrees" not in str(err.value)
    slightly_out = q.clone()
    slightly_out[0, 3] = 0.3  # panda_joint4 must be <= -0.0698: out, but no unit mix-up
    with pytest.raises(JointInputError, match=r"1 of 400 .*'panda_joint4' = 0\.3 at batch index \(0,\)") as err:
        model.check_limits(slightly_out)
    assert "?" not in str(err.value)


# ---------------------------------------------------------------- bad input
def test_unknown_ee_link_lists_available_links() -> None:
    with pytest.raises(RobotDescriptionError, match=r"unknown end-effector link.*'nope'.*available links.*'l2'"):
        RobotModel.from_urdf(two_link(), ["nope"])


def test_wrong_joint_count() -> None:
    model = RobotModel.from_spec("panda")
    with pytest.raises(JointInputError, match=r"expected joint values of shape \(\.\.\., 8\).*got shape \(2, 7\)"):
        model(torch.zeros(2, 7))


def test_unknown_joint_names() -> None:
    with pytest.raises(RobotSpecError, match=r"unknown joint name\(s\) \['elbow'\]"):
        RobotModel.from_urdf(two_link(), ["tip"], joint_names=["j1", "elbow"])
    model = RobotModel.from_urdf(two_link(), ["tip"])
    with pytest.raises(JointInputError, match=r"unknown \['j3'\], missing \['j2'\]"):
        model.q_from_dict({"j1": 0.0, "j3": 1.0})


def test_missing_path_joint_is_named() -> None:
    with pytest.raises(RobotSpecError, match=r"joint 'j2' on the path to \['tip'\] is not in joint_names"):
        RobotModel.from_urdf(two_link(), ["tip"], joint_names=["j1"])


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_joint_values(bad: float) -> None:
    model = RobotModel.from_urdf(two_link(), ["tip"])
    with pytest.raises(JointInputError, match=r"non-finite joint values.*\['j2'\]"):
        model(torch.tensor([[0.0, 0.0], [0.0, bad]]))


def test_dtype_mismatch_is_explained() -> None:
    model = RobotModel.from_urdf(two_link(), ["tip"])
    with pytest.raises(JointInputError, match=r"torch.float64 but .* torch.float32"):
        model(torch.zeros(2, dtype=torch.float64))


@pytest.mark.parametrize("kind", ["floating", "planar"])
def test_unsupported_joint_types(kind: str) -> None:
    with pytest.raises(RobotDescriptionError, match=rf"joint 'j2' .* type '{kind}'"):
        RobotModel.from_urdf(with_joint_type(kind), ["tip"])


def test_malformed_xml_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.urdf"
    path.write_text(two_link()[:-30])
    with pytest.raises(RobotDescriptionError, match=r"malformed XML in .*broken\.urdf"):
        RobotModel.from_urdf(path, ["tip"])
    with pytest.raises(RobotDescriptionError, match="URDF file not found"):
        RobotModel.from_urdf(tmp_path / "missing.urdf", ["tip"])


@pytest.mark.parametrize(
    ("drop", "message"),
    [
        ("name", "missing required key 'name'"),
        ("arms", "missing required key 'arms'"),
        ("urdf", "exactly one of"),
    ],
)
def test_spec_missing_keys(tmp_path: Path, drop: str, message: str) -> None:
    import yaml

    data = yaml.safe_load((Path(__file__).parent.parent / "robots" / "panda.yaml").read_text())
    del data[drop]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(RobotSpecError, match=rf"bad\.yaml.*{message}"):
        RobotModel.from_spec(path)


def test_spec_arm_without_ee_link(tmp_path: Path) -> None:
    path = tmp_path / "arm.yaml"
    path.write_text("name: x\nurdf: example-robot-data://ur_description/urdf/ur5_robot.urdf\narms: [{name: a}]\n")
    with pytest.raises(RobotSpecError, match=r"arms\[0\]: missing required key 'ee_link'"):
        RobotModel.from_spec(path)


def test_unknown_spec_lists_shipped() -> None:
    with pytest.raises(RobotSpecError, match=r"unknown robot spec 'robby'.*panda"):
        RobotModel.from_spec("robby")
