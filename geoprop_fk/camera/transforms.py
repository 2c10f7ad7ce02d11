"""Small rigid-transform helpers in numpy float64 (camera construction, drift, files)."""

from __future__ import annotations

import numpy as np

from ..exceptions import CameraError


def rotation_about_axis(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: rotation matrix (3, 3) of ``angle_rad`` about unit ``axis``."""
    axis = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(axis)
    if n < 1e-15 or angle_rad == 0.0:
        return np.eye(3)
    k = axis / n
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1.0 - np.cos(angle_rad)) * (K @ K)


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from rotation (3, 3) and translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def validate_rotation(R: np.ndarray, what: str, tol: float = 1e-6) -> None:
    """Raise CameraError unless R (3, 3) is a proper rotation (orthonormal, det +1); ``what``
    starts the message (e.g. "camera 'front': the rotation of T_cam_world")."""
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > tol or np.linalg.det(R) < 0:
        raise CameraError(
            f"{what} is not orthonormal with det +1 (|R^T R - I| = {err:.2e}, det = {np.linalg.det(R):+.4f})"
        )


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_cam_world`` of an OpenCV camera at ``eye`` looking at ``target`` (z forward, y down)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise CameraError(f"look_at: viewing direction {z} is parallel to up {up}")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_world_cam = np.stack((x, y, z), axis=1)
    return invert_T(make_T(R_world_cam, eye))
