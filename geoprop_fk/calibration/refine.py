"""Levenberg-Marquardt in torch: minimise the reprojection error of FK-predicted board corners.

Residuals r(theta) = project(T_cam_base(theta) @ FK(q_i) @ T_ee_board(theta) @ p_k) - uv_ik over
all views i and detected corners k; theta = updates of T_cam_base and T_ee_board (a rotation
vector applied on the left of the rotation, and an additive translation), optionally
(fx, fy, cx, cy). The Jacobian comes from
autograd through our FK and projection, the step from (J^T J + lambda diag) delta = -J^T r.

:func:`refine_intrinsics_and_hand_eye` adds the views of an intrinsics session (board held in
front of the same camera, one free board pose per view) to the same problem and frees the
intrinsics (fx, fy, cx, cy and the distortion terms the intrinsics calibration estimated): the
hand-eye views alone leave the intrinsics poorly determined, the board views alone leave their
bias in the extrinsics; fitted together, both sessions constrain one camera.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..camera import Camera
from ..camera.mount import invert_rigid
from ..camera.projection import distort, project_points
from ..exceptions import CalibrationError
from ..kinematics import RobotModel


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrices ``[v]x`` (differentiable, vmap-able)."""
    z = torch.zeros_like(v[..., 0])
    x, y, w = v.unbind(-1)
    return torch.stack((z, -w, y, w, z, -x, -y, x, z), -1).reshape(*v.shape[:-1], 3, 3)


