"""Camera extrinsics: from a board at a known pose (PnP), or hand-eye (eye-to-hand: camera fixed,
board on the gripper) from joint states and images, with differentiable refinement."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..boards import Board
from ..camera import Camera
from ..camera.transforms import invert_T, make_T
from ..exceptions import CalibrationError
from ..kinematics import RobotModel
from .detect import detect_corners, detect_in_files, read_image
from .intrinsics import IntrinsicsResult
from .refine import (
    JointRefinementResult,
    RefinementResult,
    hand_eye_rms_px,
    refine_hand_eye,
    refine_intrinsics_and_hand_eye,
)

#: Warn when the FK-predicted corners' RMS is this many times the RMS that a camera calibrated on
#: the same views reaches (intrinsics and a board pose per view fitted freely): the floor that
#: the detections allow, whatever intrinsics were given.
RMS_WARNING_RATIO = 3.0
#: A fit worse than either cannot come from good joint states and intrinsics (the board-pose
#: residual in mm is no criterion: PnP depth moves by millimetres with sub-pixel noise).
HOPELESS_RMS_PX = 10.0
HOPELESS_RESIDUAL_DEG = 5.0
#: OpenCV's closed-form hand-eye solvers (cv2.CALIB_HAND_EYE_<NAME>).
HAND_EYE_METHODS = ("tsai", "park", "horaud", "daniilidis")
HINT = (
    "check the joint order (joint_names in the joints file must name the values in each row), that each image pairs "
    "with its joint row (images in name order, numbers compared as numbers), the board's square size, and the "
    "intrinsics (a camera file calibrated for this camera at this image size)"
)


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
    found = detect_corners(gray, board, source=str(image) if isinstance(image, (str, Path)) else "the image")
    if found is None:
        from .intrinsics import wrong_board_hint

        where = image if isinstance(image, (str, Path)) else "the image"
        raise CalibrationError(f"no {board.describe()} found in {where}{wrong_board_hint([gray], board)}")
    T_cam_board, rms = board_pose_in_camera(camera, *found, board)
    return camera.with_extrinsics(T_cam_board @ invert_T(np.asarray(T_world_board, dtype=np.float64))), rms


def joints_moving_link(robot: RobotModel, arm: int = 0, step_rad: float = 0.1) -> list[str]:
    """Names of the joints that move arm ``arm``'s EE link (the link holding the board), in
    ``robot.joint_names`` order (e.g. the Panda's 7 arm joints, not its finger)."""
    q0 = robot.home().to(torch.float64)
    q = q0.repeat(robot.num_joints + 1, 1)
    q[1:] += step_rad * torch.eye(robot.num_joints, dtype=torch.float64)
    with torch.no_grad():
        T = robot(q.to(robot.dtype)).matrix[:, arm].double()
    moved = (T[1:] - T[0]).abs().flatten(1).amax(1) > 1e-9
    return [name for name, m in zip(robot.joint_names, moved.tolist(), strict=True) if m]


def joint_states_by_name(
    robot: RobotModel, joint_names: Sequence[str], q: np.ndarray, arm: int = 0, source: str = "joint states"
) -> np.ndarray:
    """Reorder logged joint states (V, len(joint_names)) into ``robot.joint_names`` order (V, J).

    Only the joints that move the board's link (:func:`joints_moving_link`) are required; the
    others (e.g. a gripper finger) take their home value when they are not logged.

    Raises:
        CalibrationError: unknown or duplicate names, missing joints that move the link, or a
            shape that does not match the names.
    """
    names = [str(n) for n in joint_names]
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != len(names):
        raise CalibrationError(
            f"{source}: q must be (views, {len(names)}) for joint_names {names}, got shape {q.shape}"
        )
    duplicates = sorted({n for n in names if names.count(n) > 1})
    unknown = [n for n in names if n not in robot.joint_names]
    if duplicates or unknown:
        raise CalibrationError(
            f"{source}: joint_names {names}: duplicate {duplicates}, unknown {unknown}; the robot's joints are "
            f"{robot.joint_names}"
        )
    needed = joints_moving_link(robot, arm)
    missing = [n for n in needed if n not in names]
    if missing:
        raise CalibrationError(
            f"{source}: joint_names {names} miss {missing}, which move the board's link "
            f"{robot.ee_links[arm]!r}; log every one of {needed}"
        )
    out = np.tile(robot.home().double().numpy(), (len(q), 1))
    for k, name in enumerate(names):
        out[:, robot.joint_names.index(name)] = q[:, k]
    return out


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
    """Hand-eye calibration, with residuals before and after refinement. Eye-to-hand: the camera
    (``T_cam_world`` = camera from robot base) and ``T_ee_board``, the board's pose on the gripper.
    Eye-in-hand: the camera mounted on the EE link (``camera.mount``, no world extrinsics) and
    ``T_ee_board`` the board's pose in the base frame."""

    camera: Camera
    T_ee_board: np.ndarray
    opencv_camera: Camera
    opencv_T_ee_board: np.ndarray
    residual_mm: float  # mean board-position disagreement, PnP vs FK prediction (after refinement)
    residual_deg: float
    rms_px_opencv: float
    rms_px_refined: float  # the returned camera's RMS (= rms_px_opencv without refinement)
    refinement: RefinementResult | JointRefinementResult | None
    views: int
    rms_px_pnp: float = float("nan")  # per-view PnP RMS with these intrinsics (free board pose per view)
    rms_px_free: float = float("nan")  # RMS of a camera calibrated on these views (the detections' floor)
    warnings: list[str] = field(default_factory=list)
    board_depth_m: float = float("nan")  # mean depth of the board's centre in the camera over the views
    intrinsics_fixed: bool = True  # the given intrinsics were kept (not refined with the views)

    def report(self) -> str:
        stage = "refined" if self.refinement is not None else "not refined"
        lines = [
            f"views {self.views}; reprojection RMS of FK-predicted corners: OpenCV {self.rms_px_opencv:.3f} px -> "
            f"{stage} {self.rms_px_refined:.3f} px (per-view PnP with these intrinsics {self.rms_px_pnp:.3f} px; "
            f"a camera calibrated on these views {self.rms_px_free:.3f} px)",
            f"residuals (PnP board pose vs FK prediction): {self.residual_mm:.2f} mm, {self.residual_deg:.3f} deg (mean)",
            f"camera position in the base frame: {np.round(self.camera.position_world.numpy(), 4).tolist()} m"
            if self.camera.mount is None
            else f"camera position in the {self.camera.mount.link} frame: "
            f"{np.round(self.camera.mount.T_link_cam[:3, 3], 4).tolist()} m",
        ]
        joint = isinstance(self.refinement, JointRefinementResult)
        if self.intrinsics_fixed and np.isfinite(self.board_depth_m):
            # A focal length too long by a fraction e puts the camera e x depth too far back (Z = f S / s
            # for a board of size S seen s px wide): the intrinsics' error ends up in the position,
            # along the optical axis (BENCHMARKS.md).
            mm_per_tenth_percent = self.board_depth_m  # 0.1% of D metres is D mm
            remedy = (
                "the refinement with the intrinsics session did not lower the hand-eye RMS and was not kept"
                if joint
                else "refining with an intrinsics session, --intrinsics-images, removes it"
            )
            lines.append(
                f"intrinsics held fixed: each 0.1% of focal-length error moves the camera by {mm_per_tenth_percent:.2f} "
                f"mm along its optical axis (a focal length too long puts it too far from the board) at the "
                f"views' mean board depth of {self.board_depth_m:.2f} m; {remedy}"
            )
        if joint and not self.intrinsics_fixed:
            c = self.camera
            lines.append(
                f"intrinsics refined with the intrinsics session (its RMS {self.refinement.rms_intrinsics_before_px:.3f} -> "
                f"{self.refinement.rms_intrinsics_after_px:.3f} px): fx = {c.fx:.2f}, fy = {c.fy:.2f}, cx = {c.cx:.2f}, cy = {c.cy:.2f}"
            )
        lines += [f"WARNING: {w}" for w in self.warnings]
        return "\n".join(lines)


def _free_camera_rms_px(camera: Camera, corners: list[np.ndarray], ids: list[np.ndarray], board: Board) -> float:
    """RMS (px) of ``cv2.calibrateCamera`` on the given views, started from ``camera``'s
    intrinsics (k1, k2 free, as the intrinsics calibration): what the detections allow."""
    import cv2

    obj = [board.object_points()[i].astype(np.float32) for i in ids]
    img = [c.astype(np.float32) for c in corners]
    dist = camera.dist.numpy() if camera.dist is not None else np.zeros(5)
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    rms, *_ = cv2.calibrateCamera(obj, img, camera.size, camera.K.numpy().copy(), dist.copy(), flags=flags)
    return float(rms)


def _mean_pose(Ts: Sequence[np.ndarray]) -> np.ndarray:
    U, _, Vt = np.linalg.svd(sum(T[:3, :3] for T in Ts))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return make_T(R, np.mean([T[:3, 3] for T in Ts], 0))


def _mean_board_depth_m(T_cam_board: Sequence[np.ndarray], board: Board) -> float:
    """Mean z of the board's centre in the camera frame over the views (m)."""
    centre = board.object_points().mean(0)
    return float(np.mean([(T[:3, :3] @ centre + T[:3, 3])[2] for T in T_cam_board]))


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
    intrinsics_session: IntrinsicsResult | None = None,
    eye_in_hand: bool = False,
) -> HandEyeResult:
    """Eye-to-hand (or ``eye_in_hand``) calibration from detected corners and joint states (one
    per view). Eye-in-hand: the camera on the EE link, the board fixed in the base frame; the
    result is ``camera`` mounted on ``robot.ee_links[arm]`` (``result.camera.mount``).

    OpenCV's ``calibrateHandEye`` (``method``), then LM on the FK-predicted corners' reprojection
    error (``refine``; ``refine_intrinsics`` also frees fx, fy, cx, cy). With
    ``intrinsics_session`` (the :class:`IntrinsicsResult` of a board session of the same camera)
    the intrinsics and extrinsics are refined over both sessions together (the most accurate
    path, BENCHMARKS.md). A refined answer is kept only when it lowers the hand-eye RMS.

    Raises:
        CalibrationError: mismatched inputs, degenerate motions, or a hopeless fit (the joint
            states and images do not describe one rigid set-up: wrong joint order or intrinsics).

    A fit whose RMS is several times what the intrinsics reach per view is returned with a
    warning (``result.warnings``, also issued as a ``UserWarning``).
    """
    import warnings as warnings_module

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
    pnp = [board_pose_in_camera(camera, c, i, board) for c, i in zip(corners, ids, strict=True)]
    T_cam_board, rms_views = [T for T, _ in pnp], [rms for _, rms in pnp]
    # The fit's "link" poses L (the frame the camera's extrinsics are in, to the board's): FK for
    # eye-to-hand (camera from base, board on the EE), FK^-1 for eye-in-hand (camera from EE,
    # board in the base frame). OpenCV's "gripper2base" is L^-1 in both, and its answer X^-1.
    T_ee_base = [invert_T(T) for T in T_base_ee]
    T_link = np.array(T_ee_base) if eye_in_hand else T_base_ee
    T_link_inv = list(T_base_ee) if eye_in_hand else T_ee_base
    if method not in HAND_EYE_METHODS:
        raise CalibrationError(f"unknown hand-eye method {method!r}; choose one of {sorted(HAND_EYE_METHODS)}")
    R_cam2base, t_cam2base = cv2.calibrateHandEye(
        [T[:3, :3] for T in T_link_inv],
        [T[:3, 3] for T in T_link_inv],
        [T[:3, :3] for T in T_cam_board],
        [T[:3, 3] for T in T_cam_board],
        method=getattr(cv2, f"CALIB_HAND_EYE_{method.upper()}"),
    )
    R_cam2base = np.asarray(R_cam2base, dtype=np.float64)
    if not np.all(np.isfinite(R_cam2base)) or np.linalg.det(R_cam2base) < 0.5:
        raise CalibrationError(
            f"hand-eye fit failed: OpenCV's calibrateHandEye ({method}) returned no rotation "
            f"(det = {np.linalg.det(R_cam2base):+.3f}): the joint states do not explain the board's motions; {HINT}"
        )
    T_base_cam = make_T(R_cam2base, t_cam2base.reshape(-1))
    T_cam_base = invert_T(T_base_cam)
    T_ee_board = _mean_pose([T_link_inv[i] @ T_base_cam @ T_cam_board[i] for i in range(len(q))])
    opencv_camera = camera.with_extrinsics(T_cam_base)
    result_camera, result_board = opencv_camera, T_ee_board
    refinement: RefinementResult | JointRefinementResult | None = None
    views = (robot, q, corners, ids, board.object_points())  # the hand-eye views, as the refinements take them
    rms_cv = hand_eye_rms_px(*views, opencv_camera, T_ee_board, arm, eye_in_hand)
    rms_result = rms_cv
    if refine and intrinsics_session is not None:
        names = intrinsics_session.used
        missing = [k for k in names if k not in intrinsics_session.detections or k not in intrinsics_session.extrinsics]
        if missing:
            raise CalibrationError(f"intrinsics session: no detections/board poses for views {missing}")
        # Extrinsics first (fixed intrinsics): a start close to the optimum, and the hand-eye
        # residual scale (detection plus joint-reading noise) that weighs the two sessions.
        start = refine_hand_eye(
            *views, camera, T_cam_base, T_ee_board, False, arm, verbose=verbose, eye_in_hand=eye_in_hand
        )
        if start.rms_after_px > start.rms_before_px:
            start = RefinementResult(T_cam_base, T_ee_board, camera.K.numpy(), rms_cv, rms_cv, 0)
        refinement = refine_intrinsics_and_hand_eye(
            *views,
            camera,
            start.T_cam_base,
            start.T_ee_board,
            [intrinsics_session.detections[k][0] for k in names],
            [intrinsics_session.detections[k][1] for k in names],
            [intrinsics_session.extrinsics[k] for k in names],
            arm,
            verbose=verbose,
            sigma_px=(max(start.rms_after_px, 1e-3), max(intrinsics_session.rms_px, 1e-3)),
            eye_in_hand=eye_in_hand,
        )
        if refinement.rms_after_px <= rms_cv:
            result_camera, result_board = refinement.camera, refinement.T_ee_board
            rms_result = refinement.rms_after_px
        elif start.rms_after_px < rms_cv:  # the joint fit did not help: the extrinsics-only refinement
            result_camera, result_board = camera.with_extrinsics(start.T_cam_base), start.T_ee_board
            rms_result = start.rms_after_px
    elif refine:
        refinement = refine_hand_eye(
            *views, camera, T_cam_base, T_ee_board, refine_intrinsics, arm, verbose=verbose, eye_in_hand=eye_in_hand
        )
        if refinement.rms_after_px <= refinement.rms_before_px:  # never worse than OpenCV's answer
            K = refinement.K if refine_intrinsics else camera.K.numpy()
            result_camera = Camera(K, refinement.T_cam_base, camera.width, camera.height, camera.dist, camera.name)
            result_board = refinement.T_ee_board
            rms_result = refinement.rms_after_px
    intrinsics_fixed = bool(torch.equal(result_camera.K, camera.K))
    if not intrinsics_fixed:  # the board poses with the refined intrinsics
        T_cam_board = [board_pose_in_camera(result_camera, c, i, board)[0] for c, i in zip(corners, ids, strict=True)]
    mm, deg = _pose_residuals(result_camera.T_cam_world.numpy(), result_board, T_link, T_cam_board)
    if rms_result > HOPELESS_RMS_PX or deg > HOPELESS_RESIDUAL_DEG:
        raise CalibrationError(
            f"hand-eye fit failed: the FK-predicted board corners are {rms_result:.1f} px RMS off the detections and "
            f"the board poses disagree by {mm:.1f} mm / {deg:.2f} deg per view (limits {HOPELESS_RMS_PX:g} px, "
            f"{HOPELESS_RESIDUAL_DEG:g} deg); {HINT}"
        )
    rms_pnp = float(np.sqrt(np.mean([r**2 for r in rms_views])))
    rms_free = _free_camera_rms_px(camera, corners, ids, board)
    notes = []
    if rms_result > RMS_WARNING_RATIO * rms_free:
        notes.append(
            f"the hand-eye reprojection RMS {rms_result:.3f} px is {rms_result / rms_free:.1f}x the {rms_free:.3f} px "
            f"that a camera calibrated on these very views reaches (residuals {mm:.2f} mm, {deg:.3f} deg per view); "
            f"the result is likely off by millimetres: {HINT}"
        )
    for note in notes:
        warnings_module.warn(note, stacklevel=2)
    if eye_in_hand:  # X = T_cam_ee: the camera sits at X^-1 on the EE link
        ee_link = robot.ee_links[arm]
        result_camera = result_camera.intrinsics_only().mounted(ee_link, invert_T(result_camera.T_cam_world.numpy()))
        opencv_camera = opencv_camera.intrinsics_only().mounted(ee_link, invert_T(opencv_camera.T_cam_world.numpy()))
    return HandEyeResult(
        result_camera,
        result_board,
        opencv_camera,
        T_ee_board,
        mm,
        deg,
        rms_cv,
        rms_result,
        refinement,
        len(q),
        rms_pnp,
        rms_free,
        notes,
        _mean_board_depth_m(T_cam_board, board),
        intrinsics_fixed,
    )


def calibrate_hand_eye(
    camera: Camera,
    robot: RobotModel,
    images: Sequence[str | Path],
    q: np.ndarray,
    board: Board,
    progress: bool = False,
    **kwargs: object,
) -> HandEyeResult:
    """Eye-to-hand calibration from image files and the joint states they were taken at.

    Views where no board is found are dropped with a warning (with their joint states);
    ``progress`` shows a progress bar over the corner detection. ``kwargs``: as
    :func:`hand_eye_from_detections`.
    """
    q = np.asarray(q, dtype=np.float64)
    if len(images) != len(q):
        raise CalibrationError(f"got {len(images)} images but {len(q)} joint states; they must pair one to one")
    paths = [Path(p) for p in images]
    found = detect_in_files(paths, board, progress=progress)  # warns about (and skips) views without a board
    keep = [i for i, p in enumerate(paths) if p in found]
    corners = [found[paths[i]][0] for i in keep]
    ids = [found[paths[i]][1] for i in keep]
    return hand_eye_from_detections(camera, robot, q[keep], corners, ids, board, **kwargs)  # type: ignore[arg-type]
