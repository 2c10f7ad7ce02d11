"""Online extrinsics from FK points and their pixels (``geoprop_fk.calibration.online``): a known
drift recovered from exact pixels, convergence within the fit's covariance under pixel noise,
outliers, no false alarms, and refusals of windows that cannot constrain the pose."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geoprop_fk.assets import CALIB_DIR
from geoprop_fk.calibration.extrinsics import rotation_angle_deg
from geoprop_fk.calibration.online import OnlineCalibrator, chi2_6_quantile
from geoprop_fk.camera import Camera
from geoprop_fk.evaluation import DriftSetting
from geoprop_fk.exceptions import CalibrationError

NOMINAL = Camera.from_file(CALIB_DIR / "panda_front.json")
#: 3 cm along x and 5 cm in depth, 2 deg pitch and 3 deg yaw: the camera was knocked
DRIFT = DriftSetting(translation_m=(0.03, 0.0, 0.05), rotation_deg=(0.0, 2.0, 3.0))
TRUE = DRIFT.cameras(NOMINAL)[0]


def ee_path(n: int, seed: int = 0) -> np.ndarray:
    """End-effector positions (n, 3) wandering over the tabletop workspace."""
    rng = np.random.default_rng(seed)
    return rng.uniform([0.3, -0.25, 0.05], [0.7, 0.25, 0.45], (n, 3))


def pixels(camera: Camera, points: np.ndarray) -> np.ndarray:
    uv, _, _ = camera.project(points)
    return np.asarray(uv, dtype=np.float64)


def pose_error(T: np.ndarray, camera: Camera) -> tuple[float, float]:
    """(position error m, rotation error deg) of ``T`` against ``camera``'s extrinsics."""
    T_true = camera.T_cam_world.double().numpy()
    centre = -T[:3, :3].T @ T[:3, 3]
    centre_true = -T_true[:3, :3].T @ T_true[:3, 3]
    return float(np.linalg.norm(centre - centre_true)), rotation_angle_deg(T[:3, :3] @ T_true[:3, :3].T)


def test_chi2_quantile_matches_the_tables() -> None:
    assert chi2_6_quantile(0.05) == pytest.approx(12.5916, abs=1e-3)
    assert chi2_6_quantile(1e-3) == pytest.approx(22.4577, abs=1e-3)


def test_a_known_drift_is_recovered_from_exact_pixels() -> None:
    cal = OnlineCalibrator(NOMINAL, window=60)
    points = ee_path(60)
    updates = [cal.observe(p[None], pixels(TRUE, p[None])) for p in points]
    first = next(i for i, u in enumerate(updates) if u.updated)
    assert updates[first].alarm and "drift alarm" in updates[first].reason
    assert first < 20  # min_points frames to fit, then alarm_on_frames exceedances
    for p in points[:20]:  # the robot goes on; the prior re-centres on each accepted fit
        cal.observe(p[None], pixels(TRUE, p[None]))
    m, deg = pose_error(cal.T_cam_world, TRUE)
    assert m < 1e-6 and np.radians(deg) < 1e-6  # metres and radians (the angle's arccos resolves ~1e-8 rad)
    assert pose_error(NOMINAL.T_cam_world.double().numpy(), TRUE)[0] > 0.05  # it did move


def test_with_pixel_noise_the_error_is_within_the_fits_covariance() -> None:
    rng = np.random.default_rng(1)
    cal = OnlineCalibrator(NOMINAL, window=100, pixel_sigma_px=0.5)
    errors, reasons = [], []
    for p in ee_path(150, seed=2):
        update = cal.observe(p[None], pixels(TRUE, p[None]) + rng.normal(0, 0.5, (1, 2)))
        errors.append(pose_error(cal.T_cam_world, TRUE)[0])
        reasons.append(update.reason)
    assert update.estimate is not None and update.covariance is not None
    assert errors[-1] < 0.6 * errors[30]  # once a fit is in use, more certain fits refine it
    assert any("more certain fit" in r for r in reasons[30:])
    T, T_true = update.estimate, TRUE.T_cam_world.double().numpy()
    R_err = T_true[:3, :3] @ T[:3, :3].T  # left-applied rotation from the fit to the truth
    rotvec = 0.5 * np.array([R_err[2, 1] - R_err[1, 2], R_err[0, 2] - R_err[2, 0], R_err[1, 0] - R_err[0, 1]])
    error = np.r_[rotvec, T_true[:3, 3] - T[:3, 3]]
    mahalanobis = float(error @ np.linalg.solve(update.covariance, error))
    assert mahalanobis < chi2_6_quantile(1e-3)
    mm, deg = pose_error(cal.T_cam_world, TRUE)
    assert mm < 0.005 and deg < 0.3


