"""Levenberg-Marquardt in torch: minimise the reprojection error of FK-predicted board corners.

Residuals r(theta) = project(T_cam_base(theta) @ FK(q_i) @ T_ee_board(theta) @ p_k) - uv_ik over
all views i and detected corners k; theta = updates of T_cam_base and T_ee_board (a rotation
vector applied on the left of the rotation, and an additive translation), optionally
(fx, fy, cx, cy). The Jacobian comes from
autograd through our FK and projection, the step from (J^T J + lambda diag) delta = -J^T r.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..camera import Camera
from ..camera.projection import project_points
from ..kinematics import RobotModel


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
    zero = torch.zeros((), dtype=w.dtype)
    K = torch.stack(
        (torch.stack((zero, -w[2], w[1])), torch.stack((w[2], zero, -w[0])), torch.stack((-w[1], w[0], zero)))
    )
    return torch.eye(3, dtype=w.dtype) + A * K + B * (K @ K)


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
) -> RefinementResult:
    """LM refinement of eye-to-hand extrinsics (and optionally the pinhole intrinsics).

    Args:
        robot: float64 RobotModel; q: (V, J) joint states of the views.
        corners / ids: detected corners (N_i, 2) and their board indices per view.
        board_points: (N, 3) board-frame corners.
        camera: intrinsics (and distortion, kept fixed).
        T_cam_base / T_ee_board: initial estimates (4, 4).
    """
    dt = torch.float64
    T_ee = robot(torch.as_tensor(np.asarray(q, dtype=np.float64))).matrix[:, arm].detach()  # (V, 4, 4)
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
        K = K0
        if refine_intrinsics:
            K = torch.stack(
                (
                    torch.stack((K0[0, 0] + theta[12], K0[0, 1], K0[0, 2] + theta[14])),
                    torch.stack((K0[1, 0], K0[1, 1] + theta[13], K0[1, 2] + theta[15])),
                    K0[2],
                )
            )
        world = (T_ee[view_idx] @ (T_board @ p_board.T).T[..., None])[..., 0]  # (M, 4)
        uv, _, _ = project_points(world[:, :3], K, T_cam, camera.width, camera.height, dist)
        return (uv - target).reshape(-1)

    theta = torch.zeros(n, dtype=dt)
    r = residual(theta)
    cost = float(r @ r)
    rms_before = float(np.sqrt(cost / len(target)))
    lam, it = 1e-3, 0
    for it in range(1, max_iterations + 1):
        J = torch.autograd.functional.jacobian(residual, theta, vectorize=True)
        JtJ, Jtr = J.T @ J, J.T @ r
        improved = False
        for _ in range(10):
            step = torch.linalg.solve(JtJ + lam * torch.diag(torch.diag(JtJ) + 1e-9), -Jtr)
            r_new = residual(theta + step)
            cost_new = float(r_new @ r_new)
            if cost_new < cost:
                theta, r, lam, improved = theta + step, r_new, max(lam / 3, 1e-9), True
                break
            lam *= 5
        if verbose:
            print(f"  LM iteration {it}: RMS {np.sqrt(float(r @ r) / len(target)):.4f} px, lambda {lam:.1e}")
        if not improved or (cost - cost_new) < 1e-12 * max(cost, 1e-30):
            cost = float(r @ r)
            break
        cost = cost_new
    with torch.no_grad():
        T_cam = _update(T_cam0, theta[:6]).numpy()
        T_board = _update(T_board0, theta[6:12]).numpy()
        K = K0.clone()
        if refine_intrinsics:
            K[0, 0] += theta[12]
            K[1, 1] += theta[13]
            K[0, 2] += theta[14]
            K[1, 2] += theta[15]
    return RefinementResult(T_cam, T_board, K.numpy(), rms_before, float(np.sqrt(cost / len(target))), it)
