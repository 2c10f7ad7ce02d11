"""Camera extrinsics: from a board at a known pose (PnP), or hand-eye (eye-to-hand: camera fixed,
board on the gripper) from joint states and images, with differentiable refinement."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..camera import Camera
from ..camera.transforms import invert_T, make_T
from ..kinematics import RobotModel
from .boards import Board, CalibrationError
from .detect import detect_corners, read_image
from .refine import RefinementResult, refine_hand_eye


def board_pose_in_camera(
    camera: Camera, corners: np.ndarray, ids: np.ndarray, board: Board
) -> tuple[np.ndarray, float]:
    """``T_cam_board`` (4, 4) by PnP and its RMS reprojection error (px)."""
    import cv2

    obj = board.object_points()[ids]
    K, dist = camera.K.numpy(), (camera.dist.numpy() if camera.dist is not None else np.zeros(5))
    ok, rvec, tvec = cv2.solvePnP(obj, corners, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("solvePnP failed on the detected board corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, corners, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - corners) ** 2, 1))))
    return make_T(cv2.Rodrigues(rvec)[0], tvec.reshape(-1)), rms


def extrinsics_from_board_pose(
    camera: Camera, image: str | Path | np.ndarray, board: Board, T_world_board: np.ndarray
) -> tuple[Camera, float]:
    """The camera's ``T_cam_world`` from one image of a board at a known pose in the world.

    Returns the calibrated camera and the RMS reprojection error (px).
    """
    gray = read_image(image) if isinstance(image, (str, Path)) else image
    found = detect_corners(gray, board)
    if found is None:
        raise CalibrationError(f"no board found in {image if isinstance(image, (str, Path)) else 'the image'}")
    T_cam_board, rms = board_pose_in_camera(camera, *found, board)
    return camera.with_extrinsics(T_cam_board @ invert_T(np.asarray(T_world_board, dtype=np.float64))), rms


def rotation_angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def check_motion_diversity(T_base_ee: np.ndarray, min_angle_deg: float = 3.0) -> None:
    """Refuse hand-eye data whose relative motions cannot determine the calibration.

    Raises:
        CalibrationError: pure translations (no relative rotation above ``min_angle_deg``), or
            rotations about one axis only (AX = XB is then under-determined).
    """
    axes = []
    for i in range(len(T_base_ee)):
        for j in range(i + 1, len(T_base_ee)):
            R = T_base_ee[i, :3, :3].T @ T_base_ee[j, :3, :3]
            angle = rotation_angle_deg(R)
            if angle >= min_angle_deg:
                w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
                if np.linalg.norm(w) > 1e-9:
                    axes.append(w / np.linalg.norm(w))
    if not axes:
        raise CalibrationError(
            f"degenerate hand-eye motions: the gripper only translates (no relative rotation above {min_angle_deg} deg); rotate it about at least two axes"
        )
    s = np.linalg.svd(np.array(axes), compute_uv=False)
    if len(s) < 2 or s[1] < 0.15 * s[0]:
        raise CalibrationError(
            "degenerate hand-eye motions: all rotations are about one axis; rotate the gripper about at least two different axes"
        )


@dataclass
class HandEyeResult:
    """Eye-to-hand calibration: the camera (``T_cam_world`` = camera from robot base) and the
    board's pose on the gripper, with residuals before and after refinement."""

    camera: Camera
    T_ee_board: np.ndarray
    opencv_camera: Camera
    opencv_T_ee_board: np.ndarray
    residual_mm: float  # mean board-position disagreement, PnP vs FK prediction (after refinement)
    residual_deg: float
    rms_px_opencv: float
    rms_px_refined: float
    refinement: RefinementResult | None
    views: int

    def report(self) -> str:
        return "\n".join(
            [
                f"views {self.views}; reprojection RMS of FK-predicted corners: OpenCV {self.rms_px_opencv:.3f} px -> refined {self.rms_px_refined:.3f} px",
                f"residuals (PnP board pose vs FK prediction): {self.residual_mm:.2f} mm, {self.residual_deg:.3f} deg (mean)",
                f"camera position in the base frame: {np.round(self.camera.position_world.numpy(), 4).tolist()} m",
            ]
        )


def _mean_pose(Ts: Sequence[np.ndarray]) -> np.ndarray:
    U, _, Vt = np.linalg.svd(sum(T[:3, :3] for T in Ts))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return make_T(R, np.mean([T[:3, 3] for T in Ts], 0))


def _pose_residuals(
    T_cam_base: np.ndarray, T_ee_board: np.ndarray, T_base_ee: np.ndarray, T_cam_board: list[np.ndarray]
) -> tuple[float, float]:
    mm, deg = [], []
    for T_be, T_cb in zip(T_base_ee, T_cam_board, strict=True):
        pred = T_cam_base @ T_be @ T_ee_board
        mm.append(1000 * np.linalg.norm(pred[:3, 3] - T_cb[:3, 3]))
        deg.append(rotation_angle_deg(pred[:3, :3].T @ T_cb[:3, :3]))
    return float(np.mean(mm)), float(np.mean(deg))