@pytest.mark.slow
def test_outliers_are_rejected_and_no_drift_raises_no_alarm() -> None:
    rng = np.random.default_rng(3)
    cal = OnlineCalibrator(NOMINAL, window=100, pixel_sigma_px=0.5)
    for i, p in enumerate(ee_path(150, seed=4)):
        uv = pixels(TRUE, p[None]) + rng.normal(0, 0.5, (1, 2))
        if i % 5 == 0:  # 20% of the detections are somewhere else entirely
            uv = rng.uniform(0, 224, (1, 2))
        update = cal.observe(p[None], uv)
    assert update.n_inliers <= 0.85 * update.n_points
    mm, deg = pose_error(cal.T_cam_world, TRUE)
    assert mm < 0.005 and deg < 0.3
    quiet = OnlineCalibrator(NOMINAL, window=100, pixel_sigma_px=0.5)
    for p in ee_path(200, seed=5):
        update = quiet.observe(p[None], pixels(NOMINAL, p[None]) + rng.normal(0, 0.5, (1, 2)))
        assert not update.updated and not update.alarm, update.reason
    assert np.array_equal(quiet.T_cam_world, NOMINAL.T_cam_world.double().numpy())


def test_windows_that_cannot_constrain_the_pose_are_refused_and_say_why() -> None:
    cal = OnlineCalibrator(NOMINAL)
    start = cal.T_cam_world.copy()
    update = cal.observe(np.zeros((1, 3)), None)  # not seen
    assert "too few correspondences" in update.reason and not update.updated
    for _ in range(30):  # the robot holds still
        update = cal.observe(np.array([[0.5, 0.0, 0.2]]), pixels(TRUE, np.array([[0.5, 0.0, 0.2]])))
    assert "too few distinct points" in update.reason
    cal.reset()
    for s in np.linspace(0, 1, 40):  # a straight line
        p = np.array([[0.3 + 0.4 * s, 0.1, 0.2]])
        update = cal.observe(p, pixels(TRUE, p))
    assert "nearly on a line" in update.reason and update.estimate is None
    assert np.array_equal(cal.T_cam_world, start)
    with pytest.raises(CalibrationError, match=r"pixels \(N, 2\).*\(2, 3\), \(3, 2\)"):
        cal.observe(np.zeros((2, 3)), np.zeros((3, 2)))


SMALL = NOMINAL.resized(64, 48)  # a keypoint network's image: a pixel is about 2 cm at the gripper
SMALL_TRUE = DRIFT.cameras(SMALL)[0]
#: five points along an arm, base first (world frame, m)
ARM = np.array([[0.0, 0.0, 0.05], [0.1, 0.0, 0.4], [0.35, 0.05, 0.5], [0.5, 0.05, 0.3], [0.55, 0.05, 0.2]])