def _rotvec_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula R = I + A [w]x + B [w]x^2, smooth at w = 0 (Taylor series there).

    Written out because pytorch3d-style conversions differentiate ||w||, whose gradient at the
    LM linearisation point w = 0 is undefined (they return 0, which freezes the rotation).
    """
    th2 = w @ w
    small = th2 < 1e-8
    th2_safe = torch.where(small, torch.ones_like(th2), th2)
    th = torch.sqrt(th2_safe)
    A = torch.where(small, 1 - th2 / 6 + th2 * th2 / 120, torch.sin(th) / th)
    B = torch.where(small, 0.5 - th2 / 24 + th2 * th2 / 720, (1 - torch.cos(th)) / th2_safe)
    K = _skew(w)
    return torch.eye(3, dtype=w.dtype) + A * K + B * (K @ K)


#: :func:`_rotvec_to_matrix` for a batch of rotation vectors (N, 3) -> (N, 3, 3) (the same values per row).
_rotvec_to_matrices = torch.func.vmap(_rotvec_to_matrix)


def _shifted_K(K0: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """``K0`` (3, 3) with fx, fy, cx, cy moved by ``d`` (4,) (differentiable in ``d``)."""
    row0 = torch.stack((K0[0, 0] + d[0], K0[0, 1], K0[0, 2] + d[2]))
    row1 = torch.stack((K0[1, 0], K0[1, 1] + d[1], K0[1, 2] + d[3]))
    return torch.stack((row0, row1, K0[2]))


def _update(T0: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    """exp-like update: R = R(w) R0, t = t0 + v (xi = [w, v])."""
    R = _rotvec_to_matrix(xi[:3]) @ T0[:3, :3]
    t = T0[:3, 3] + xi[3:]
    top = torch.cat((R, t[:, None]), 1)
    return torch.cat((top, torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=T0.dtype)), 0)


@dataclass
class RefinementResult:
    T_cam_base: np.ndarray
    T_ee_board: np.ndarray
    K: np.ndarray
    rms_before_px: float
    rms_after_px: float
    iterations: int


def refine_hand_eye(
    robot: RobotModel,
    q: np.ndarray,
    corners: list[np.ndarray],
    ids: list[np.ndarray],
    board_points: np.ndarray,
    camera: Camera,
    T_cam_base: np.ndarray,
    T_ee_board: np.ndarray,
    refine_intrinsics: bool = False,
    arm: int = 0,
    max_iterations: int = 50,
    verbose: bool = False,
    eye_in_hand: bool = False,
) -> RefinementResult:
    """LM refinement of eye-to-hand extrinsics (and optionally the pinhole intrinsics).

    Args:
        robot: float64 RobotModel; q: (V, J) joint states of the views.
        corners / ids: detected corners (N_i, 2) and their board indices per view.
        board_points: (N, 3) board-frame corners.
        camera: intrinsics (and distortion, kept fixed).
        T_cam_base / T_ee_board: initial estimates (4, 4).
        eye_in_hand: the camera on the EE and the board fixed in the base frame: the same
            problem with the FK poses inverted, ``T_cam_base`` then ``T_cam_ee`` and ``T_ee_board``
            ``T_base_board`` (``p_cam = T_cam_ee FK(q)^-1 T_base_board p``).
    """
    dt = torch.float64
    T_ee = _link_poses(robot, q, arm, eye_in_hand)
    pts = torch.as_tensor(board_points, dtype=dt)
    view_idx = torch.cat([torch.full((len(i),), v, dtype=torch.long) for v, i in enumerate(ids)])
    pt_idx = torch.as_tensor(np.concatenate(ids), dtype=torch.long)
    target = torch.as_tensor(np.concatenate(corners), dtype=dt)
    p_board = torch.cat((pts[pt_idx], torch.ones(len(pt_idx), 1, dtype=dt)), 1)  # (M, 4)
    T_cam0, T_board0 = torch.as_tensor(T_cam_base, dtype=dt), torch.as_tensor(T_ee_board, dtype=dt)
    K0 = camera.K.detach().clone()
    dist = camera.dist.detach() if camera.dist is not None else None
    n = 12 + (4 if refine_intrinsics else 0)

    def residual(theta: torch.Tensor) -> torch.Tensor:
        T_cam = _update(T_cam0, theta[:6])
        T_board = _update(T_board0, theta[6:12])
        K = _shifted_K(K0, theta[12:16]) if refine_intrinsics else K0
        world = (T_ee[view_idx] @ (T_board @ p_board.T).T[..., None])[..., 0]  # (M, 4)
        uv, _, _ = project_points(world[:, :3], K, T_cam, camera.width, camera.height, dist)
        return (uv - target).reshape(-1)

    theta, cost0, cost, it = levenberg_marquardt(residual, n, max_iterations, verbose, "LM", len(target))
    rms_before = float(np.sqrt(cost0 / len(target)))
    with torch.no_grad():
        T_cam = _update(T_cam0, theta[:6]).numpy()
        T_board = _update(T_board0, theta[6:12]).numpy()
        K = _shifted_K(K0, theta[12:16]) if refine_intrinsics else K0.clone()
    return RefinementResult(T_cam, T_board, K.numpy(), rms_before, float(np.sqrt(cost / len(target))), it)


def levenberg_marquardt(
    residual: Callable[[torch.Tensor], torch.Tensor],
    n_params: int,
    max_iterations: int = 50,
    verbose: bool = False,
    label: str = "LM",
    n_points: int | None = None,
    tolerance: float = 1e-10,
    jacobian: Callable[[torch.Tensor], torch.Tensor] | None = None,
    unit: str = "px",
) -> tuple[torch.Tensor, float, float, int]:
    """Minimise ``|residual(theta)|^2`` from theta = 0 (float64, forward-mode Jacobian).

    Stops when a step lowers the cost by less than ``tolerance`` times the cost (or none
    lowers it). Returns (theta, cost before, cost after, iterations); ``verbose`` prints the RMS
    per iteration over ``n_points`` 2-D residuals, in ``unit`` (px; "sigma" for residuals
    divided by their session's RMS). ``jacobian(theta)`` (M, n) replaces the dense forward-mode
    Jacobian (e.g. one that uses the problem's sparsity).
    """
    n_points = n_points or 1
    jacobian = jacobian or torch.func.jacfwd(residual)
    theta = torch.zeros(n_params, dtype=torch.float64)
    r = residual(theta)
    cost = cost0 = float(r @ r)
    lam, it = 1e-3, 0
    for it in range(1, max_iterations + 1):
        J = jacobian(theta)
        JtJ, Jtr = J.T @ J, J.T @ r
        improved, cost_new = False, cost
        for _ in range(10):
            step = torch.linalg.solve(JtJ + lam * torch.diag(torch.diag(JtJ) + 1e-9), -Jtr)
            r_new = residual(theta + step)
            cost_new = float(r_new @ r_new)
            if cost_new < cost:
                theta, r, lam, improved = theta + step, r_new, max(lam / 3, 1e-9), True
                break
            lam *= 5
        if verbose:
            print(f"  {label} iteration {it}: RMS {np.sqrt(float(r @ r) / n_points):.4f} {unit}, lambda {lam:.1e}")
        done = not improved or (cost - cost_new) < tolerance * max(cost, 1e-30)
        cost = float(r @ r)
        if done:
            break
    return theta, cost0, cost, it


def _link_poses(robot: RobotModel, q: np.ndarray, arm: int, eye_in_hand: bool) -> torch.Tensor:
    """The per-view poses (V, 4, 4) between the camera's and the board's frames: FK (eye-to-hand:
    the board on the EE, in the base frame) or its rigid inverse (eye-in-hand: the board in the
    base frame, seen from the EE)."""
    T = robot(torch.as_tensor(np.asarray(q, dtype=np.float64))).matrix[:, arm].detach()
    return invert_rigid(T) if eye_in_hand else T


def _pinhole(p_cam: torch.Tensor, K: torch.Tensor, coeffs: list[torch.Tensor]) -> torch.Tensor:
    """Camera-frame points (M, 3) -> pixels (M, 2) with OpenCV distortion (no skew)."""
    xy = distort(p_cam[:, :2] / p_cam[:, 2:3], coeffs)
    return xy * torch.stack((K[0, 0], K[1, 1])) + torch.stack((K[0, 2], K[1, 2]))


@dataclass
class JointRefinementResult:
    """Intrinsics and hand-eye extrinsics fitted to an intrinsics session and a hand-eye session
    together. RMS values are over the hand-eye views' FK-predicted corners (px)."""

    camera: Camera  # refined K and distortion; T_cam_world = camera from robot base (eye-in-hand: from EE)
    T_ee_board: np.ndarray
    T_cam_board_intrinsics: list[np.ndarray]  # refined board poses of the intrinsics session
    rms_before_px: float
    rms_after_px: float
    rms_intrinsics_before_px: float
    rms_intrinsics_after_px: float
    iterations: int


def refine_intrinsics_and_hand_eye(
    robot: RobotModel,
    q: np.ndarray,
    corners: list[np.ndarray],
    ids: list[np.ndarray],
    board_points: np.ndarray,
    camera: Camera,
    T_cam_base: np.ndarray,
    T_ee_board: np.ndarray,
    intrinsics_corners: list[np.ndarray],
    intrinsics_ids: list[np.ndarray],
    intrinsics_T_cam_board: list[np.ndarray],
    arm: int = 0,
    max_iterations: int = 50,
    verbose: bool = False,
    sigma_px: tuple[float, float] | None = None,
    eye_in_hand: bool = False,
) -> JointRefinementResult:
    """LM over both sessions: fx, fy, cx, cy, the estimated distortion terms, ``T_cam_base``,
    ``T_ee_board`` and one board pose per intrinsics view.

    Args:
        robot: float64 RobotModel; q: (V, J) joint states of the hand-eye views.
        corners / ids: hand-eye detections (N_i, 2) and board indices per view.
        board_points: (N, 3) board-frame corners of the hand-eye board.
        camera: the intrinsics to start from (distortion terms that are exactly 0 stay 0).
        T_cam_base / T_ee_board: initial hand-eye estimates (4, 4).
        intrinsics_corners / intrinsics_ids / intrinsics_T_cam_board: the intrinsics session's
            detections and initial board poses (4, 4) per view (from the intrinsics calibration).
        sigma_px: (hand-eye, intrinsics) residual scales in px: each session's residuals are
            divided by its scale (maximum likelihood for Gaussian errors), so a session with noisy
            detections or joint readings cannot drag the intrinsics away from a clean board
            session. Default: each session's RMS at the start.
        eye_in_hand: the camera on the EE and the board fixed in the base frame, as in
            :func:`refine_hand_eye` (``T_cam_base`` is then ``T_cam_ee``, ``T_ee_board``
            ``T_base_board``).
    """
    dt = torch.float64
    if len(intrinsics_corners) != len(intrinsics_T_cam_board) or len(intrinsics_corners) != len(intrinsics_ids):
        raise CalibrationError(
            f"intrinsics session: {len(intrinsics_corners)} corner sets, {len(intrinsics_ids)} id sets and "
            f"{len(intrinsics_T_cam_board)} board poses; they must pair one to one"
        )
    T_ee = _link_poses(robot, q, arm, eye_in_hand)  # (V, 4, 4)
    he_pts = torch.as_tensor(board_points, dtype=dt)
    he_view = torch.cat([torch.full((len(i),), v, dtype=torch.long) for v, i in enumerate(ids)])
    he_p = he_pts[torch.as_tensor(np.concatenate(ids), dtype=torch.long)]  # (M, 3)
    he_target = torch.as_tensor(np.concatenate(corners), dtype=dt)
    in_view = torch.cat([torch.full((len(i),), v, dtype=torch.long) for v, i in enumerate(intrinsics_ids)])
    in_p = he_pts[torch.as_tensor(np.concatenate(intrinsics_ids), dtype=torch.long)]
    in_target = torch.as_tensor(np.concatenate(intrinsics_corners), dtype=dt)
    n_views = len(intrinsics_T_cam_board)
    T_in0 = torch.as_tensor(np.asarray(intrinsics_T_cam_board, dtype=np.float64))  # (W, 4, 4)
    T_cam0, T_board0 = torch.as_tensor(T_cam_base, dtype=dt), torch.as_tensor(T_ee_board, dtype=dt)
    K0 = camera.K.detach().clone()
    dist0 = camera.dist.detach().clone() if camera.dist is not None else torch.zeros(0, dtype=dt)
    free = [i for i in range(len(dist0)) if float(dist0[i]) != 0.0]
    o_K, o_d, o_in = 12, 16, 16 + len(free)
    n = o_in + 6 * n_views

    def intrinsics(theta: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        K = _shifted_K(K0, theta[o_K : o_K + 4])
        coeffs = list(dist0.unbind())
        for j, i in enumerate(free):
            coeffs[i] = dist0[i] + theta[o_d + j]
        return K, coeffs

    def raw_residual(theta: torch.Tensor) -> torch.Tensor:
        K, coeffs = intrinsics(theta)
        T_cam = _update(T_cam0, theta[:6])
        T_board = _update(T_board0, theta[6:12])
        T_cam_board = T_cam @ T_ee @ T_board  # (V, 4, 4)
        p_he = (T_cam_board[he_view, :3, :3] @ he_p[..., None])[..., 0] + T_cam_board[he_view, :3, 3]
        xi = theta[o_in:].reshape(n_views, 6)
        R_in = _rotvec_to_matrices(xi[:, :3]) @ T_in0[:, :3, :3]  # (W, 3, 3)
        t_in = T_in0[:, :3, 3] + xi[:, 3:]
        p_in = (R_in[in_view] @ in_p[..., None])[..., 0] + t_in[in_view]
        r_he = _pinhole(p_he, K, coeffs) - he_target
        r_in = _pinhole(p_in, K, coeffs) - in_target
        return torch.cat((r_he.reshape(-1), r_in.reshape(-1)))

    m_he = 2 * len(he_target)

    def split_rms(r: torch.Tensor) -> tuple[float, float]:
        return (
            float(torch.sqrt((r[:m_he] ** 2).sum() / len(he_target))),
            float(torch.sqrt((r[m_he:] ** 2).sum() / len(in_target))),
        )

    with torch.no_grad():
        rms_he0, rms_in0 = split_rms(raw_residual(torch.zeros(n, dtype=dt)))
    sigma_he, sigma_in = sigma_px if sigma_px is not None else (rms_he0, rms_in0)
    if not (sigma_he > 0 and sigma_in > 0):
        raise CalibrationError(
            f"sigma_px must be positive (hand-eye, intrinsics) scales in px, got {(sigma_he, sigma_in)}"
        )
    scale = torch.cat(
        (torch.full((m_he,), 1.0 / sigma_he, dtype=dt), torch.full((2 * len(in_target),), 1.0 / sigma_in, dtype=dt))
    )

    def residual(theta: torch.Tensor) -> torch.Tensor:
        return raw_residual(theta) * scale

    # Each intrinsics view's 6 pose parameters move only that view's residuals, so one JVP per
    # pose component serves every view at once (column grouping); the shared parameters get one
    # JVP each. 18 + n_dist JVPs instead of n.
    n_shared = o_in
    row_view = torch.cat((torch.full((m_he,), -1, dtype=torch.long), in_view.repeat_interleave(2)))
    tangents = torch.zeros(n_shared + 6, n, dtype=dt)
    tangents[torch.arange(n_shared), torch.arange(n_shared)] = 1.0
    for k in range(6):
        tangents[n_shared + k, o_in + k :: 6] = 1.0
    col_view = torch.arange(n_views).repeat_interleave(6)  # view of each pose column
    pose_mask = (row_view[:, None] == col_view[None, :]).to(dt)  # (M, 6 W)

    def grouped_jacobian(theta: torch.Tensor) -> torch.Tensor:
        jvps = torch.func.vmap(lambda v: torch.func.jvp(residual, (theta,), (v,))[1])(tangents)  # (G, M)
        pose_cols = jvps[n_shared:].T.repeat(1, n_views)  # (M, 6 W): column o_in + 6 v + k <- group k
        return torch.cat((jvps[:n_shared].T, pose_cols * pose_mask), 1)

    theta, _, _, it = levenberg_marquardt(
        residual,
        n,
        max_iterations,
        verbose,
        "joint LM (residuals in units of their session's RMS)",
        len(he_target) + len(in_target),
        tolerance=1e-9,
        jacobian=grouped_jacobian,
        unit="sigma",
    )
    with torch.no_grad():
        rms_he, rms_in = split_rms(raw_residual(theta))
        K, coeffs = intrinsics(theta)
        dist = torch.stack(coeffs) if coeffs else None
        T_cam = _update(T_cam0, theta[:6]).numpy()
        T_board = _update(T_board0, theta[6:12]).numpy()
        T_in = [_update(T_in0[v], theta[o_in + 6 * v : o_in + 6 * v + 6]).numpy() for v in range(n_views)]
    refined = Camera(K.numpy(), T_cam, camera.width, camera.height, dist, camera.name)
    return JointRefinementResult(refined, T_board, T_in, rms_he0, rms_he, rms_in0, rms_in, it)


def hand_eye_rms_px(
    robot: RobotModel,
    q: np.ndarray,
    corners: list[np.ndarray],
    ids: list[np.ndarray],
    board_points: np.ndarray,
    camera: Camera,
    T_ee_board: np.ndarray,
    arm: int = 0,
    eye_in_hand: bool = False,
) -> float:
    """RMS (px) of the FK-predicted board corners ``camera.T_cam_world @ FK(q_i) @ T_ee_board @ p``
    against the detections (``camera`` with extrinsics = camera from robot base); ``eye_in_hand``:
    ``T_cam_ee @ FK(q_i)^-1 @ T_base_board @ p`` (``camera`` with extrinsics = camera from EE)."""
    T_ee = _link_poses(robot, q, arm, eye_in_hand).numpy()
    errors = []
    for T, c, i in zip(T_ee, corners, ids, strict=True):
        T_world_board = T @ T_ee_board
        world = board_points[i] @ T_world_board[:3, :3].T + T_world_board[:3, 3]
        uv, _, _ = camera.project(world)
        errors.append(np.sum((uv - c) ** 2, 1))
    return float(np.sqrt(np.mean(np.concatenate(errors))))
