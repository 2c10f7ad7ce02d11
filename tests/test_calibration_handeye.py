"""Hand-eye from the files users have: logged arm joints only, intrinsics-only camera files,
hopeless fits (shuffled joints), warnings for inconsistent intrinsics, and the joint refinement of
intrinsics and extrinsics over an intrinsics session and a hand-eye session."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.calibration import (
    CalibrationError,
    CheckerBoard,
    IntrinsicsResult,
    calibrate_intrinsics,
    detect_corners,
    hand_eye_from_detections,
    joint_states_by_name,
    joints_moving_link,
    read_image,
)
from geoprop_fk.calibration.extrinsics import rotation_angle_deg
from geoprop_fk.camera import Camera
from geoprop_fk.cli import main
from geoprop_fk.kinematics import RobotModel
from geoprop_fk.sim.calib_views import Capture, render_capture

BOARD = CheckerBoard(9, 6, 0.025)
ARGS_BOARD = ["--board", "9x6", "--square", "0.025"]


@pytest.fixture(scope="module")
def intr_capture(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    return render_capture(tmp_path_factory.mktemp("intr"), "intrinsics", 15, seed=3)


@pytest.fixture(scope="module")
def he_capture(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    return render_capture(tmp_path_factory.mktemp("he"), "handeye", 12, seed=4)


@pytest.fixture(scope="module")
def session(intr_capture: Capture) -> IntrinsicsResult:
    return calibrate_intrinsics(intr_capture.folder, BOARD)


@pytest.fixture(scope="module")
def detections(he_capture: Capture) -> tuple[list[np.ndarray], list[np.ndarray]]:
    found = [detect_corners(read_image(p), BOARD) for p in he_capture.images]
    return [c for c, _ in found], [i for _, i in found]


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.from_spec("panda", dtype=torch.float64)


def pose_errors(camera: Camera, truth: Camera) -> tuple[float, float]:
    mm = 1000 * float(np.linalg.norm(camera.position_world.numpy() - truth.position_world.numpy()))
    return mm, rotation_angle_deg(camera.T_cam_world.numpy()[:3, :3].T @ truth.T_cam_world.numpy()[:3, :3])


# ---------------------------------------------------------------- joints
def test_only_the_joints_that_move_the_board_link_are_required(robot: RobotModel, he_capture: Capture) -> None:
    arm = [f"panda_joint{i}" for i in range(1, 8)]
    assert joints_moving_link(robot) == arm  # the finger does not move the hand
    order = arm[::-1]  # logged in another order, without the finger
    logged = he_capture.q[:, [robot.joint_names.index(n) for n in order]]
    q = joint_states_by_name(robot, order, logged)
    np.testing.assert_array_equal(q[:, :7], he_capture.q[:, :7])
    with pytest.raises(CalibrationError, match=r"miss \['panda_joint4'\], which move the board's link"):
        joint_states_by_name(robot, [n for n in arm if n != "panda_joint4"], he_capture.q[:, [0, 1, 2, 4, 5, 6]])
    with pytest.raises(CalibrationError, match=r"unknown \['elbow'\]"):
        joint_states_by_name(robot, [*arm, "elbow"], np.zeros((3, 8)))


def test_shuffled_joint_names_are_a_hopeless_fit(
    robot: RobotModel, he_capture: Capture, session: IntrinsicsResult, detections: tuple
) -> None:
    for swap in ([1, 0], [5, 6]):  # names that do not match the logged values
        q = he_capture.q.copy()
        q[:, swap] = q[:, swap[::-1]]
        with pytest.raises(CalibrationError, match="hand-eye fit failed.*check the joint order.*intrinsics"):
            hand_eye_from_detections(session.camera, robot, q, *detections, BOARD)


@pytest.mark.parametrize("refine_intrinsics", [False, True])
def test_noisy_views_are_neither_refused_nor_warned_about(
    robot: RobotModel, he_capture: Capture, session: IntrinsicsResult, detections: tuple, refine_intrinsics: bool
) -> None:
    rng = np.random.default_rng(1)
    corners = [c + rng.normal(0, 0.5, c.shape) for c in detections[0]]
    q = he_capture.q + rng.normal(0, 0.001, he_capture.q.shape)
    result = hand_eye_from_detections(
        session.camera, robot, q, corners, detections[1], BOARD, refine_intrinsics=refine_intrinsics
    )
    assert result.rms_px_refined < 1.5 and not result.warnings, result.report()


def test_wrong_intrinsics_give_a_warning(
    robot: RobotModel, he_capture: Capture, session: IntrinsicsResult, detections: tuple
) -> None:
    good = hand_eye_from_detections(session.camera, robot, he_capture.q, *detections, BOARD)
    assert not good.warnings and good.rms_px_refined < 2 * good.rms_px_pnp
    K = session.camera.K.numpy().copy()
    K[:2, :2] *= 1.1  # focal length off by 10%: PnP absorbs it per view (in depth), FK cannot
    wrong = Camera(K, None, 640, 480, session.camera.dist)
    message = r"reprojection RMS .* is \d+\.\dx the .* px that a camera calibrated on these very views"
    with pytest.warns(UserWarning, match=message):
        result = hand_eye_from_detections(wrong, robot, he_capture.q, *detections, BOARD)
    assert result.warnings and "WARNING" in result.report()


def test_without_refinement_the_real_rms_is_reported(
    robot: RobotModel, he_capture: Capture, session: IntrinsicsResult, detections: tuple
) -> None:
    result = hand_eye_from_detections(session.camera, robot, he_capture.q, *detections, BOARD, refine=False)
    assert np.isfinite(result.rms_px_opencv) and result.rms_px_refined == result.rms_px_opencv
    assert 0 < result.rms_px_opencv < 2.0 and "nan" not in result.report()


# ---------------------------------------------------------------- joint refinement
def focal_length_off(camera: Camera, fraction: float) -> Camera:
    """``camera`` with fx and fy too long by ``fraction`` (an intrinsics file from a session of
    few views: 20 views leave up to 0.18%, BENCHMARKS.md)."""
    K = camera.K.numpy().copy()
    K[0, 0] *= 1 + fraction
    K[1, 1] *= 1 + fraction
    return Camera(K, None, camera.width, camera.height, camera.dist, camera.name)


def test_joint_refinement_of_intrinsics_and_extrinsics(
    robot: RobotModel, he_capture: Capture, session: IntrinsicsResult, detections: tuple
) -> None:
    start = focal_length_off(session.camera, 0.002)
    alone = hand_eye_from_detections(start, robot, he_capture.q, *detections, BOARD)
    joint = hand_eye_from_detections(start, robot, he_capture.q, *detections, BOARD, intrinsics_session=session)
    truth = he_capture.camera
    mm, deg = pose_errors(joint.camera, truth)
    mm_cv, deg_cv = pose_errors(joint.opencv_camera, truth)
    assert mm < 1.0 and deg < 0.05, (mm, deg)
    assert mm < mm_cv and deg < deg_cv  # better than OpenCV's calibrateHandEye on the same views
    mm_alone, deg_alone = pose_errors(alone.camera, truth)  # refined with the session's intrinsics held fixed
    assert mm < mm_alone and deg < deg_alone, (mm, deg, mm_alone, deg_alone)
    assert joint.refinement.rms_intrinsics_after_px < 0.2  # the board session still fits
    assert abs(joint.camera.fx / truth.fx - 1) < 0.0005 and "intrinsics refined" in joint.report()
    assert "intrinsics held fixed" in alone.report() and "intrinsics held fixed" not in joint.report()


def test_fixed_intrinsics_move_the_camera_along_its_axis_by_the_focal_error_times_depth(
    robot: RobotModel, he_capture: Capture, session: IntrinsicsResult, detections: tuple
) -> None:
    """What the report's "intrinsics held fixed" line says: with the intrinsics session's focal
    length, the camera's position error lies along its optical axis and is the focal length's
    relative error times the board's depth (a focal length too long puts the camera too far back)."""
    start = focal_length_off(session.camera, 0.002)
    result = hand_eye_from_detections(start, robot, he_capture.q, *detections, BOARD)
    truth = he_capture.camera
    T_world_board = robot(torch.as_tensor(he_capture.q)).matrix[:, 0].numpy() @ he_capture.T_ee_board
    centre_world = T_world_board[:, :3, :3] @ BOARD.object_points().mean(0) + T_world_board[:, :3, 3]
    depth = (centre_world @ truth.T_cam_world.numpy()[:3, :3].T + truth.T_cam_world.numpy()[:3, 3])[:, 2]
    assert result.board_depth_m == pytest.approx(depth.mean(), abs=0.01)
    focal_error = start.fx / truth.fx - 1
    error_cam = truth.T_cam_world.numpy()[:3, :3] @ (result.camera.position_world - truth.position_world).numpy()
    along_axis_m = float(error_cam[2])  # + towards the scene
    assert along_axis_m == pytest.approx(-focal_error * depth.mean(), abs=0.3e-3), (along_axis_m, focal_error)
    assert np.linalg.norm(error_cam[:2]) < abs(along_axis_m), error_cam
    assert f"moves the camera by {result.board_depth_m:.2f} mm along its optical axis" in result.report()


