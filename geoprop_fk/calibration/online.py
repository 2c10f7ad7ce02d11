"""Online extrinsics from the robot's own motion: every frame pairs known 3-D points (FK of the
robot's joint states, in the world frame) with their detected pixels, so the camera calibrates
itself while the robot works. Intrinsics stay fixed.

:class:`OnlineCalibrator` keeps a sliding window of (point, pixel, confidence) and at every frame:

1. refuses a window that cannot constrain the pose (too few points, too few distinct points,
   points nearly on a line) and says why;
2. fits the pose robustly: OpenCV's RANSAC PnP (``cv2.solvePnPRansac``) from the calibration in
   use, then Levenberg-Marquardt on the inliers' reprojection error (our differentiable
   projection) with a Gaussian prior on the calibration in use, giving ``T_cam_world`` and its
   covariance (6, 6) over ``[rotation vector (rad), translation (m)]``, the rotation applied on
   the left of ``R_cam_world`` (:func:`~geoprop_fk.calibration.refine.levenberg_marquardt`'s
   update);
3. tests the calibration in use against the fit: the drop in chi-square (pixel residuals over
   ``pixel_sigma_px``) is chi-square with 6 degrees of freedom when the camera has not moved; a
   drop beyond the ``alarm_p`` quantile on ``alarm_on_frames`` frames in a row raises the drift
   alarm, and only then does the calibration in use become the fit (hysteresis: the alarm falls
   after ``alarm_off_frames`` quiet frames, so it does not chatter). Once a fit is in use, a
   later fit that agrees with it (no alarm) and is more certain (smaller covariance trace)
   replaces it, so the estimate keeps improving as the robot moves; the user's own calibration is
   replaced only under the alarm. An update never raises the window's error: a fit no better than
   the calibration in use is not taken.
4. detections may carry a systematic error (a keypoint network off on one link in the same
   direction frame after frame) that averaging over frames does not remove. With
   ``bias_sigma_px`` > 0 each point (its row in the frame) has an unknown pixel offset of that
   scale, shared by all its frames, and the fit's covariance adds what those offsets do to the
   pose; the fit itself stays least squares. A window of near-identical frames is then about as
   uncertain as one frame: it is refused, and a drop in chi-square counts as drift only if the
   fit is also beyond the ``alarm_p`` quantile of that covariance (its Mahalanobis distance from
   the calibration in use). Such an error also changes with the pose, smoothly: with
   ``min_motion_px`` > 0 a frame whose points all moved less than that in the image since the
   newest frame in the window does not join it (its errors would repeat that frame's). A fit
   too uncertain to use still counts towards the drift alarm.
5. a camera that moves mid-run (a bump) is a change point: every frame is tested on its own
   against the calibration in use (most of its points beyond the per-point ``alarm_p`` quantile);
   when the newest ``alarm_on_frames`` frames are all off it and an older frame was on it, the
   frames from before the move leave the window, so the fit sees the new pose only.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from ..camera import Camera
from ..camera.projection import project_points
from ..camera.transforms import make_T
from ..exceptions import CalibrationError
from .extrinsics import rotation_angle_deg
from .refine import _pinhole, _skew, _update, levenberg_marquardt


@dataclass(frozen=True)
class OnlineUpdate:
    """What one frame did.

    Attributes:
        T_cam_world: (4, 4) the calibration in use after this frame.
        estimate: (4, 4) this frame's fit of the window (taken or not), or None when no fit was
            made (the window was refused before fitting).
        covariance: (6, 6) of the fit over [rotation vector (rad), translation (m)] (the pixel
            noise's and, with ``bias_sigma_px``, the systematic error's), or None.
        rms_px: the fit's RMS reprojection error over the inliers (nan when refused).
        n_points, n_inliers: correspondences in the window, and those RANSAC kept.
        statistic: chi-square drop from the calibration in use to the fit (chi-square, 6 dof, when
            the camera has not moved; nan when refused).
        alarm: whether the drift alarm is up.
        updated: whether the calibration in use changed at this frame.
        reason: why (or why not) the calibration in use changed.
    """

    T_cam_world: np.ndarray
    estimate: np.ndarray | None
    covariance: np.ndarray | None
    rms_px: float
    n_points: int
    n_inliers: int
    statistic: float
    alarm: bool
    updated: bool
    reason: str

    @property
    def std_m_deg(self) -> tuple[float, float]:
        """The fit's largest standard deviation in translation (m) and rotation (deg), or nan."""
        if self.covariance is None:
            return float("nan"), float("nan")
        var = np.diag(self.covariance)
        return float(np.sqrt(var[3:].max())), float(np.degrees(np.sqrt(var[:3].max())))


