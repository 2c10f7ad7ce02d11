"""Calibration tooling on rendered captures with known ground truth, and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.calibration import (
    CalibrationError,
    CharucoSpec,
    CheckerBoard,
    calibrate_hand_eye,
    calibrate_intrinsics,
    check_motion_diversity,
    detect_corners,
    extrinsics_from_board_pose,
    hand_eye_from_detections,
    parse_board,
)
from geoprop_fk.calibration.extrinsics import rotation_angle_deg
from geoprop_fk.camera import Camera
from geoprop_fk.camera.transforms import make_T, rotation_about_axis
from geoprop_fk.cli import main
from geoprop_fk.kinematics import RobotModel
from geoprop_fk.sim.calib_views import Capture, render_capture

BOARD = CheckerBoard(9, 6, 0.025)


@pytest.fixture(scope="module")
def intr_capture(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    return render_capture(tmp_path_factory.mktemp("intr"), "intrinsics", 20, seed=1)


@pytest.fixture(scope="module")
def he_capture(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    return render_capture(tmp_path_factory.mktemp("he"), "handeye", 12, seed=2)


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.from_spec("panda", dtype=torch.float64)


def pose_errors(camera: Camera, truth: Camera) -> tuple[float, float]:
    """(camera position error in mm, rotation error in degrees)."""
    mm = 1000 * float(np.linalg.norm(camera.position_world.numpy() - truth.position_world.numpy()))
    R, Rt = camera.T_cam_world.numpy()[:3, :3], truth.T_cam_world.numpy()[:3, :3]
    return mm, rotation_angle_deg(R.T @ Rt)


def fk_reprojection_rms(
    camera: Camera,
    robot: RobotModel,
    q: np.ndarray,
    T_ee_board: np.ndarray,
    corners: list[np.ndarray],
    ids: list[np.ndarray],
    arm: int = 0,
) -> float:
    """RMS (px) of the board corners put in the world by FK and ``T_ee_board`` and projected with
    ``cv2.projectPoints``: an independent recomputation of a hand-eye result's reported RMS."""
    import cv2

    T_world_ee = robot(torch.as_tensor(q, dtype=torch.float64)).matrix[:, arm].numpy()
    T = camera.T_cam_world.double().numpy()
    rvec = cv2.Rodrigues(T[:3, :3])[0]
    K, dist = camera.K.double().numpy(), camera.dist.double().numpy()
    errors = []
    for T_we, c, i in zip(T_world_ee, corners, ids, strict=True):
        obj = BOARD.object_points()[i]
        world = (T_we @ np.asarray(T_ee_board) @ np.c_[obj, np.ones(len(obj))].T).T[:, :3]
        uv, _ = cv2.projectPoints(world, rvec, T[:3, 3], K, dist)
        errors.append(uv.reshape(-1, 2) - c)
    return float(np.sqrt(np.mean(np.sum(np.concatenate(errors) ** 2, 1))))


def he_detections(capture: Capture) -> tuple[list[np.ndarray], list[np.ndarray]]:
    from geoprop_fk.calibration import read_image

    found = [detect_corners(read_image(p), BOARD) for p in capture.images]
    return [c for c, _ in found], [i for _, i in found]


def test_intrinsics_on_noise_free_renders(intr_capture: Capture) -> None:
    result = calibrate_intrinsics(intr_capture.folder, BOARD)
    truth = intr_capture.camera
    assert abs(result.camera.fx / truth.fx - 1) < 0.005 and abs(result.camera.fy / truth.fy - 1) < 0.005
    assert abs(result.camera.cx - truth.cx) < 1.0 and abs(result.camera.cy - truth.cy) < 1.0
    assert result.rms_px <= 0.3
    assert len(result.used) == 20 and set(result.std) == {"fx", "fy", "cx", "cy"} and 0 < result.coverage <= 1
    assert "RMS reprojection error" in result.report()


def test_rendered_corners_lie_on_their_true_projections(intr_capture: Capture) -> None:
    """The renders' corners are where the board model says: detected corners against the true
    camera's projection of the true board pose. A board whose dark squares stood proud of the
    plate moved each oblique view's corners together by up to 0.17 px (a per-view bias that
    ends up in the calibration); the flat board's is under 0.03 px."""
    from geoprop_fk.calibration import read_image

    biases, errors = [], []
    for path, T_world_board in zip(intr_capture.images, intr_capture.T_world_board, strict=True):
        corners, ids = detect_corners(read_image(path), BOARD)
        world = (T_world_board @ np.c_[BOARD.object_points(), np.ones(BOARD.n_corners)].T).T[:, :3]
        uv, _, _ = intr_capture.camera.project(world[ids])
        error = corners - np.asarray(uv)
        biases.append(float(np.linalg.norm(error.mean(0))))
        errors.append(error)
    rms = float(np.sqrt(np.mean(np.sum(np.concatenate(errors) ** 2, 1))))
    assert max(biases) < 0.05 and rms < 0.15, (max(biases), rms)