def hand_eye_from_detections(
    camera: Camera,
    robot: RobotModel,
    q: np.ndarray,
    corners: list[np.ndarray],
    ids: list[np.ndarray],
    board: Board,
    arm: int = 0,
    refine: bool = True,
    refine_intrinsics: bool = False,
    method: str = "park",
    verbose: bool = False,
) -> HandEyeResult:
    """Eye-to-hand calibration from detected corners and joint states (one per view)."""
    import cv2

    q = np.asarray(q, dtype=np.float64)
    if robot.dtype != torch.float64:  # calibration runs in float64 whatever the caller's model is
        import copy

        robot = copy.deepcopy(robot).to(torch.float64)
    if q.ndim != 2 or q.shape[1] != robot.num_joints:
        raise CalibrationError(
            f"joint states must be (views, {robot.num_joints}) in the order {robot.joint_names}, got {q.shape}"
        )
    if len(q) != len(corners) or len(corners) != len(ids):
        raise CalibrationError(
            f"got {len(q)} joint states but {len(corners)} images with a board; they must pair one to one"
        )
    if len(q) < 3:
        raise CalibrationError(f"hand-eye calibration needs at least 3 views with the board, got {len(q)}")
    T_base_ee = robot(torch.as_tensor(q)).matrix[:, arm].numpy()
    check_motion_diversity(T_base_ee)
    T_cam_board = [board_pose_in_camera(camera, c, i, board)[0] for c, i in zip(corners, ids, strict=True)]
    # Eye-to-hand: feed base->gripper (inverse FK) as "gripper2base"; the result is cam->base.
    T_ee_base = [invert_T(T) for T in T_base_ee]
    methods = {
        "tsai": cv2.CALIB_HAND_EYE_TSAI,
        "park": cv2.CALIB_HAND_EYE_PARK,
        "horaud": cv2.CALIB_HAND_EYE_HORAUD,
        "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
    }
    if method not in methods:
        raise CalibrationError(f"unknown hand-eye method {method!r}; choose one of {sorted(methods)}")
    R_cam2base, t_cam2base = cv2.calibrateHandEye(
        [T[:3, :3] for T in T_ee_base],
        [T[:3, 3] for T in T_ee_base],
        [T[:3, :3] for T in T_cam_board],
        [T[:3, 3] for T in T_cam_board],
        method=methods[method],
    )
    T_base_cam = make_T(R_cam2base, t_cam2base.reshape(-1))
    T_cam_base = invert_T(T_base_cam)
    T_ee_board = _mean_pose([T_ee_base[i] @ T_base_cam @ T_cam_board[i] for i in range(len(q))])
    opencv_camera = camera.with_extrinsics(T_cam_base)
    result_camera, result_board, refinement = opencv_camera, T_ee_board, None
    if refine:
        refinement = refine_hand_eye(
            robot,
            q,
            corners,
            ids,
            board.object_points(),
            camera,
            T_cam_base,
            T_ee_board,
            refine_intrinsics,
            arm,
            verbose=verbose,
        )
        if refinement.rms_after_px <= refinement.rms_before_px:  # never worse than OpenCV's answer
            K = refinement.K if refine_intrinsics else camera.K.numpy()
            result_camera = Camera(K, refinement.T_cam_base, camera.width, camera.height, camera.dist, camera.name)
            result_board = refinement.T_ee_board
    mm, deg = _pose_residuals(result_camera.T_cam_world.numpy(), result_board, T_base_ee, T_cam_board)
    rms_cv = refinement.rms_before_px if refinement else float("nan")
    rms_ref = refinement.rms_after_px if refinement else rms_cv
    return HandEyeResult(
        result_camera, result_board, opencv_camera, T_ee_board, mm, deg, rms_cv, rms_ref, refinement, len(q)
    )


def calibrate_hand_eye(
    camera: Camera,
    robot: RobotModel,
    images: Sequence[str | Path],
    q: np.ndarray,
    board: Board,
    **kwargs: object,
) -> HandEyeResult:
    """Eye-to-hand calibration from image files and the joint states they were taken at.

    Views where no board is found are dropped with a warning (with their joint states).
    """
    import warnings

    q = np.asarray(q, dtype=np.float64)
    if len(images) != len(q):
        raise CalibrationError(f"got {len(images)} images but {len(q)} joint states; they must pair one to one")
    corners, ids, keep = [], [], []
    for i, path in enumerate(images):
        found = detect_corners(read_image(path), board)
        if found is None:
            warnings.warn(f"no board found in {path}; skipping it and its joint state", stacklevel=2)
            continue
        corners.append(found[0])
        ids.append(found[1])
        keep.append(i)
    return hand_eye_from_detections(camera, robot, q[keep], corners, ids, board, **kwargs)  # type: ignore[arg-type]
