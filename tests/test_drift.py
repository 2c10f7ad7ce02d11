"""Extrinsic drift: identity, inverse, monotone pixel displacement, roll about the optical axis."""

from __future__ import annotations

import numpy as np
import pytest

from geoprop_fk.camera import Camera, ExtrinsicDrift, look_at, sample_drifts
from geoprop_fk.exceptions import CameraError


def camera() -> Camera:
    K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
    return Camera(K, look_at([1.4, 0.2, 0.9], [0.45, 0.0, 0.3]), 640, 480)


POINT = np.array([0.6, -0.15, 0.2])  # off the optical axis


@pytest.mark.parametrize("frame", ["camera", "world"])
def test_zero_drift_is_identity(frame: str) -> None:
    cam = camera()
    assert cam.perturbed(frame=frame).allclose(cam, atol=1e-15)


@pytest.mark.parametrize("frame", ["camera", "world"])
def test_drift_then_inverse_is_identity(frame: str) -> None:
    cam = camera()
    drift = ExtrinsicDrift.from_components((0.02, -0.01, 0.03), (1.0, -0.7, 1.5), frame)
    drifted = drift.apply(cam)
    assert not drifted.allclose(cam, atol=1e-6)
    assert drift.inverse().apply(drifted).allclose(cam, atol=1e-12)


@pytest.mark.parametrize("frame", ["camera", "world"])
@pytest.mark.parametrize("axis", range(6))
def test_pixel_displacement_grows_with_magnitude(frame: str, axis: int) -> None:
    cam = camera()
    uv0, _, _ = cam.project(POINT)
    displacement = []
    for k in range(1, 8):
        comp = np.zeros(6)
        comp[axis] = k * (0.005 if axis < 3 else 0.25)  # up to 3.5 cm / 1.75 deg
        uv, _, _ = cam.perturbed(translation_m=comp[:3], rotation_deg=comp[3:], frame=frame).project(POINT)
        displacement.append(np.linalg.norm(uv - uv0))
    assert np.all(np.diff(displacement) > 0), displacement


def test_depth_axis_translation_moves_along_the_optical_axis() -> None:
    cam = camera()
    moved = cam.perturbed(translation_m=(0.0, 0.0, 0.05))  # dz: the depth axis
    forward = cam.T_world_cam.numpy()[:3, 2]
    assert np.allclose(moved.position_world.numpy() - cam.position_world.numpy(), 0.05 * forward)


def test_roll_keeps_the_principal_ray() -> None:
    cam = camera()
    rolled = cam.perturbed(rotation_deg=(3.0, 0.0, 0.0))
    on_axis = cam.position_world.numpy() + 0.8 * cam.T_world_cam.numpy()[:3, 2]
    uv, _, _ = rolled.project(on_axis)
    assert np.allclose(uv, [cam.cx, cam.cy], atol=1e-9)
    uv_off, _, _ = rolled.project(POINT)
    assert np.linalg.norm(uv_off - cam.project(POINT)[0]) > 1.0  # other rays do move


def test_sampler_is_seeded_and_has_exact_magnitudes() -> None:
    a = sample_drifts(16, translation_m=0.02, rotation_deg=1.5, seed=7)
    b = sample_drifts(16, translation_m=0.02, rotation_deg=1.5, seed=7)
    c = sample_drifts(16, translation_m=0.02, rotation_deg=1.5, seed=8)
    assert all(np.array_equal(x.t, y.t) and np.array_equal(x.R, y.R) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0].t, c[0].t)
    assert np.allclose([d.translation_norm_m for d in a], 0.02)
    assert np.allclose([d.rotation_angle_deg for d in a], 1.5)
    directions = np.array([d.t / 0.02 for d in a])
    assert np.abs(directions.mean(0)).max() < 0.5  # not all the same direction


def test_bad_drift_arguments() -> None:
    with pytest.raises(CameraError, match="frame must be one of"):
        camera().perturbed(translation_m=(0.01, 0, 0), frame="robot")
    with pytest.raises(CameraError, match=r"translation_m=\(dx, dy, dz\)"):
        camera().perturbed(translation_m=(0.01, 0))
    with pytest.raises(CameraError, match=">= 0"):
        sample_drifts(3, translation_m=-0.01)