# ---------------------------------------------------------------- command line
def _write_joints(path: Path, names: list[str], q: np.ndarray) -> Path:
    path.write_text(json.dumps({"joint_names": names, "q": q.tolist()}))
    return path


def test_cli_handeye_with_a_ros_intrinsics_file_and_arm_joints_only(
    tmp_path: Path, he_capture: Capture, session: IntrinsicsResult, robot: RobotModel, capsys: pytest.CaptureFixture
) -> None:
    ros = session.camera.save(tmp_path / "ost.yaml", fmt="ros")
    arm = joints_moving_link(robot)
    joints = _write_joints(tmp_path / "arm.json", arm[::-1], he_capture.q[:, :7][:, ::-1])
    out = tmp_path / "cam.json"
    argv = ["calibrate", "handeye", "--images", str(he_capture.folder), "--joints", str(joints)]
    assert main([*argv, "--intrinsics", str(ros), *ARGS_BOARD, "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert "LM iteration" in printed.out and "detect corners" in printed.err  # progress
    mm, deg = pose_errors(Camera.from_file(out), he_capture.camera)
    assert mm < 2.0 and deg < 0.1
    again = [*argv, "--intrinsics", str(ros), *ARGS_BOARD, "--out", str(out), "--no-refine", "--quiet"]
    assert main(again) == 2 and "exists" in capsys.readouterr().err  # a camera file is not replaced unasked
    assert main([*again, "--overwrite"]) == 0
    printed = capsys.readouterr().out
    assert "nan" not in printed and "not refined" in printed and "LM iteration" not in printed


def test_cli_handeye_with_intrinsics_images(tmp_path: Path, he_capture: Capture, intr_capture: Capture) -> None:
    out = tmp_path / "cam.yaml"
    joints = he_capture.folder / "joints.json"
    argv = ["calibrate", "handeye", "--images", str(he_capture.folder), "--joints", str(joints), "--quiet"]
    assert main([*argv, "--intrinsics-images", str(intr_capture.folder), *ARGS_BOARD, "--out", str(out)]) == 0
    camera = Camera.from_file(out)
    mm, deg = pose_errors(camera, he_capture.camera)
    assert mm < 1.0 and deg < 0.05 and camera.dist is not None


def test_cli_board_pose_with_an_opencv_intrinsics_file(tmp_path: Path, intr_capture: Capture) -> None:
    session = calibrate_intrinsics(intr_capture.folder, BOARD)
    intr = session.camera.save(tmp_path / "intr.yaml")  # OpenCV FileStorage, no T_cam_world
    assert "T_cam_world" not in intr.read_text()
    pose = tmp_path / "pose.json"
    pose.write_text(json.dumps({"T_world_board": intr_capture.T_world_board[2].tolist()}))
    out = tmp_path / "cam.json"
    argv = ["calibrate", "board-pose", "--image", str(intr_capture.images[2]), "--intrinsics", str(intr)]
    assert main([*argv, "--board-pose", str(pose), *ARGS_BOARD, "--out", str(out)]) == 0
    mm, deg = pose_errors(Camera.from_file(out), intr_capture.camera)
    assert mm < 3.0 and deg < 0.3  # one view's PnP


def test_cli_shuffled_joints_write_nothing(
    tmp_path: Path, he_capture: Capture, session: IntrinsicsResult, robot: RobotModel, capsys: pytest.CaptureFixture
) -> None:
    intr = session.camera.save(tmp_path / "intr.json")
    names = list(robot.joint_names)
    names[0], names[1] = names[1], names[0]
    joints = _write_joints(tmp_path / "shuffled.json", names, he_capture.q)
    out = tmp_path / "cam.json"
    argv = ["calibrate", "handeye", "--images", str(he_capture.folder), "--joints", str(joints), "--quiet"]
    assert main([*argv, "--intrinsics", str(intr), *ARGS_BOARD, "--out", str(out)]) == 2
    assert "check the joint order" in capsys.readouterr().err and not out.exists()


@pytest.fixture(scope="module")
def eih_capture(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    return render_capture(tmp_path_factory.mktemp("eih"), "eye-in-hand", 10, seed=5)


def mount_errors(camera: Camera, truth_folder: Path) -> tuple[float, float]:
    """(mm, deg) of the camera's mount (pose in the EE link's frame) against the session's truth."""
    truth = json.loads((truth_folder / "truth.json").read_text())
    assert camera.mount is not None and camera.mount.link == truth["link"]
    T, T_true = camera.mount.T_link_cam, np.array(truth["T_link_cam"])
    return 1000 * float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])), rotation_angle_deg(T[:3, :3].T @ T_true[:3, :3])


