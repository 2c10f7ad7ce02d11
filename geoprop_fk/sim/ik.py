"""Damped-least-squares inverse kinematics through the project's own differentiable FK.

Arms with 6 or more active joints take one damped step on the stacked (position, weighted
rotation) error. Arms with fewer (the SO-101's 5) cannot hold every orientation at every
position, and a weighted compromise moves the tool off its target: they solve the position
first and the rotation only in the position task's null space (task-priority IK).
"""

from __future__ import annotations

import numpy as np
import torch

from ..kinematics import RobotModel


def orientation_error(R: torch.Tensor, R_des: torch.Tensor) -> torch.Tensor:
    """Rotation-vector-like error (3,) that is zero when R = R_des: 0.5 sum_i r_i x r_des_i."""
    return 0.5 * torch.cross(R, R_des, dim=0).sum(1)


def _damped_pinv_step(J: torch.Tensor, e: torch.Tensor, damping: float) -> torch.Tensor:
    """J^T (J J^T + damping^2 I)^-1 e for J (m, n), e (m,) -> (n,)."""
    JJt = J @ J.T + damping**2 * torch.eye(J.shape[0], dtype=J.dtype)
    return J.T @ torch.linalg.solve(JJt, e)


def _priority_step(J: torch.Tensor, e: torch.Tensor, damping: float) -> torch.Tensor:
    """Position (rows 0-2) first, rotation (rows 3-5) in the position task's null space -> (n,)."""
    J_pos, J_rot, e_pos, e_rot = J[:3], J[3:], e[:3], e[3:]
    dq_pos = _damped_pinv_step(J_pos, e_pos, damping)
    # An exact projector (undamped pseudo-inverse): a damped one leaks the rotation step into the
    # position, and where the rotation cannot be held the two settle on a compromise again.
    null = torch.eye(J.shape[1], dtype=J.dtype) - torch.linalg.pinv(J_pos, rtol=1e-6) @ J_pos  # (n, n)
    return dq_pos + null @ _damped_pinv_step(J_rot @ null, e_rot - J_rot @ dq_pos, damping)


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
    position_priority: bool | None = None,
) -> np.ndarray:
    """Joint values near ``q0`` that put arm ``arm``'s EE at ``target_pos`` (and rotation).

    Args:
        robot: a float64 RobotModel.
        q0: start configuration (J,) in ``robot.joint_names`` order.
        target_pos: (3,) EE position in the world frame.
        target_R: (3, 3) R_world_ee, or None for position only.
        active: indices of the joints IK may move (default: all but grippers).
        rot_weight: weight of the rotation error against the position error (metres) in the
            stacked step; unused with ``position_priority``.
        position_priority: rotation only in the null space of the position task; None (default)
            picks it for arms with fewer than 6 active joints.

    Returns:
        (J,) joint values, clipped to the limits.
    """
    q = torch.as_tensor(np.asarray(q0, dtype=np.float64)).clone()
    if active is None:
        grip = {g.joint for g in robot.grippers if g is not None}
        active = [i for i, n in enumerate(robot.joint_names) if n not in grip]
    if position_priority is None:
        position_priority = len(active) < 6
    position_priority = position_priority and target_R is not None
    weight = 1.0 if position_priority else rot_weight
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
            err.append(weight * orientation_error(T[:3, :3], R_des))
        return torch.cat(err)

    lo, hi = limits[idx, 0], limits[idx, 1]
    for _ in range(iters):
        qa = q[idx]
        e = residual(qa)
        J = -torch.autograd.functional.jacobian(residual, qa, vectorize=True)  # d(EE)/dq
        if position_priority:
            step = _priority_step(J, e, damping)
            # A joint at a limit that the step pushes further out cannot help: solve without it,
            # or the clipping undoes part of the position step (and the rotation task keeps
            # pushing the joint out, leaving the position off for good).
            pinned = ((qa <= lo) & (step < 0)) | ((qa >= hi) & (step > 0))
            if pinned.any():
                step = _priority_step(J * (~pinned).to(J.dtype), e, damping)
        else:
            step = _damped_pinv_step(J, e, damping)
        q[idx] = qa + step
        q = torch.minimum(torch.maximum(q, limits[:, 0]), limits[:, 1])
    return q.numpy()
