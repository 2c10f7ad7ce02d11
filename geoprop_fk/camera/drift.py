"""Extrinsic drift: the camera moved after calibration (the paper's robustness study).

A drift moves the camera body; the calibration file still holds the old pose. Two frames:

- ``frame="camera"`` (default): translation ``(dx, dy, dz)`` along the camera's OWN OpenCV axes
  (x right, y down, z forward: **dz is the depth axis**, along the optical axis), and rotation
  ``(roll, pitch, yaw)`` in degrees about those axes: roll about z (the optical axis), pitch
  about x (tilt up/down), yaw about y (pan left/right). ``R = Rz(roll) @ Rx(pitch) @ Ry(yaw)``
  (for single-axis drifts, as in the paper, the order does not matter). New pose:
  ``T_world_cam' = T_world_cam @ [R, t]``.
- ``frame="world"``: translation along the world axes, rotation about world x (roll), y (pitch)
  and z (yaw) through the camera centre: ``R_world_cam' = R @ R_world_cam``,
  ``c' = c + t``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..exceptions import CameraError
from .transforms import invert_T, make_T, rotation_about_axis

if TYPE_CHECKING:
    from .camera import Camera

FRAMES = ("camera", "world")


def rpy_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float, frame: str) -> np.ndarray:
    """Rotation (3, 3) from roll/pitch/yaw in degrees with the axes of ``frame`` (see module doc)."""
    r, p, y = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    ex, ey, ez = np.eye(3)
    if frame == "camera":  # roll about the optical axis z, pitch about x, yaw about y
        return rotation_about_axis(ez, r) @ rotation_about_axis(ex, p) @ rotation_about_axis(ey, y)
    return rotation_about_axis(ez, y) @ rotation_about_axis(ey, p) @ rotation_about_axis(ex, r)


@dataclass(frozen=True)
class ExtrinsicDrift:
    """A rigid drift ``(R, t)`` of a camera, in ``frame`` ("camera" or "world")."""

    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,), metres
    frame: str = "camera"

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise CameraError(f"drift frame must be one of {FRAMES}, got {self.frame!r}")

    @classmethod
    def from_components(
        cls,
        translation_m: Sequence[float] = (0.0, 0.0, 0.0),
        rotation_deg: Sequence[float] = (0.0, 0.0, 0.0),
        frame: str = "camera",
    ) -> ExtrinsicDrift:
        """From ``translation_m=(dx, dy, dz)`` and ``rotation_deg=(roll, pitch, yaw)``."""
        t = np.asarray(translation_m, dtype=np.float64)
        rpy = np.asarray(rotation_deg, dtype=np.float64)
        if t.shape != (3,) or rpy.shape != (3,) or not (np.isfinite(t).all() and np.isfinite(rpy).all()):
            raise CameraError(
                f"drift needs finite translation_m=(dx, dy, dz) and rotation_deg=(roll, pitch, yaw); "
                f"got {translation_m!r}, {rotation_deg!r}"
            )
        if frame not in FRAMES:
            raise CameraError(f"drift frame must be one of {FRAMES}, got {frame!r}")
        return cls(rpy_matrix(*rpy, frame=frame), t, frame)

    @property
    def translation_norm_m(self) -> float:
        return float(np.linalg.norm(self.t))

    @property
    def rotation_angle_deg(self) -> float:
        cos = np.clip((np.trace(self.R) - 1.0) / 2.0, -1.0, 1.0)
        return math.degrees(math.acos(cos))

    def inverse(self) -> ExtrinsicDrift:
        """The drift that undoes this one when applied to the drifted camera."""
        if self.frame == "camera":
            return ExtrinsicDrift(self.R.T, -self.R.T @ self.t, "camera")
        return ExtrinsicDrift(self.R.T, -self.t, "world")

    def apply(self, camera: Camera) -> Camera:
        """The drifted camera (intrinsics unchanged)."""
        T_world_cam = invert_T(camera.T_cam_world.detach().numpy())
        if self.frame == "camera":
            T_new = T_world_cam @ make_T(self.R, self.t)
        else:
            T_new = make_T(self.R @ T_world_cam[:3, :3], T_world_cam[:3, 3] + self.t)
        return camera.with_extrinsics(invert_T(T_new))


def sample_drifts(
    n: int,
    translation_m: float = 0.0,
    rotation_deg: float = 0.0,
    seed: int | np.random.Generator = 0,
    frame: str = "camera",
    magnitudes: str = "exact",
) -> list[ExtrinsicDrift]:
    """``n`` random drifts in uniformly random directions.

    Args:
        translation_m: norm of every drift's translation (m); with ``magnitudes="uniform"`` the
            largest norm (each drawn uniformly in [0, translation_m]).
        rotation_deg: angle of every drift's rotation (degrees) about a uniformly random axis;
            the largest angle with ``magnitudes="uniform"``.
        seed: the same seed gives the same drifts; a ``numpy`` Generator is drawn from (and advanced).
        magnitudes: ``"exact"`` (every drift of the given size: a sweep point) or ``"uniform"``
            (sizes up to them: train-time augmentation).
    """
    if n < 0 or translation_m < 0 or rotation_deg < 0:
        raise CameraError(
            f"sample_drifts needs n, translation_m, rotation_deg >= 0; got {n}, {translation_m}, {rotation_deg}"
        )
    if magnitudes not in ("exact", "uniform"):
        raise CameraError(f"sample_drifts: magnitudes must be 'exact' or 'uniform', got {magnitudes!r}")
    gen = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    drifts = []
    for _ in range(n):
        t_dir = gen.normal(size=3)
        r_axis = gen.normal(size=3)
        norm, angle = (
            (gen.uniform(0.0, translation_m), gen.uniform(0.0, rotation_deg))
            if magnitudes == "uniform"
            else (translation_m, rotation_deg)
        )
        R = rotation_about_axis(r_axis / np.linalg.norm(r_axis), math.radians(angle))
        drifts.append(ExtrinsicDrift(R, norm * t_dir / np.linalg.norm(t_dir), frame))
    return drifts