def test_eye_in_hand_recovers_a_rendered_sessions_mount(eih_capture: Capture, robot: RobotModel) -> None:
    """Camera on the hand, board on the table: OpenCV's calibrateHandEye, then our refinement on
    the board corners' reprojection (the session's own intrinsics)."""
    found = [detect_corners(read_image(p), BOARD) for p in eih_capture.images]
    keep = [i for i, f in enumerate(found) if f is not None]
    assert len(keep) >= 8  # the rendering keeps the fingers off the board
    corners, ids = [found[i][0] for i in keep], [found[i][1] for i in keep]
    intrinsics = eih_capture.camera.intrinsics_only()
    result = hand_eye_from_detections(intrinsics, robot, eih_capture.q[keep], corners, ids, BOARD, eye_in_hand=True)
    mm, deg = mount_errors(result.camera, eih_capture.folder)
    mm_cv, deg_cv = mount_errors(result.opencv_camera, eih_capture.folder)
    assert mm < 0.3 and deg < 0.03, (mm, deg)
    assert mm <= mm_cv and result.rms_px_refined <= result.rms_px_opencv and result.rms_px_refined < 0.2
    assert not result.camera.has_extrinsics and "panda_hand_tcp frame" in result.report()
    truth = json.loads((eih_capture.folder / "truth.json").read_text())
    np.testing.assert_allclose(
        result.T_ee_board, np.array(truth["T_world_board"]), atol=1e-3
    )  # the board, in the base frame