def extrinsics_error(T_cam_world: np.ndarray, T_cam_world_true: np.ndarray) -> tuple[float, float]:
    """(camera centre error in mm, rotation error in degrees) of an extrinsics estimate (4, 4)."""
    T, T_true = np.asarray(T_cam_world, dtype=np.float64), np.asarray(T_cam_world_true, dtype=np.float64)
    centre, centre_true = -T[:3, :3].T @ T[:3, 3], -T_true[:3, :3].T @ T_true[:3, 3]
    return 1000.0 * float(np.linalg.norm(centre - centre_true)), rotation_angle_deg(T[:3, :3] @ T_true[:3, :3].T)


def _left_jacobian(w: torch.Tensor) -> torch.Tensor:
    """SO(3)'s left Jacobian J_l(w) (3, 3): d Exp(w + dw) = Exp(J_l dw) Exp(w) to first order."""
    th2 = float(w @ w)
    K = _skew(w)
    if th2 < 1e-12:
        return torch.eye(3, dtype=w.dtype) + 0.5 * K
    th = math.sqrt(th2)
    return torch.eye(3, dtype=w.dtype) + (1 - math.cos(th)) / th2 * K + (th - math.sin(th)) / (th2 * th) * (K @ K)


def chi2_6_quantile(p: float) -> float:
    """The x with P(chi-square(6) > x) = p (its survival function is e^(-x/2) (1 + x/2 + x^2/8))."""
    if not 0.0 < p < 1.0:
        raise CalibrationError(f"alarm_p must be a probability in (0, 1), got {p}")
    lo, hi = 0.0, 1000.0
    for _ in range(200):  # bisection on the decreasing survival function
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if math.exp(-mid / 2) * (1 + mid / 2 + mid * mid / 8) > p else (lo, mid)
    return (lo + hi) / 2