def biased_arm_frames(n: int, moving: bool, seed: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Frames of ARM seen by SMALL_TRUE, every point 0.5 px off in its own fixed direction (a
    keypoint network's systematic error) plus 0.1 px noise; the arm wanders over the workspace or
    (``moving`` False) trembles by 3 mm."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(len(ARM), 2))
    bias = 0.5 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    path = ee_path(n, seed=seed)
    points = [
        np.vstack([ARM[:1], 0.3 * ARM[1:] + 0.7 * path[t]]) if moving else ARM + rng.uniform(-0.003, 0.003, ARM.shape)
        for t in range(n)
    ]
    return points, [pixels(SMALL_TRUE, p) + bias + rng.normal(0, 0.1, p[:, :2].shape) for p in points]


def test_with_a_per_point_bias_the_covariance_owns_up_and_an_uncertain_fit_is_not_taken() -> None:
    """Each point's fixed sub-pixel offset, the arm moving: assumed independent (``bias_sigma_px``
    0), the fit is taken and lands centimetres off with a covariance of millimetres; modelled, the
    covariance covers the fit's error, and a fit that uncertain does not replace a 1 cm / 1 deg
    start (the drift alarm may rise: the move shows along the directions the motion pins down)."""
    points, uv = biased_arm_frames(150, moving=True, seed=8)
    start = DriftSetting(translation_m=(0.01, 0.0, 0.0), rotation_deg=(0.0, 1.0, 0.0)).cameras(SMALL_TRUE)[0]
    naive = OnlineCalibrator(start, pixel_sigma_px=0.5, ransac_px=2.0)
    modelled = OnlineCalibrator(start, pixel_sigma_px=0.5, ransac_px=2.0, bias_sigma_px=0.5)
    for p, u in zip(points, uv, strict=True):
        last_naive, last = naive.observe(p, u), modelled.observe(p, u)
        assert not last.updated, last.reason
    mm_naive = pose_error(naive.T_cam_world, SMALL_TRUE)[0]
    assert mm_naive > 0.02 and mm_naive > 4 * last_naive.std_m_deg[0]  # overconfident
    assert last.estimate is not None and np.array_equal(modelled.T_cam_world, start.T_cam_world.double().numpy())
    mm_fit, deg_fit = pose_error(last.estimate, SMALL_TRUE)
    std_m, std_deg = last.std_m_deg
    assert mm_fit < 3 * std_m and deg_fit < 3 * std_deg and std_m > 3 * last_naive.std_m_deg[0]


def test_a_biased_still_window_is_refused_instead_of_setting_the_pose() -> None:
    """A trembling arm: every frame repeats the same biased pixels, so the window is worth one
    frame; the fit is refused as too uncertain and the calibration stays where it was."""
    points, uv = biased_arm_frames(100, moving=False, seed=9)
    start = DriftSetting(translation_m=(0.01, 0.0, 0.0), rotation_deg=(0.0, 1.0, 0.0)).cameras(SMALL_TRUE)[0]
    naive = OnlineCalibrator(start, pixel_sigma_px=0.5, ransac_px=2.0)
    modelled = OnlineCalibrator(start, pixel_sigma_px=0.5, ransac_px=2.0, bias_sigma_px=0.5)
    for p, u in zip(points, uv, strict=True):
        naive.observe(p, u)
        update = modelled.observe(p, u)
        assert not update.updated, update.reason
    assert "does not constrain the pose well enough" in update.reason
    assert np.array_equal(modelled.T_cam_world, start.T_cam_world.double().numpy())
    assert pose_error(naive.T_cam_world, SMALL_TRUE)[0] > 0.03  # without the model: 10 mm -> centimetres


def test_frames_that_barely_differ_in_the_image_do_not_join_the_window() -> None:
    """With ``min_motion_px``, a trembling arm's frames (under 0.2 px apart here) repeat the first
    frame's errors: they stay out of the window and the alarm's counts do not move; a frame that
    moved joins."""
    points, uv = biased_arm_frames(40, moving=False, seed=11)
    cal = OnlineCalibrator(SMALL, pixel_sigma_px=0.5, min_motion_px=1.0)
    updates = [cal.observe(p, u) for p, u in zip(points, uv, strict=True)]
    assert len(cal.frames) == 1 and not any(u.updated or u.alarm for u in updates)
    assert all("barely differs in the image" in u.reason and "not added" in u.reason for u in updates[1:])
    assert (cal._above, cal._below) == (0, 1)  # the hysteresis saw the first frame only
    moved = np.vstack([ARM[:1], ARM[1:] + [0.0, 0.05, 0.0]])
    cal.observe(moved, pixels(SMALL_TRUE, moved))
    assert len(cal.frames) == 2
    with pytest.raises(CalibrationError, match="min_motion_px"):
        OnlineCalibrator(SMALL, min_motion_px=-1.0)


def test_the_bias_covariance_matches_refits_under_random_offsets() -> None:
    """The systematic error's share of the covariance (first-order propagation) against the spread
    of refits of exact pixels shifted by random per-point offsets (Monte Carlo, 300 draws)."""
    rng = np.random.default_rng(12)
    points = np.concatenate([np.vstack([ARM[:1], 0.3 * ARM[1:] + 0.7 * e]) for e in ee_path(40, seed=13)])
    rows, exact = np.tile(np.arange(len(ARM)), 40), pixels(SMALL_TRUE, points)
    conf, T_true = rng.uniform(0.5, 1.0, len(points)), SMALL_TRUE.T_cam_world.double().numpy()
    modelled = OnlineCalibrator(SMALL_TRUE, pixel_sigma_px=0.5, bias_sigma_px=0.3)
    plain = OnlineCalibrator(SMALL_TRUE, pixel_sigma_px=0.5)
    bias_part = modelled._fit(points, exact, conf, rows, T_true)[1] - plain._fit(points, exact, conf, rows, T_true)[1]
    offsets = [
        modelled._fit(points, exact + rng.normal(0, 0.3, (len(ARM), 2))[rows], conf, rows, T_true)[3]
        for _ in range(300)
    ]
    empirical = np.cov(np.array(offsets).T)
    np.testing.assert_allclose(np.diag(empirical), np.diag(bias_part), rtol=0.25)
    assert plain._fit(points, exact, conf, rows, T_true)[1].trace() < 0.5 * bias_part.trace()  # it matters here


def test_a_bump_mid_episode_is_detected_and_followed() -> None:
    """The camera is knocked after 40 frames: the window holds the old pose's points until they
    drop out, so the alarm comes once the new pose's points outnumber them (about half a window)."""
    rng = np.random.default_rng(6)
    cal = OnlineCalibrator(NOMINAL, window=30, pixel_sigma_px=0.5)
    points = ee_path(100, seed=7)
    for p in points[:40]:
        assert not cal.observe(p[None], pixels(NOMINAL, p[None]) + rng.normal(0, 0.5, (1, 2))).updated
    first = None
    for i, p in enumerate(points[40:]):
        update = cal.observe(p[None], pixels(TRUE, p[None]) + rng.normal(0, 0.5, (1, 2)))
        first = i if first is None and update.updated else first
    assert first is not None and first <= 30, first
    mm, deg = pose_error(cal.T_cam_world, TRUE)
    assert mm < 0.005 and deg < 0.3


def test_the_chain_rule_jacobian_equals_forward_mode_autograd() -> None:
    """The fit's pixel Jacobian (chain rule: autograd per point, SO(3)'s left Jacobian) against
    functorch's forward mode through the whole residual, with distortion, away from theta = 0."""
    distorted = Camera(
        NOMINAL.K, NOMINAL.T_cam_world, NOMINAL.width, NOMINAL.height, torch.tensor([0.1, -0.05, 1e-3, 2e-3, 0.01])
    )
    cal = OnlineCalibrator(distorted)
    points = ee_path(50, seed=3)
    confidence = np.random.default_rng(3).uniform(0.5, 1.0, 50)
    T0 = torch.as_tensor(TRUE.T_cam_world.double().numpy())
    theta = torch.tensor([0.01, -0.02, 0.03, 0.01, 0.02, -0.01], dtype=torch.float64)
    forward = torch.func.jacfwd(cal._residual_fn(T0, points, pixels(distorted, points), confidence))(theta)
    chained = cal._pixel_jacobian_fn(T0, points, confidence)(theta)
    assert torch.allclose(chained, forward, rtol=1e-9, atol=1e-9 * float(forward.abs().max()))


@pytest.mark.parametrize("context", ["no_grad", "inference_mode"])
def test_updates_work_inside_a_control_loops_no_grad(context: str) -> None:
    """Control loops run policies under torch.no_grad() or inference_mode(); the fit's Jacobian
    uses autograd and must work there too."""
    cal = OnlineCalibrator(NOMINAL, window=60)
    with getattr(torch, context)():
        updates = [cal.observe(p[None], pixels(TRUE, p[None])) for p in ee_path(40)]
    assert any(u.updated for u in updates)
    assert pose_error(cal.T_cam_world, TRUE)[0] < 1e-6