@pytest.fixture(scope="module")
def wrist_intr_capture(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    """An intrinsics session of a camera with the wrist camera's intrinsics (a fixed camera: the
    user holds the board in front of the wrist camera)."""
    from geoprop_fk.sim.calib_views import CALIB_CAMERA
    from geoprop_fk.sim.scene import CameraSpec, tabletop_layout

    spec = CameraSpec(CALIB_CAMERA.eye, CALIB_CAMERA.target, tabletop_layout("panda").wrist_camera.fovy_deg)
    return render_capture(tmp_path_factory.mktemp("wrist_intr"), "intrinsics", 12, seed=6, camera_spec=spec)


@pytest.fixture(scope="module")
def wrist_session(wrist_intr_capture: Capture) -> IntrinsicsResult:
    return calibrate_intrinsics(wrist_intr_capture.folder, BOARD)


def test_eye_in_hand_joint_refinement_recovers_the_focal_length_and_the_mount(
    eih_capture: Capture, wrist_session: IntrinsicsResult, robot: RobotModel
) -> None:
    """The intrinsics refined with both sessions (``--intrinsics-images`` with ``--eye-in-hand``):
    from a focal length 0.3% off, the fixed-intrinsics fit carries the error into the mount along
    the optical axis; the joint fit recovers the focal length and the mount."""
    found = [detect_corners(read_image(p), BOARD) for p in eih_capture.images]
    keep = [i for i, f in enumerate(found) if f is not None]
    corners, ids, q = [found[i][0] for i in keep], [found[i][1] for i in keep], eih_capture.q[keep]
    start = focal_length_off(wrist_session.camera, 0.003)
    fixed = hand_eye_from_detections(start, robot, q, corners, ids, BOARD, eye_in_hand=True)
    joint = hand_eye_from_detections(
        start, robot, q, corners, ids, BOARD, eye_in_hand=True, intrinsics_session=wrist_session
    )
    mm_fixed, deg_fixed = mount_errors(fixed.camera, eih_capture.folder)
    mm, deg = mount_errors(joint.camera, eih_capture.folder)
    assert mm_fixed > 0.5, mm_fixed  # 0.3% of a 0.3-0.5 m board depth
    assert mm < 0.5 and deg < 0.05 and mm < mm_fixed / 2, (mm, deg, mm_fixed, deg_fixed)
    assert abs(joint.camera.fx / eih_capture.camera.fx - 1) < 0.001
    assert joint.camera.mount is not None and not joint.camera.has_extrinsics
    assert not joint.intrinsics_fixed and fixed.intrinsics_fixed
    assert "intrinsics refined" in joint.report() and "intrinsics held fixed" in fixed.report()


def test_cli_handeye_eye_in_hand_writes_a_mounted_camera(
    tmp_path: Path, eih_capture: Capture, wrist_intr_capture: Capture, capsys: pytest.CaptureFixture
) -> None:
    intrinsics = Camera(eih_capture.camera.K, None, 640, 480, name="wrist").save(tmp_path / "wrist_intrinsics.yaml")
    out = tmp_path / "wrist.json"
    argv = ["calibrate", "handeye", "--eye-in-hand", "--images", str(eih_capture.folder)]
    argv += ["--joints", str(eih_capture.folder / "joints.json"), *ARGS_BOARD, "--out", str(out), "--quiet"]
    assert main([*argv, "--intrinsics", str(intrinsics), "--png", str(tmp_path / "view.png")]) == 0
    mm, deg = mount_errors(Camera.from_file(out), eih_capture.folder)
    assert mm < 0.3 and deg < 0.03 and (tmp_path / "view.png").is_file()
    out.unlink()
    capsys.readouterr()
    assert main([*argv, "--intrinsics-images", str(wrist_intr_capture.folder)]) == 0  # intrinsics refined too
    assert "intrinsics refined with the intrinsics session" in capsys.readouterr().out
    mm, deg = mount_errors(Camera.from_file(out), eih_capture.folder)
    assert mm < 0.5 and deg < 0.05, (mm, deg)