class OnlineCalibrator:
    """Keep a camera's extrinsics calibrated from FK points and their detected pixels.

    Args:
        camera: the calibration to start from (its intrinsics and distortion stay fixed).
        window: frames kept (the oldest drops out).
        pixel_sigma_px: the detections' pixel noise (the residuals' scale in the fit and the test).
        prior_sigma_m, prior_sigma_deg: the prior's scale around the calibration in use.
        ransac_px: RANSAC's inlier threshold in pixels.
        min_points: fewest inlier correspondences for a fit.
        min_spread_m: the points' second-largest spread (standard deviation along the second
            principal axis) below which they count as on a line.
        max_std_m, max_std_deg: a fit less certain than this is not taken.
        bias_sigma_px: the scale of each point's systematic pixel error, shared by all its frames
            (0: none, the errors are independent from frame to frame).
        min_motion_px: a frame joins the window only if one of its points moved at least this far
            in the image since the last frame that joined (0: every frame joins). A detector's
            error changes with the pose, so frames of a pose that barely changed repeat their
            errors rather than average them out; they would count as independent evidence.
        alarm_p: false-alarm probability of one frame's test.
        alarm_on_frames, alarm_off_frames: consecutive frames to raise / lower the alarm.
    """

    def __init__(
        self,
        camera: Camera,
        window: int = 100,
        pixel_sigma_px: float = 1.0,
        prior_sigma_m: float = 0.05,
        prior_sigma_deg: float = 5.0,
        ransac_px: float = 5.0,
        min_points: int = 12,
        min_spread_m: float = 0.01,
        max_std_m: float = 0.02,
        max_std_deg: float = 1.0,
        bias_sigma_px: float = 0.0,
        min_motion_px: float = 0.0,
        alarm_p: float = 1e-3,
        alarm_on_frames: int = 3,
        alarm_off_frames: int = 10,
    ) -> None:
        if not camera.has_extrinsics:
            raise CalibrationError("OnlineCalibrator needs a camera with extrinsics to start from")
        positive = {"window": window, "pixel_sigma_px": pixel_sigma_px, "prior_sigma_m": prior_sigma_m}
        positive |= {"prior_sigma_deg": prior_sigma_deg, "ransac_px": ransac_px, "min_points": min_points}
        positive |= {"alarm_on_frames": alarm_on_frames, "alarm_off_frames": alarm_off_frames}
        bad = {k: v for k, v in positive.items() if not v > 0}
        bad |= {k: v for k, v in {"bias_sigma_px": bias_sigma_px, "min_motion_px": min_motion_px}.items() if not v >= 0}
        if bad or min_points < 4:
            raise CalibrationError(
                "OnlineCalibrator needs positive settings (bias_sigma_px and min_motion_px >= 0) and min_points >= 4, "
                f"got {bad or min_points}"
            )
        self.nominal = camera
        self.window = window
        self.pixel_sigma_px, self.ransac_px, self.min_points = pixel_sigma_px, ransac_px, min_points
        self.prior_sigma = np.array([math.radians(prior_sigma_deg)] * 3 + [prior_sigma_m] * 3)
        self.min_spread_m, self.max_std_m, self.max_std_deg = min_spread_m, max_std_m, max_std_deg
        self.bias_sigma_px, self.min_motion_px = float(bias_sigma_px), float(min_motion_px)
        self.threshold = chi2_6_quantile(alarm_p)
        self.point_threshold = -2.0 * math.log(alarm_p)  # chi-square, 2 degrees of freedom
        self.alarm_on_frames, self.alarm_off_frames = alarm_on_frames, alarm_off_frames
        self.reset()

    def reset(self, camera: Camera | None = None) -> None:
        """Forget the window and the alarm; use ``camera`` (default: the starting one)."""
        self.T_cam_world = (camera or self.nominal).T_cam_world.detach().double().numpy().copy()
        # per frame: points (n, 3), pixels (n, 2), confidences (n,), each point's row in the frame (n,)
        self.frames: deque[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=self.window)
        self._moved: deque[bool] = deque(maxlen=self.window)  # per frame: most points off the calibration in use
        self.alarm, self._above, self._below = False, 0, 0
        self._in_use_cov: np.ndarray | None = None  # None: the starting calibration, not one of our fits

    @property
    def camera(self) -> Camera:
        """The calibration in use."""
        return self.nominal.with_extrinsics(self.T_cam_world)

    def observe(
        self, points_world: np.ndarray, uv_px: np.ndarray | None, confidence: np.ndarray | None = None
    ) -> OnlineUpdate:
        """Add one frame: points (N, 3) in the world frame, their pixels (N, 2) (None: not seen this
        frame; NaN rows: that point not seen) and confidences (N,) in [0, 1] (default 1)."""
        if uv_px is not None:
            pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
            uv = np.asarray(uv_px, dtype=np.float64)
            conf = np.ones(len(pts)) if confidence is None else np.asarray(confidence, dtype=np.float64).reshape(-1)
            if uv.shape != (len(pts), 2) or conf.shape != (len(pts),):
                raise CalibrationError(
                    f"a frame needs points (N, 3), pixels (N, 2) and confidences (N,); got {np.shape(points_world)}, "
                    f"{np.shape(uv_px)} and {np.shape(confidence) if confidence is not None else None}"
                )
            keep = np.isfinite(uv).all(1) & np.isfinite(pts).all(1) & (conf > 0)
            frame = (pts[keep], uv[keep], np.clip(conf[keep], 0.0, 1.0), np.flatnonzero(keep))
            motion = self._image_motion(frame)
            if motion < self.min_motion_px:
                return self._unchanged(
                    f"the frame barely differs in the image from the last one in the window (its points moved "
                    f"{motion:.2f} px at most < {self.min_motion_px:g} px): not added"
                )
            if len(frame[0]):
                self.frames.append(frame)
                self._moved.append(self._off_calibration(*frame[:3]))
        dropped = self._drop_frames_before_a_move()
        update = self._update()
        if dropped:
            reason = f"the camera moved: {dropped} frames from before the move left the window; {update.reason}"
            update = dataclasses.replace(update, reason=reason)
        return update

    def _image_motion(self, frame: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> float:
        """The largest pixel distance of a frame's points from the same points (rows) in the
        newest frame of the window (inf when none is shared or the window is empty)."""
        if not self.frames or not len(frame[0]):
            return math.inf
        _, last_uv, _, last_rows = self.frames[-1]
        shared, here, there = np.intersect1d(frame[3], last_rows, return_indices=True)
        if not len(shared):
            return math.inf
        return float(np.linalg.norm(frame[1][here] - last_uv[there], axis=1).max())

    def _unchanged(self, reason: str) -> OnlineUpdate:
        """A frame that leaves the window as it was: no fit, and the alarm's counts stay."""
        pts = self._window()[0]
        return OnlineUpdate(
            self.T_cam_world.copy(), None, None, float("nan"), len(pts), 0, float("nan"), self.alarm, False, reason
        )

    def _off_calibration(self, pts: np.ndarray, uv: np.ndarray, conf: np.ndarray) -> bool:
        """Whether most of a frame's points are off the calibration in use (each point's
        chi-square, 2 degrees of freedom, beyond the ``alarm_p`` quantile, its pixel variance the
        noise's plus the systematic error's; most, so that one outlier detection does not count)."""
        r = self._residual_fn(torch.as_tensor(self.T_cam_world), pts, uv, conf)(torch.zeros(6, dtype=torch.float64))
        noise_share = self.pixel_sigma_px**2 / (self.pixel_sigma_px**2 + self.bias_sigma_px**2)
        per_point = (r.reshape(-1, 2) ** 2).sum(1).numpy() * noise_share
        return bool((per_point > self.point_threshold).mean() > 0.5)

    def _drop_frames_before_a_move(self) -> int:
        """A change point: when the newest ``alarm_on_frames`` frames are all off the calibration
        in use and an older frame was on it, the camera moved in between: frames from before
        the move describe the old pose and leave the window. Returns how many left."""
        k = self.alarm_on_frames
        flags = list(self._moved)
        if len(flags) <= k or not all(flags[-k:]) or all(flags):
            return 0
        last_on = max(i for i, flag in enumerate(flags) if not flag)
        for _ in range(last_on + 1):
            self.frames.popleft()
            self._moved.popleft()
        return last_on + 1

    # ------------------------------------------------------------------ one update
    def _window(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not self.frames:
            return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)
        return tuple(np.concatenate(parts) for parts in zip(*self.frames, strict=True))  # type: ignore[return-value]

    def _refused(self, reason: str, n_points: int, n_inliers: int = 0) -> OnlineUpdate:
        self._count(False)
        return OnlineUpdate(
            self.T_cam_world.copy(),
            None,
            None,
            float("nan"),
            n_points,
            n_inliers,
            float("nan"),
            self.alarm,
            False,
            reason,
        )

    def _count(self, exceeded: bool) -> None:
        """Hysteresis: the alarm rises after alarm_on_frames exceedances in a row, falls after
        alarm_off_frames quiet frames in a row."""
        self._above, self._below = (self._above + 1, 0) if exceeded else (0, self._below + 1)
        if not self.alarm and self._above >= self.alarm_on_frames:
            self.alarm = True
        elif self.alarm and self._below >= self.alarm_off_frames:
            self.alarm = False

    def _update(self) -> OnlineUpdate:
        pts, uv, conf, rows = self._window()
        n = len(pts)
        if n < self.min_points:
            return self._refused(f"too few correspondences in the window ({n} < {self.min_points})", n)
        distinct = np.unique(np.round(pts, 3), axis=0)  # to the millimetre
        if len(distinct) < self.min_points:
            return self._refused(
                f"too few distinct points ({len(distinct)} < {self.min_points}): the robot barely moved", n
            )
        spread = np.linalg.svd(distinct - distinct.mean(0), compute_uv=False) / math.sqrt(len(distinct))
        if spread[1] < self.min_spread_m:
            return self._refused(
                f"the points lie nearly on a line (spread {1000 * spread[1]:.1f} mm across it < "
                f"{1000 * self.min_spread_m:.0f} mm): the rotation about it is unconstrained",
                n,
            )
        inliers, T_pnp = self._ransac(pts, uv)
        if inliers is None or T_pnp is None or len(inliers) < self.min_points:
            found = 0 if inliers is None else len(inliers)
            return self._refused(f"RANSAC found no pose that {self.min_points} points agree with ({found})", n, found)
        pts, uv, conf, rows = pts[inliers], uv[inliers], conf[inliers], rows[inliers]
        T_fit, cov, chi2_fit, offset = self._fit(pts, uv, conf, rows, T_pnp)
        chi2_now = self._chi2(self.T_cam_world, pts, uv, conf)
        statistic = chi2_now - chi2_fit
        rms = math.sqrt(chi2_fit / len(inliers)) * self.pixel_sigma_px  # confidence-weighted
        std_m = math.sqrt(np.diag(cov)[3:].max())
        std_deg = math.degrees(math.sqrt(np.diag(cov)[:3].max()))
        # a chi-square drop that the detections' systematic error could explain is no drift
        beyond_bias = self.bias_sigma_px == 0 or float(offset @ np.linalg.solve(cov, offset)) > self.threshold
        exceeded = statistic > self.threshold and beyond_bias
        self._count(exceeded)  # a fit too uncertain to use can still show that the camera moved
        if std_m > self.max_std_m or std_deg > self.max_std_deg:
            reason = (
                f"the window does not constrain the pose well enough (std {1000 * std_m:.1f} mm, {std_deg:.2f} deg "
                f"> {1000 * self.max_std_m:.0f} mm, {self.max_std_deg} deg)"
            )
            reason += "; the drift alarm is up" if self.alarm else ""
            return OnlineUpdate(
                self.T_cam_world.copy(), T_fit, cov, rms, n, len(inliers), statistic, self.alarm, False, reason
            )
        more_certain = self._in_use_cov is not None and np.trace(cov) < np.trace(self._in_use_cov)
        refine = not self.alarm and more_certain and 0 < statistic and not exceeded
        take = (self.alarm and statistic > 0) or refine
        if take:
            self.T_cam_world, self._in_use_cov = T_fit, cov
        if take and not refine:
            reason = f"drift alarm: chi-square drop {statistic:.1f} > {self.threshold:.1f}; the fit is in use"
        elif refine:
            reason = f"a more certain fit of the estimated calibration (std {1000 * std_m:.2f} mm, {std_deg:.3f} deg)"
        elif self.alarm:
            reason = "drift alarm up, but the fit is no better than the calibration in use"
        else:
            reason = f"no drift detected (chi-square drop {statistic:.1f}, threshold {self.threshold:.1f})"
        return OnlineUpdate(
            self.T_cam_world.copy(), T_fit, cov, rms, n, len(inliers), statistic, self.alarm, take, reason
        )

    def _ransac(self, pts: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(RANSAC's inliers, their pose refined by OpenCV's LM) from the calibration in use."""
        import cv2

        cam = self.nominal
        K = cam.K.detach().double().numpy()
        dist = cam.dist.detach().double().numpy() if cam.dist is not None else None
        rvec0 = cv2.Rodrigues(self.T_cam_world[:3, :3])[0]
        tvec0 = self.T_cam_world[:3, 3].reshape(3, 1).copy()
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            pts, uv, K, dist, rvec0, tvec0, useExtrinsicGuess=True, iterationsCount=200,
            reprojectionError=self.ransac_px, confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE,
        )  # fmt: skip
        if not ok or inliers is None or len(inliers) < 4:
            return None, None
        inliers = inliers.reshape(-1)
        rvec, tvec = cv2.solvePnPRefineLM(pts[inliers], uv[inliers], K, dist, rvec, tvec)
        return inliers, make_T(cv2.Rodrigues(rvec)[0], tvec.reshape(-1))

    def _residual_fn(self, T0: torch.Tensor, pts: np.ndarray, uv: np.ndarray, conf: np.ndarray):  # noqa: ANN202
        cam = self.nominal
        K = cam.K.detach().double()
        dist = cam.dist.detach().double() if cam.dist is not None else None
        P, target = torch.as_tensor(pts), torch.as_tensor(uv)
        weight = torch.as_tensor(np.sqrt(conf))[:, None] / self.pixel_sigma_px

        def pixels(theta: torch.Tensor) -> torch.Tensor:
            uv_pred, _, _ = project_points(P, K, _update(T0, theta), cam.width, cam.height, dist)
            return ((uv_pred - target) * weight).reshape(-1)

        return pixels

    def _pixel_jacobian_fn(self, T0: torch.Tensor, pts: np.ndarray, conf: np.ndarray):  # noqa: ANN202
        """theta -> the weighted pixel residuals' Jacobian (2N, 6) at ``_update(T0, theta)``.

        By the chain rule rather than forward-mode autograd through the whole residual (which costs
        ~60 ms per call on a window of 400 points in functorch's per-op overhead; this ~1 ms):
        d uv / d p_cam per point from reverse-mode autograd of our projection's pinhole and
        distortion, d p_cam / d theta = [-[R p]x J_l(w), I] for the update R = Exp(w) R0,
        t = t0 + v (J_l: SO(3)'s left Jacobian).
        """
        cam = self.nominal
        K = cam.K.detach().double()
        coeffs = list(cam.dist.detach().double().unbind()) if cam.dist is not None else []
        P = torch.as_tensor(pts)
        weight = (torch.as_tensor(np.sqrt(conf)) / self.pixel_sigma_px)[:, None, None]

        def jacobian(theta: torch.Tensor) -> torch.Tensor:
            # autograd inside a caller's no_grad() or inference_mode() (a control loop's) too: the
            # clones made here are ordinary tensors that autograd may record
            with torch.inference_mode(False), torch.enable_grad():
                w = theta.detach().clone()
                T = _update(T0.clone(), w)
                q = P.clone() @ T[:3, :3].T  # the rotated points, p_cam = q + t
                p_cam = (q + T[:3, 3]).requires_grad_(True)
                uv = _pinhole(p_cam, K.clone(), [c.clone() for c in coeffs])
                du = torch.autograd.grad(uv[:, 0].sum(), p_cam, retain_graph=True)[0]
                dv = torch.autograd.grad(uv[:, 1].sum(), p_cam)[0]
                duv_dp = torch.stack((du, dv), 1)  # (N, 2, 3): points are independent
                dp_dw = -_skew(q) @ _left_jacobian(w[:3])  # (N, 3, 3)
                J = torch.cat((duv_dp @ dp_dw, duv_dp), 2) * weight.clone()  # (N, 2, 6)
                return J.reshape(-1, 6).detach()

        return jacobian

    def _chi2(self, T: np.ndarray, pts: np.ndarray, uv: np.ndarray, conf: np.ndarray) -> float:
        r = self._residual_fn(torch.as_tensor(T), pts, uv, conf)(torch.zeros(6, dtype=torch.float64))
        return float(r @ r)

    def _fit(
        self, pts: np.ndarray, uv: np.ndarray, conf: np.ndarray, rows: np.ndarray, T_start: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """LM from ``T_start`` (the inliers' PnP pose: a few steps from the optimum) with the prior
        on the calibration in use -> (T, covariance (6, 6), chi-square, the fit's offset (6,) from
        the calibration in use in the update's coordinates, to first order).

        The covariance is the pixel noise's, ``H^-1 = (J^T J)^-1`` with the prior's rows in ``J``,
        plus, with ``bias_sigma_px`` > 0, the systematic error's: one pixel offset ``b`` per point
        (its row in the frame, ``rows``) shared by its frames moves the fit by ``H^-1 G b``, ``G``'s
        columns the sums of ``J^T w`` over that point's pixels (``w``: their weights), which adds
        ``bias_sigma_px^2 H^-1 G G^T H^-1``. The fit itself is unchanged: ordinary least squares.
        """
        import cv2

        T0 = torch.as_tensor(T_start)
        pixels = self._residual_fn(T0, pts, uv, conf)
        inv_sigma = torch.as_tensor(1.0 / self.prior_sigma)
        # the start's offset from the calibration in use, in the update's coordinates (to first order)
        R_offset = T_start[:3, :3] @ self.T_cam_world[:3, :3].T
        offset = torch.as_tensor(
            np.r_[cv2.Rodrigues(R_offset)[0].reshape(-1), T_start[:3, 3] - self.T_cam_world[:3, 3]]
        )

        def residual(theta: torch.Tensor) -> torch.Tensor:
            return torch.cat((pixels(theta), (offset + theta) * inv_sigma))

        pixel_jacobian = self._pixel_jacobian_fn(T0, pts, conf)

        def jacobian(theta: torch.Tensor) -> torch.Tensor:
            return torch.cat((pixel_jacobian(theta), torch.diag(inv_sigma)))

        theta, _, _, _ = levenberg_marquardt(residual, 6, max_iterations=10, tolerance=1e-10, jacobian=jacobian)
        J = jacobian(theta)
        cov = torch.linalg.inv(J.T @ J).numpy()
        if self.bias_sigma_px > 0:
            weight = np.repeat(np.sqrt(conf) / self.pixel_sigma_px, 2)  # per residual row (u, v)
            group = 2 * np.repeat(rows, 2) + np.tile([0, 1], len(rows))  # (point, axis) per row
            G = np.zeros((2 * (int(rows.max()) + 1), 6))
            np.add.at(G, group, J[: 2 * len(pts)].numpy() * weight[:, None])
            sensitivity = cov @ G.T  # (6, groups): the fit's shift per pixel of a point's offset
            cov = cov + self.bias_sigma_px**2 * sensitivity @ sensitivity.T
        r = pixels(theta)
        return _update(T0, theta).detach().numpy(), cov, float(r @ r), (offset + theta).detach().numpy()