def test_extrinsics_from_a_board_at_a_known_pose(intr_capture: Capture) -> None:
    intrinsics = calibrate_intrinsics(intr_capture.folder, BOARD).camera
    camera, rms = extrinsics_from_board_pose(intrinsics, intr_capture.images[3], BOARD, intr_capture.T_world_board[3])
    mm, deg = pose_errors(camera, intr_capture.camera)
    assert rms < 0.3 and mm < 2.0 and deg < 0.1, (mm, deg)
    wrong = CheckerBoard(10, 7, 0.025)  # squares counted instead of inner corners
    with pytest.raises(CalibrationError, match="no 10x7 inner-corner checkerboard found .* show a 9x6 inner-corner"):
        extrinsics_from_board_pose(intrinsics, intr_capture.images[3], wrong, intr_capture.T_world_board[3])


def test_hand_eye_on_noise_free_renders(intr_capture: Capture, he_capture: Capture, robot: RobotModel) -> None:
    intrinsics = calibrate_intrinsics(intr_capture.folder, BOARD).camera
    result = calibrate_hand_eye(intrinsics, robot, he_capture.images, he_capture.q, BOARD)
    mm, deg = pose_errors(result.camera, he_capture.camera)
    assert mm < 2.0 and deg < 0.1, (mm, deg)
    # the reported RMS is the returned camera's, recomputed here through FK and OpenCV's projection
    corners, ids = he_detections(he_capture)
    rms = fk_reprojection_rms(result.camera, robot, he_capture.q, result.T_ee_board, corners, ids)
    assert rms == pytest.approx(result.rms_px_refined, rel=1e-6)
    # ... and the refinement moves the camera towards the rendered ground truth, not only the RMS down
    mm_cv, deg_cv = pose_errors(result.opencv_camera, he_capture.camera)
    assert mm < mm_cv and deg < deg_cv, (mm, deg, mm_cv, deg_cv)
    assert np.abs(result.T_ee_board[:3, 3] - he_capture.T_ee_board[:3, 3]).max() < 2e-3
    assert "mm" in result.report()


@pytest.mark.parametrize("method", ["tsai", "daniilidis"])
def test_hand_eye_with_other_closed_forms(
    method: str, intr_capture: Capture, he_capture: Capture, robot: RobotModel
) -> None:
    intrinsics = calibrate_intrinsics(intr_capture.folder, BOARD).camera
    corners, ids = he_detections(he_capture)
    result = hand_eye_from_detections(intrinsics, robot, he_capture.q, corners, ids, BOARD, method=method)
    mm, deg = pose_errors(result.camera, he_capture.camera)
    mm_cv, deg_cv = pose_errors(result.opencv_camera, he_capture.camera)
    assert mm < 2.0 and deg < 0.1 and mm_cv < 10.0, (method, mm, deg, mm_cv, deg_cv)


def _refused_or_far(fit: object, truth: Camera) -> bool:
    """Whether a hand-eye fit of mismatched data is refused (CalibrationError) or lands at least
    1 cm from the true camera."""
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a poor fit's warning
            result = fit()  # type: ignore[operator]
    except CalibrationError:
        return True
    return pose_errors(result.camera, truth)[0] > 10.0


def test_views_without_a_board_drop_their_own_joint_rows(
    tmp_path: Path, intr_capture: Capture, he_capture: Capture, robot: RobotModel
) -> None:
    """Blank views slipped in at the front, the middle and the end, with joint rows of their own:
    the result equals the one without them. Pairing the remaining images with the wrong rows
    (a shift by one) would put every board at another pose and fail the fit."""
    import cv2

    intrinsics = calibrate_intrinsics(intr_capture.folder, BOARD).camera
    clean = calibrate_hand_eye(intrinsics, robot, he_capture.images, he_capture.q, BOARD)
    blank = np.full((480, 640, 3), 90, np.uint8)
    images, rows = list(he_capture.images), list(he_capture.q)
    for position in (0, 6, len(images) + 1):
        path = tmp_path / f"blank_{position}.png"
        cv2.imwrite(str(path), blank)
        images.insert(position, path)
        rows.insert(position, robot.home().double().numpy() + 0.3)  # a pose no image shows
    with pytest.warns(UserWarning, match="no 9x6 inner-corner checkerboard found in .*blank_"):
        mixed = calibrate_hand_eye(intrinsics, robot, images, np.array(rows), BOARD)
    assert mixed.views == clean.views == len(he_capture.images)
    np.testing.assert_allclose(mixed.camera.T_cam_world.numpy(), clean.camera.T_cam_world.numpy(), atol=1e-9)
    # the check above can fail: the same images paired with rows shifted by one do not fit
    shifted = np.roll(he_capture.q, 1, axis=0)
    assert _refused_or_far(
        lambda: calibrate_hand_eye(intrinsics, robot, he_capture.images, shifted, BOARD), he_capture.camera
    )


