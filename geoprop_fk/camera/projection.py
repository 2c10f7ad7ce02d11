"""Pinhole projection with OpenCV's distortion model, in torch (differentiable everywhere).

Conventions: OpenCV camera axes (x right, y down, z forward); ``p_cam = R p_world + t`` with
``T_cam_world = [[R, t], [0, 1]]``; pixel (0, 0) is the CENTRE of the top-left pixel, so an image
of width W covers u in [-0.5, W - 0.5].

Distortion coefficients follow ``cv2.projectPoints``: (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2,
s3, s4]]]) - 4, 5, 8 or 12 values (plumb_bob = 5, rational = 8, thin prism = 12).
"""

from __future__ import annotations

import math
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
    sq = xy * xy
    return _distort(xy, sq, sq.sum(-1, keepdim=True), DistortionTerms.of(coeffs, xy))


@dataclass(frozen=True)
class DistortionTerms:
    """OpenCV's coefficients laid out for :func:`_distort`, which works on (x, y) pairs at once
    (half the tensor ops of a per-axis form, which matters at batch 1): the radial polynomials'
    coefficients (None: that polynomial is 1), ``p`` = 2 (p1, p2), ``p_swap`` = (p2, p1) and the
    thin prism pairs (s1, s3), (s2, s4) (None: no thin prism)."""

    radial: tuple[Coefficient, Coefficient, Coefficient]  # k1, k2, k3
    rational: tuple[Coefficient, Coefficient, Coefficient] | None  # k4, k5, k6
    p: torch.Tensor | None
    p_swap: torch.Tensor | None
    prism: tuple[torch.Tensor, torch.Tensor] | None
    one: Coefficient = 1.0
    two: Coefficient = 2.0

    @staticmethod
    def of(coeffs: Sequence[Coefficient], like: torch.Tensor, as_tensors: bool = False) -> DistortionTerms:
        """Split 4, 5, 8 or 12 coefficients (floats or 0-dim tensors); pairs in ``like``'s dtype
        and device. ``as_tensors``: the non-zero float coefficients and the constants 1 and 2 as
        0-dim tensors in ``like``'s dtype too (an op with a Python float converts it to a tensor
        first, an extra copy per op that counts at batch 1; zero coefficients stay the float 0.0,
        so that their terms are still skipped)."""
        if as_tensors:
            coeffs = [torch.tensor(v, dtype=like.dtype, device=like.device) if not _zero(v) else 0.0 for v in coeffs]
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = list(coeffs) + [0.0] * (12 - len(coeffs))

        def pair(a: Coefficient, b: Coefficient) -> torch.Tensor:
            if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
                return torch.stack([torch.as_tensor(v, dtype=like.dtype, device=like.device) for v in (a, b)])
            return torch.tensor([a, b], dtype=like.dtype, device=like.device)

        tangential = not (_zero(p1) and _zero(p2))
        number = (lambda v: torch.tensor(v, dtype=like.dtype, device=like.device)) if as_tensors else float
        return DistortionTerms(
            (k1, k2, k3),
            None if _zero(k4) and _zero(k5) and _zero(k6) else (k4, k5, k6),
            pair(2 * p1, 2 * p2) if tangential else None,
            pair(p2, p1) if tangential else None,
            None if all(_zero(v) for v in (s1, s2, s3, s4)) else (pair(s1, s3), pair(s2, s4)),
            number(1.0),
            number(2.0),
        )


def _polynomial(
    r2: torch.Tensor, c: tuple[Coefficient, Coefficient, Coefficient], one: Coefficient = 1.0
) -> torch.Tensor:
    """1 + c0 r2 + c1 r2^2 + c2 r2^3 (Horner; a zero float c2 skips its term)."""
    inner = c[1] if _zero(c[2]) else r2 * c[2] + c[1]
    return (r2 * inner + c[0]) * r2 + one


def _distort(xy: torch.Tensor, sq: torch.Tensor, r2: torch.Tensor, terms: DistortionTerms) -> torch.Tensor:
    """:func:`distort` given ``sq = xy * xy`` (..., 2) and ``r2`` (..., 1), its sum.

    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2), y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
    (+ s1 r2 + s2 r2^2, s3 r2 + s4 r2^2): per pair, 2 (p1, p2) x y + (p2, p1) (r2 + 2 (x^2, y^2)).
    """
    radial = _polynomial(r2, terms.radial, terms.one)
    if terms.rational is not None:
        radial = radial / _polynomial(r2, terms.rational, terms.one)
    if terms.p is None:
        out = xy * radial
    else:
        tangential = torch.addcmul((sq * terms.two + r2) * terms.p_swap, xy.prod(-1, keepdim=True), terms.p)
        out = torch.addcmul(tangential, xy, radial)
    if terms.prism is not None:
        out = out + r2 * terms.prism[0] + r2 * r2 * terms.prism[1]
    return out


