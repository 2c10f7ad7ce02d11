"""Damped-least-squares inverse kinematics through the project's own differentiable FK."""

from __future__ import annotations

import numpy as np
import torch

from ..kinematics import RobotModel


def orientation_error(R: torch.Tensor, R_des: torch.Tensor) -> torch.Tensor:
    """Rotation-vector-like error (3,) that is zero when R = R_des: 0.5 sum_i r_i x r_des_i."""
    return 0.5 * torch.cross(R, R_des, dim=0).sum(1)


def solve_ik(
    robot: RobotModel,
    q0: np.ndarray,
    target_pos: np.ndarray,
    target_R: np.ndarray | None = None,
    arm: int = 0,
    iters: int = 4,
    damping: float = 0.05,
    rot_weight: float = 0.3,
    active: list[int] | None = None,
) -> np.ndarray:
    """Joint values near ``q0`` that put arm ``arm``'s EE at ``target_pos`` (and rotation).

    Args:
        robot: a float64 RobotModel.
        q0: start configuration (J,) in ``robot.joint_names`` order.
        active: indices of the joints IK may move (default: all but grippers).

    Returns:
        (J,) joint values, clipped to the limits.
    """
    q = torch.as_tensor(np.asarray(q0, dtype=np.float64)).clone()
    if active is None:
        grip = {g.joint for g in robot.grippers if g is not None}
        active = [i for i, n in enumerate(robot.joint_names) if n not in grip]
    idx = torch.tensor(active)
    limits = robot.joint_limits.double()
    p_des = torch.as_tensor(np.asarray(target_pos, dtype=np.float64))
    R_des = torch.as_tensor(np.asarray(target_R, dtype=np.float64)) if target_R is not None else None

    def residual(q_active: torch.Tensor) -> torch.Tensor:
        full = q.clone()
        full[idx] = q_active
        T = robot(full).matrix[arm]
        err = [p_des - T[:3, 3]]
        if R_des is not None:
            err.append(rot_weight * orientation_error(T[:3, :3], R_des))
        return torch.cat(err)

    for _ in range(iters):
        qa = q[idx]
        e = residual(qa)
        J = -torch.autograd.functional.jacobian(residual, qa, vectorize=True)  # d(EE)/dq
        JJt = J @ J.T + damping**2 * torch.eye(J.shape[0], dtype=J.dtype)
        q[idx] = qa + J.T @ torch.linalg.solve(JJt, e)
        q = torch.minimum(torch.maximum(q, limits[:, 0]), limits[:, 1])
    return q.numpy()