def test_hand_eye_on_the_second_arm_of_a_two_armed_robot() -> None:
    """Synthetic exact corners of a board on Baxter's second arm: ``arm=1`` recovers the camera;
    the same corners read as the first arm's cannot be fitted."""
    import cv2

    baxter = RobotModel.from_spec("baxter", dtype=torch.float64)
    rng = np.random.default_rng(0)
    lo, hi = baxter.position_limits.numpy().T
    q = lo + (hi - lo) * rng.uniform(0.35, 0.65, (14, baxter.num_joints))
    T_world_ee = baxter(torch.as_tensor(q)).matrix[:, 1].numpy()
    T_ee_board = make_T(rotation_about_axis(np.array([1.0, 0.0, 0.0]), 0.4), np.array([0.0, 0.02, 0.08]))
    centre = T_world_ee[:, :3, 3].mean(0)
    eye = centre + np.array([1.6, -0.3, 0.6])
    z = (centre - eye) / np.linalg.norm(centre - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R_cam_world = np.stack([x, np.cross(z, x), z])
    T_cam_world = make_T(R_cam_world, -R_cam_world @ eye)
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    truth = Camera(K, T_cam_world, 640, 480)
    corners, ids = [], []
    obj = BOARD.object_points()
    for T_we in T_world_ee:
        world = (T_we @ T_ee_board @ np.c_[obj, np.ones(len(obj))].T).T[:, :3]
        uv, _ = cv2.projectPoints(world, cv2.Rodrigues(R_cam_world)[0], T_cam_world[:3, 3], K, None)
        corners.append(uv.reshape(-1, 2))
        ids.append(np.arange(len(obj)))
    camera = Camera(K, None, 640, 480)
    result = hand_eye_from_detections(camera, baxter, q, corners, ids, BOARD, arm=1)
    mm, deg = pose_errors(result.camera, truth)
    assert mm < 1e-3 and deg < 1e-4, (mm, deg)
    assert result.rms_px_refined < 1e-3
    assert _refused_or_far(lambda: hand_eye_from_detections(camera, baxter, q, corners, ids, BOARD, arm=0), truth)


def test_hand_eye_with_corner_and_joint_noise(intr_capture: Capture, he_capture: Capture, robot: RobotModel) -> None:
    from geoprop_fk.calibration import read_image

    intrinsics = calibrate_intrinsics(intr_capture.folder, BOARD).camera
    rng = np.random.default_rng(0)
    corners, ids = [], []
    for path in he_capture.images:
        c, i = detect_corners(read_image(path), BOARD)
        corners.append(c + rng.normal(0, 0.5, c.shape))
        ids.append(i)
    q = he_capture.q + rng.normal(0, 0.001, he_capture.q.shape)
    result = hand_eye_from_detections(intrinsics, robot, q, corners, ids, BOARD)
    mm, deg = pose_errors(result.camera, he_capture.camera)
    assert mm < 5.0 and deg < 0.3, (mm, deg)
    # the reported RMS is against the noisy corners the fit saw, through the noisy joint states
    rms = fk_reprojection_rms(result.camera, robot, q, result.T_ee_board, corners, ids)
    assert rms == pytest.approx(result.rms_px_refined, rel=1e-6) and 0.4 < rms < 1.5  # about the 0.5 px noise


def test_charuco_board_is_detected() -> None:
    import cv2

    spec = CharucoSpec(7, 5, 0.03, 0.022)
    image = spec.opencv_board().generateImage((700, 500), marginSize=20)
    corners, ids = detect_corners(image, spec)
    assert len(ids) == spec.n_corners and corners.shape == (spec.n_corners, 2)
    assert parse_board(str(Path(__file__).parent.parent / "calib" / "boards" / "charuco_7x5_30mm.yaml")) == spec
    del cv2


# ---------------------------------------------------------------- bad input
def test_images_without_board_are_skipped_with_a_warning(tmp_path: Path, intr_capture: Capture) -> None:
    import cv2

    for p in intr_capture.images[:6]:
        shutil.copy(p, tmp_path / p.name)
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((480, 640), 128, np.uint8))
    with pytest.warns(UserWarning, match=r"no 9x6 inner-corner checkerboard found in .*blank\.png"):
        result = calibrate_intrinsics(tmp_path, BOARD)
    assert result.skipped == ["blank.png"] and len(result.used) == 6