def _zero(value: Coefficient) -> bool:
    return isinstance(value, float) and value == 0.0


@dataclass(frozen=True)
class ProjectionConstants:
    """Camera parameters laid out for :func:`project_with`: R (3, 3), t (3,), focal (2,) =
    (fx, fy), centre (2,) = (cx, cy), skew, the distortion coefficients laid out for
    :func:`_distort` (None: no distortion), the image's last pixel edges ``upper`` (2,) = (W - 0.5,
    H - 0.5). Where the camera is not being differentiated, constants computed once: the skew a
    float, the distortion coefficients and the comparison limits 0-dim tensors in the points'
    dtype (a Python float in a tensor op costs a conversion per call); the camera's own tensors
    where it is."""

    R: torch.Tensor
    t: torch.Tensor
    focal: torch.Tensor
    centre: torch.Tensor
    skew: Coefficient
    terms: DistortionTerms | None
    upper: torch.Tensor
    max_r2: float = float("inf")  # squared normalised radius where the radial distortion folds over
    #: 0-dim tensors in the constants' dtype for the comparisons and the fill of project_with (a
    #: Python float there costs a conversion per op); None: the module's floats
    limits: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None  # min depth, inf, -0.5, max_r2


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
    K: torch.Tensor, T_cam_world: torch.Tensor, width: int, height: int, dist: torch.Tensor | None, constant: bool
) -> ProjectionConstants:
    """Split K / T / dist into :class:`ProjectionConstants` (``constant``: the camera is not being
    differentiated, so the constants are computed once and cached by the camera)."""
    if constant:
        skew: Coefficient = float(K[0, 1])
        coeffs: tuple[Coefficient, ...] = tuple(float(v) for v in dist.tolist()) if dist is not None else ()
    else:
        skew = K[0, 1]
        coeffs = tuple(dist.unbind()) if dist is not None else ()
    max_r2 = fold_radius2(tuple(dist.detach().tolist())) if dist is not None else float("inf")
    limits = (
        torch.tensor([MIN_DEPTH, math.inf, -0.5, max_r2], dtype=K.dtype, device=K.device).unbind() if constant else None
    )
    return ProjectionConstants(
        T_cam_world[:3, :3].T,
        T_cam_world[:3, 3],
        torch.stack((K[0, 0], K[1, 1])),
        K[:2, 2],
        skew,
        DistortionTerms.of(coeffs, K, as_tensors=constant) if coeffs else None,
        torch.tensor([width - 0.5, height - 0.5], dtype=K.dtype, device=K.device),
        max_r2,
        limits,  # type: ignore[arg-type]
    )


def project_with(points_world: torch.Tensor, c: ProjectionConstants) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`project_points` with precomputed constants (the camera's hot path)."""
    min_depth, inf, lower, max_r2 = c.limits if c.limits is not None else (MIN_DEPTH, math.inf, -0.5, c.max_r2)
    p_cam = torch.addmm(c.t, points_world.reshape(-1, 3), c.R).view(*points_world.shape)
    z = p_cam[..., 2]
    in_front = z > min_depth
    # Behind the camera: divide by inf, so the ray is 0 and so are its gradients (finite values).
    xy = (p_cam[..., :2] / torch.where(in_front, z, inf)[..., None]).clamp(-MAX_TAN, MAX_TAN)
    if c.terms is not None:
        sq = xy * xy
        r2 = sq.sum(-1, keepdim=True)
        if c.max_r2 != float("inf"):  # beyond the fold-over radius the distortion model is invalid
            in_front = in_front & (r2[..., 0] <= max_r2)
        xy = _distort(xy, sq, r2, c.terms)
    uv = torch.addcmul(c.centre, xy, c.focal)
    if not _zero(c.skew):  # cv2.projectPoints ignores skew; calibrateCamera fixes it at 0
        uv = uv + torch.stack((c.skew * xy[..., 1], torch.zeros_like(xy[..., 1])), -1)
    inside = ((uv >= lower) & (uv <= c.upper)).all(-1)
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
    return project_with(points_world, constants_from(K, T_cam_world, width, height, dist, constant=False))
