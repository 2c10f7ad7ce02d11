"""Pinhole projection with OpenCV's distortion model, in torch (differentiable everywhere).

Conventions: OpenCV camera axes (x right, y down, z forward); ``p_cam = R p_world + t`` with
``T_cam_world = [[R, t], [0, 1]]``; pixel (0, 0) is the CENTRE of the top-left pixel, so an image
of width W covers u in [-0.5, W - 0.5].

Distortion coefficients follow ``cv2.projectPoints``: (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2,
s3, s4]]]) - 4, 5, 8 or 12 values (plumb_bob = 5, rational = 8, thin prism = 12).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import torch

#: Points closer than this to the camera plane (z <= MIN_DEPTH) are "behind" the camera.
MIN_DEPTH = 1e-6
#: Normalised image coordinates are clamped to this range before distortion so that points at
#: grazing angles stay finite (tan 89.99 deg ~ 5.7e3); real lenses are never calibrated there.
MAX_TAN = 1e4
DIST_SIZES = (4, 5, 8, 12)


Coefficient = float | torch.Tensor


def distort(xy: torch.Tensor, coeffs: Sequence[Coefficient]) -> torch.Tensor:
    """Apply OpenCV distortion to normalised coordinates ``(x/z, y/z)``, (..., 2).

    ``coeffs``: 0, 4, 5, 8 or 12 values (floats or 0-dim tensors); terms whose coefficient is
    the float 0.0 are skipped.
    """
    if not coeffs:
        return xy
    c = list(coeffs) + [0.0] * (12 - len(coeffs))
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = c
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    radial = 1 + k1 * r2 + k2 * r4
    if not _zero(k3):
        radial = radial + k3 * r4 * r2
    if not (_zero(k4) and _zero(k5) and _zero(k6)):
        radial = radial / (1 + k4 * r2 + k5 * r4 + k6 * r4 * r2)
    xy2 = 2 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2
    if not (_zero(s1) and _zero(s2) and _zero(s3) and _zero(s4)):
        xd = xd + s1 * r2 + s2 * r4
        yd = yd + s3 * r2 + s4 * r4
    return torch.stack((xd, yd), -1)


def _zero(value: Coefficient) -> bool:
    return isinstance(value, float) and value == 0.0


@dataclass(frozen=True)
class ProjectionConstants:
    """Camera parameters laid out for :func:`project_with`: R (3, 3), t (3,), focal (2,) =
    (fx, fy), centre (2,) = (cx, cy), skew, distortion coefficients. Floats where the camera is
    not being differentiated (fewer tensor ops per call), tensors where it is."""

    R: torch.Tensor
    t: torch.Tensor
    focal: torch.Tensor
    centre: torch.Tensor
    skew: Coefficient
    coeffs: tuple[Coefficient, ...]
    width: int
    height: int
    max_r2: float = float("inf")  # squared normalised radius where the radial distortion folds over


@lru_cache(maxsize=256)
def fold_radius2(dist: tuple[float, ...]) -> float:
    """Squared normalised radius beyond which the radial distortion r -> r * radial(r) stops
    increasing (the model folds back into the image there); inf when it never does."""
    import numpy as np

    c = list(dist) + [0.0] * (12 - len(dist))
    k1, k2, _, _, k3, k4, k5, k6 = c[:8]
    r = np.geomspace(1e-3, MAX_TAN, 20000)
    r2 = r * r
    radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    rd = r * radial
    bad = np.nonzero((np.diff(rd) <= 0) | ~np.isfinite(rd[1:]))[0]
    return float(r2[bad[0]]) if len(bad) else float("inf")


def constants_from(
    K: torch.Tensor, T_cam_world: torch.Tensor, width: int, height: int, dist: torch.Tensor | None, as_floats: bool
) -> ProjectionConstants:
    """Split K / T / dist into :class:`ProjectionConstants` (``as_floats``: not differentiable)."""
    if as_floats:
        skew: Coefficient = float(K[0, 1])
        coeffs: tuple[Coefficient, ...] = tuple(float(v) for v in dist.tolist()) if dist is not None else ()
    else:
        skew = K[0, 1]
        coeffs = tuple(dist.unbind()) if dist is not None else ()
    return ProjectionConstants(
        T_cam_world[:3, :3].T,
        T_cam_world[:3, 3],
        torch.stack((K[0, 0], K[1, 1])),
        K[:2, 2],
        skew,
        coeffs,
        width,
        height,
        fold_radius2(tuple(dist.detach().tolist())) if dist is not None else float("inf"),
    )


def project_with(points_world: torch.Tensor, c: ProjectionConstants) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`project_points` with precomputed constants (the camera's hot path)."""
    p_cam = points_world @ c.R + c.t
    z = p_cam[..., 2]
    in_front = z > MIN_DEPTH
    # Behind the camera: divide by 1 and zero the ray, so values and gradients stay finite.
    z_safe = torch.where(in_front, z, torch.ones_like(z))
    xy = (p_cam[..., :2] / z_safe[..., None]) * in_front[..., None]
    if c.max_r2 != float("inf"):  # beyond the fold-over radius the distortion model is invalid
        in_front = in_front & ((xy * xy).sum(-1) <= c.max_r2)
    xy = distort(xy.clamp(-MAX_TAN, MAX_TAN), c.coeffs)
    uv = xy * c.focal + c.centre
    if not _zero(c.skew):  # cv2.projectPoints ignores skew; calibrateCamera fixes it at 0
        uv = uv + torch.stack((c.skew * xy[..., 1], torch.zeros_like(xy[..., 1])), -1)
    inside = (uv >= -0.5).all(-1) & (uv[..., 0] <= c.width - 0.5) & (uv[..., 1] <= c.height - 0.5)
    return uv, z, in_front & inside


def project_points(
    points_world: torch.Tensor,
    K: torch.Tensor,
    T_cam_world: torch.Tensor,
    width: int,
    height: int,
    dist: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project world points into an image (differentiable w.r.t. every tensor argument).

    Args:
        points_world: (..., 3).
        K: intrinsics (3, 3).
        T_cam_world: extrinsics (4, 4).
        width, height: image size in pixels.
        dist: OpenCV distortion coefficients (4, 5, 8 or 12,) or None.

    Returns:
        uv_px (..., 2), depth (...) = z in the camera frame, visible (...) bool: in front of the
        camera, inside the image, and within the radius where the distortion model is monotonic.
        Points behind the camera get finite (meaningless) pixels.
    """
    return project_with(points_world, constants_from(K, T_cam_world, width, height, dist, as_floats=False))
