"""Cameras fixed to a robot link (eye-in-hand, ``geoprop_fk.camera.mount``): the extrinsics from
FK against MuJoCo's renderer at several joint states, the rigid inverse, gradients through the
mount (finite differences), and the mount in camera files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.camera import Camera, CameraMount, mounted_T_cam_world
from geoprop_fk.camera.transforms import invert_T, make_T, rotation_about_axis
from geoprop_fk.exceptions import CameraError
from geoprop_fk.kinematics import RobotModel
from geoprop_fk.sim.marker_check import mounted_camera_check
from geoprop_fk.sim.scene import tabletop_layout

K = np.array([[200.0, 0.0, 111.5], [0.0, 200.0, 111.5], [0.0, 0.0, 1.0]])
PANDA_WRIST_T_LINK_CAM = tabletop_layout("panda").wrist_camera.T_link_cam  # robots/panda.yaml's


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return RobotModel.from_spec("panda", dtype=torch.float64)


def near_home(panda: RobotModel, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    home = panda.home().numpy()
    return np.stack([home] + [home + np.r_[rng.uniform(-0.3, 0.3, 7), 0.0] for _ in range(n - 1)])


def test_a_wrist_cameras_projection_matches_the_renderer_at_several_joint_states(panda: RobotModel) -> None:
    errors = mounted_camera_check(near_home(panda, 6, seed=0))
    assert all(len(e) >= 5 for e in errors), [len(e) for e in errors]  # the camera moved, the spheres stay in view
    every = np.concatenate(errors)
    assert np.median(every) < 0.25 and every.max() < 0.5, (np.median(every), every.max())


def test_a_wrist_cameras_projection_of_the_ee_matches_the_renderer(panda: RobotModel) -> None:
    """The EE (panda_hand_tcp, the point GeoProp grounds) in the wrist camera, from our FK of the EE
    and of the hand, against the centroid MuJoCo renders of a 3 mm sphere on it (the encoders'
    wrist pixels equal these projections: test_camera_rig_encoder)."""
    errors = mounted_camera_check(near_home(panda, 4, seed=1), n_markers=2, ee_marker_m=0.003)
    ee = np.array([e[0] for e in errors])
    assert np.isfinite(ee).all() and ee.max() < 0.25, ee


def test_the_mounted_extrinsics_are_the_rigid_inverse_of_link_times_mount(panda: RobotModel) -> None:
    links = panda.link_model(["panda_hand"])
    q = torch.as_tensor(near_home(panda, 4, seed=1))
    T_world_link = links(q).matrix[:, 0]  # (4, 4, 4): a batch of link poses
    T = mounted_T_cam_world(T_world_link, torch.as_tensor(PANDA_WRIST_T_LINK_CAM))
    assert T.shape == (4, 4, 4)
    for T_b, T_wl in zip(T.numpy(), T_world_link.numpy(), strict=True):
        np.testing.assert_allclose(T_b, invert_T(T_wl @ PANDA_WRIST_T_LINK_CAM), atol=1e-12)
    camera = Camera(K, None, 224, 224, name="wrist").mounted("panda_hand", PANDA_WRIST_T_LINK_CAM)
    np.testing.assert_allclose(camera.at_link_pose(T_world_link[2]).T_cam_world.numpy(), T[2].numpy(), atol=1e-15)


def test_gradients_flow_through_the_mount_to_the_joint_values(panda: RobotModel) -> None:
    """d uv / d q through FK of the link, the mount and the projection, against finite differences;
    and d T_cam_world / d T_link_cam."""
    links = panda.link_model(["panda_hand"])
    camera = Camera(K, None, 224, 224, dist=[0.02, -0.01, 0.001, 0.0, 0.0]).mounted(
        "panda_hand", PANDA_WRIST_T_LINK_CAM
    )
    points = torch.tensor([[0.5, 0.1, 0.05], [0.45, -0.1, 0.0], [0.6, 0.0, 0.1]], dtype=torch.float64)
    q0 = torch.as_tensor(near_home(panda, 2, seed=2)[1]).requires_grad_(True)

    def pixels(q: torch.Tensor) -> torch.Tensor:
        return camera.at_link_pose(links(q).matrix[0]).project(points)[0]

    assert torch.autograd.gradcheck(pixels, (q0,))
    assert pixels(q0).abs().max() < 1e4  # in front of the camera: ordinary pixels
    T_link_cam = torch.as_tensor(PANDA_WRIST_T_LINK_CAM).requires_grad_(True)
    T_world_link = links(q0.detach()).matrix[0]
    assert torch.autograd.gradcheck(lambda T: mounted_T_cam_world(T_world_link, T), (T_link_cam,))


def test_the_mount_survives_image_transforms_and_json_files(tmp_path: Path) -> None:
    T_cam_world = invert_T(make_T(rotation_about_axis(np.array([1.0, 0.0, 0.0]), 2.5), [0.4, 0.0, 0.6]))
    camera = Camera(K, T_cam_world, 224, 224, name="wrist").mounted("panda_hand", PANDA_WRIST_T_LINK_CAM)
    assert camera.resized(112, 112).mount is camera.mount and camera.with_extrinsics(np.eye(4)).mount is camera.mount
    assert camera.intrinsics_only().mount is camera.mount and "mounted on 'panda_hand'" in repr(camera)
    back = Camera.from_file(camera.save(tmp_path / "wrist.json"))
    assert back.allclose(camera) and back.mount is not None and back.mount.link == "panda_hand"
    assert not back.allclose(camera.mounted("panda_link7", PANDA_WRIST_T_LINK_CAM))
    assert not Camera(K, T_cam_world, 224, 224).allclose(camera)  # a fixed camera is not a mounted one
    for fmt, path in (("opencv", tmp_path / "wrist.yaml"), ("ros", tmp_path / "wrist_ros.yaml")):
        with pytest.raises(CameraError, match="only JSON camera files carry a mount"):
            camera.save(path, fmt)


def test_bad_mounts_are_refused_with_what_was_wrong(tmp_path: Path) -> None:
    with pytest.raises(CameraError, match="fixed in the world"):
        Camera(K, None, 224, 224).at_link_pose(np.eye(4))
    camera = Camera(K, None, 224, 224).mounted("panda_hand", np.eye(4))
    with pytest.raises(CameraError, match="mounted on 'panda_hand' .* camera.at_link_pose"):
        camera.project(np.zeros((1, 3)))  # what calibrate handeye --eye-in-hand writes: no fixed extrinsics
    with pytest.raises(CameraError, match=r"one link pose \(4, 4\), got \(2, 4, 4\)"):
        camera.at_link_pose(np.stack([np.eye(4)] * 2))
    with pytest.raises(CameraError, match="not orthonormal"):
        CameraMount("panda_hand", np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(CameraError, match="name of a robot link"):
        CameraMount("", np.eye(4))
    data = {**Camera(K, None, 224, 224).to_dict(), "mount": {"link": "panda_hand"}}
    with pytest.raises(CameraError, match="'link' and 'T_link_cam'"):
        Camera.from_dict(data, "wrist.json")
    data["mount"] = {"link": "panda_hand", "T_link_cam": [[1.0, 0.0], [0.0, 1.0]]}
    with pytest.raises(CameraError, match=r"wrist.json: .*4x4"):
        Camera.from_dict(data, "wrist.json")


@pytest.mark.parametrize("robot_name", ["panda", "so101"])
def test_the_tabletops_wrist_camera_follows_the_hand_and_is_rendered_every_step(robot_name: str) -> None:
    from geoprop_fk.sim.tabletop import TabletopEnv

    env = TabletopEnv(robot_name, "press_button", image_size=(64, 64), wrist_camera=True)
    try:
        obs, info = env.reset(seed=0)
        assert set(obs["images"]) == {"front", "side", "wrist"} and obs["images"]["wrist"].shape == (64, 64, 3)
        assert obs["images"]["wrist"].std() > 10  # not a blank frame
        link = env.layout.wrist_camera.link
        hand = env.robot.link_model([link])
        rng = np.random.default_rng(5)
        extrinsics = []
        for _ in range(4):
            camera = info["cameras"]["wrist"]
            assert camera.mount is not None and camera.mount.link == link
            from_fk = camera.at_link_pose(hand(torch.as_tensor(env.qpos)).matrix[0])  # ours, from the joint state
            np.testing.assert_allclose(from_fk.T_cam_world.numpy(), camera.T_cam_world.numpy(), atol=1e-6)
            extrinsics.append(camera.T_cam_world.numpy())
            arm = env.robot.num_joints - 1  # the last joint is the gripper
            target = np.clip(
                env.qpos + np.r_[rng.uniform(-0.15, 0.15, arm), 0.0], *env.robot.joint_limits.double().numpy().T
            )
            obs, _, _, _, info = env.step(target)
        assert np.abs(extrinsics[0] - extrinsics[-1]).max() > 1e-3  # it moved with the hand
        assert np.array_equal(env.camera("front").T_cam_world, info["cameras"]["front"].T_cam_world)
        with pytest.raises(Exception, match=f"mounted on '{link}': it moves with the robot"):
            env.move_camera("wrist", np.eye(4))
    finally:
        env.close()
    with pytest.raises(Exception, match="has no wrist camera: add tabletop.wrist_camera"):
        TabletopEnv("ur5", "press_button", render_images=False, wrist_camera=True)


def test_a_wrist_camera_in_a_spec_must_name_its_link(tmp_path: Path) -> None:
    from geoprop_fk.exceptions import RobotSpecError

    text = (Path(__file__).parent.parent / "robots" / "panda.yaml").read_text()
    assert "wrist_camera: {link: panda_hand, " in text
    (tmp_path / "panda_nolink.yaml").write_text(text.replace("wrist_camera: {link: panda_hand, ", "wrist_camera: {"))
    with pytest.raises(RobotSpecError, match="tabletop.wrist_camera needs the link it is mounted on"):
        tabletop_layout(str(tmp_path / "panda_nolink.yaml"))