def test_too_few_views_and_wrong_board(tmp_path: Path, intr_capture: Capture) -> None:
    for p in intr_capture.images[:3]:
        shutil.copy(p, tmp_path / p.name)
    with pytest.raises(CalibrationError, match="found the board in 3 of 3 images; calibration needs at least 5"):
        calibrate_intrinsics(tmp_path, BOARD)
    with (
        pytest.raises(CalibrationError, match=r"the images show a 9x6 inner-corner board, not 10x7"),
        pytest.warns(UserWarning),
    ):
        calibrate_intrinsics(intr_capture.folder, CheckerBoard(10, 7, 0.025))
    with pytest.raises(CalibrationError, match="looks the same rotated by 180 degrees"):
        CheckerBoard(9, 7, 0.025)
    with pytest.raises(CalibrationError, match="COLSxROWS"):
        parse_board("nine-by-six", 0.025)
    with pytest.raises(CalibrationError, match="needs the square size"):
        parse_board("9x6")


def test_unreadable_images_are_skipped_by_name_and_hidden_copies_ignored(tmp_path: Path, intr_capture: Capture) -> None:
    """A corrupt file is skipped with a warning naming it (the others calibrate); macOS's ``._``
    copies are not images of the session; a folder of unreadable files says so."""
    from geoprop_fk.calibration.detect import list_images, read_image

    (tmp_path / "broken.png").write_bytes(b"not a png")
    with pytest.raises(CalibrationError, match=r"cannot read image file .*broken\.png"):
        read_image(tmp_path / "broken.png")
    with pytest.raises(CalibrationError, match="none of the image files"), pytest.warns(UserWarning, match="broken"):
        calibrate_intrinsics(tmp_path, BOARD)
    for p in intr_capture.images[:6]:
        shutil.copy(p, tmp_path / p.name)
    (tmp_path / "._view_000.png").write_bytes(b"\x00\x05\x16\x07")  # an AppleDouble file
    with pytest.warns(UserWarning, match=r"skipping 1 file\(s\) that cannot be read as images .*'broken.png'"):
        result = calibrate_intrinsics(tmp_path, BOARD)
    assert len(result.used) == 6 and result.skipped == ["broken.png"]
    assert "._view_000.png" not in [p.name for p in list_images(tmp_path)]


def test_images_are_listed_with_their_numbers_in_order(tmp_path: Path) -> None:
    """Hand-eye pairs images with joint rows in this order: img_2 before img_10."""
    from geoprop_fk.calibration.detect import list_images

    for name in ("img_10.png", "img_2.png", "img_1.jpg", "img_0.PNG", "notes.txt"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in list_images(tmp_path)] == ["img_0.PNG", "img_1.jpg", "img_2.png", "img_10.png"]


def test_mixed_image_sizes_name_the_files_of_each_size(tmp_path: Path) -> None:
    import cv2

    for name, shape in (("a.png", (480, 640)), ("b.png", (480, 640)), ("c.png", (240, 320))):
        cv2.imwrite(str(tmp_path / name), np.zeros(shape, np.uint8))
    with pytest.raises(CalibrationError, match=r"320x240: 1 image\(s\), e.g. \['c.png'\]; 640x480: 2 image\(s\)"):
        calibrate_intrinsics(tmp_path, BOARD)


def test_degenerate_hand_eye_motions_are_refused() -> None:
    base = make_T(np.diag([1.0, -1.0, -1.0]), [0.5, 0.0, 0.3])
    translations = np.array([base @ make_T(np.eye(3), [0.05 * i, 0.02 * i, 0.0]) for i in range(6)])
    with pytest.raises(CalibrationError, match="only translates"):
        check_motion_diversity(translations)
    one_axis = np.array([base @ make_T(rotation_about_axis([0, 0, 1], 0.2 * i), [0.03 * i, 0, 0]) for i in range(6)])
    with pytest.raises(CalibrationError, match="about one axis"):
        check_motion_diversity(one_axis)
    two_axes = np.array(
        [base @ make_T(rotation_about_axis([1, 0, 0] if i % 2 else [0, 0, 1], 0.2 * i), [0, 0, 0]) for i in range(6)]
    )
    check_motion_diversity(two_axes)


def test_mismatched_joint_states_and_images(he_capture: Capture, intr_capture: Capture, robot: RobotModel) -> None:
    camera = intr_capture.camera
    robot32 = RobotModel.from_spec("panda")  # a float32 model is fine: calibration runs in float64
    with pytest.raises(CalibrationError, match=r"got 11 joint states but 12 images"):
        hand_eye_from_detections(
            camera, robot32, he_capture.q[:11], [np.zeros((54, 2))] * 12, [np.arange(54)] * 12, BOARD
        )
    with pytest.raises(CalibrationError, match="got 12 images but 11 joint states"):
        calibrate_hand_eye(camera, robot, he_capture.images, he_capture.q[:11], BOARD)
    with pytest.raises(CalibrationError, match=r"joint states must be \(views, 8\)"):
        hand_eye_from_detections(
            camera, robot, he_capture.q[:, :7], [np.zeros((54, 2))] * 12, [np.arange(54)] * 12, BOARD
        )


def test_cli_writes_nothing_unless_calibration_succeeds(
    tmp_path: Path, intr_capture: Capture, he_capture: Capture
) -> None:
    out = tmp_path / "cam.json"
    assert (
        main(
            [
                "calibrate",
                "intrinsics",
                "--images",
                str(intr_capture.folder),
                "--board",
                "9x6",
                "--square",
                "0.025",
                "--out",
                str(out),
                "--png",
                str(tmp_path / "corners.png"),
            ]
        )
        == 0
    )
    assert Camera.from_file(out).width == 640 and (tmp_path / "corners.png").stat().st_size > 0
    before = out.read_text()
    few = tmp_path / "few"
    few.mkdir()
    for p in intr_capture.images[:2]:
        shutil.copy(p, few / p.name)
    assert (
        main(
            ["calibrate", "intrinsics", "--images", str(few), "--board", "9x6", "--square", "0.025", "--out", str(out)]
        )
        == 2
    )
    assert out.read_text() == before  # an existing file is left as it was
    assert (
        main(
            [
                "calibrate",
                "intrinsics",
                "--images",
                str(few),
                "--board",
                "9x6",
                "--square",
                "0.025",
                "--out",
                str(tmp_path / "new.json"),
            ]
        )
        == 2
    )
    assert not (tmp_path / "new.json").exists()
    he_out = tmp_path / "cam_he.json"
    joints = he_capture.folder / "joints.json"
    assert (
        main(
            [
                "calibrate",
                "handeye",
                "--images",
                str(he_capture.folder),
                "--joints",
                str(joints),
                "--intrinsics",
                str(out),
                "--board",
                "9x6",
                "--square",
                "0.025",
                "--out",
                str(he_out),
            ]
        )
        == 0
    )
    mm, deg = pose_errors(Camera.from_file(he_out), he_capture.camera)
    assert mm < 2.0 and deg < 0.1
    truth = json.loads((he_capture.folder / "truth.json").read_text())
    assert truth["kind"] == "handeye" and len(json.loads(joints.read_text())["q"]) == 12


def test_charuco_intrinsics_on_exact_synthetic_views() -> None:
    """ChArUco views made by warping the board image with known homographies H = K [r1 r2 t]."""
    import cv2

    from geoprop_fk.calibration import calibrate_intrinsics_from_detections

    spec = CharucoSpec(7, 5, 0.03, 0.022)
    px_per_m = 4000.0
    board_img = spec.opencv_board().generateImage((int(7 * 0.03 * px_per_m), int(5 * 0.03 * px_per_m)))
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    rng = np.random.default_rng(0)
    detections = {}
    for v in range(12):
        R = rotation_about_axis(rng.normal(size=3), np.radians(rng.uniform(10, 40)))
        t = np.array([rng.uniform(-0.12, 0.02), rng.uniform(-0.1, 0.0), rng.uniform(0.5, 0.8)])
        S = np.diag([1 / px_per_m, 1 / px_per_m, 1.0])  # board pixels -> metres
        H = K @ np.c_[R[:, :2], t] @ S
        img = cv2.warpPerspective(board_img, H, (640, 480), flags=cv2.INTER_AREA, borderValue=255)
        found = detect_corners(img, spec)
        if found is not None and len(found[1]) >= 12:
            detections[f"v{v}"] = found
    assert len(detections) >= 8
    result = calibrate_intrinsics_from_detections(detections, spec, (640, 480))
    # A plumbing check of the ChArUco path (the accuracy targets are measured on the checkerboard renders).
    assert abs(result.camera.fx / 600.0 - 1) < 0.015 and abs(result.camera.cx - 319.5) < 2.0 and result.rms_px < 0.5
