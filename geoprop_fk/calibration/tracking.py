"""A policy that keeps its camera calibrated while it works.

:class:`PointTracker` turns each frame's joint state (FK: named robot points in the world) and
those points' detected pixels into an :class:`~geoprop_fk.calibration.online.OnlineCalibrator`
update, and holds the camera the policy should use now. Its two kinds: :class:`MarkerTracker`
(the four corners of the ArUco marker on the gripper) and :class:`KeypointTracker` (link
origins found by a :class:`~geoprop_fk.calibration.keypoints.KeypointDetector`, markerless).
:class:`SelfCalibratingPolicy` wraps a policy: every control step it detects, updates the
tracker and acts with the tracked camera (``select_action(obs, camera=...)``). Detection may run
on a larger image than the policy's (a real camera's full frame; in the simulator the same camera
rendered at ``detection_size``): the tracker calibrates that image's camera, whose extrinsics are
the policy camera's.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from ..camera import Camera
from ..exceptions import CalibrationError
from ..kinematics import RobotModel
from ..markers import ArucoMarker, MarkerDetector
from .keypoints import KeypointDetector
from .online import OnlineCalibrator, OnlineUpdate


def detection_size_for(camera: Camera, height: int = 480) -> tuple[int, int]:
    """(W, H) of the detection image: the policy camera's image scaled by a whole factor to at
    least ``height`` rows (a whole factor keeps the aspect exact, so the two cameras share
    extrinsics and their intrinsics differ by :meth:`Camera.resized` only)."""
    factor = max(1, -(-height // camera.height))
    return camera.width * factor, camera.height * factor


class PointTracker:
    """FK + the detected pixels of named robot points -> the policy camera's calibration now.

    Args:
        points_world: joint state (J,) float64 -> the points in the world (N, 3), in the order
            of the detections.
        camera: the policy's calibration to start from (raw image size).
        detection_size: (W, H) of the images the points are detected in (same aspect as ``camera``).
        calibrator_options: :class:`OnlineCalibrator` settings.
    """

    def __init__(
        self,
        points_world: Callable[[torch.Tensor], np.ndarray],
        camera: Camera,
        detection_size: tuple[int, int],
        **calibrator_options: Any,
    ) -> None:
        W, H = int(detection_size[0]), int(detection_size[1])
        if abs(W / H - camera.width / camera.height) > 1e-9:
            raise CalibrationError(
                f"detection_size {W}x{H} must keep the policy camera's aspect ({camera.width}x{camera.height})"
            )
        self.points_world, self.policy_camera = points_world, camera
        self.detection_size = (W, H)
        self.calibrator = OnlineCalibrator(camera.resized(W, H), **calibrator_options)
        self.last: OnlineUpdate | None = None
        self.updates = 0

    def reset(self, camera: Camera | None = None) -> None:
        """Forget the frames; start again from ``camera`` (default: the one given first)."""
        start = camera or self.policy_camera
        self.calibrator.reset(start.resized(*self.detection_size))
        self.last, self.updates = None, 0

    def observe(self, q: np.ndarray | torch.Tensor, uv_px: np.ndarray, confidence: np.ndarray) -> OnlineUpdate:
        """One frame: joint state ``q`` (J,), the points' pixels (N, 2) (NaN: not seen) and
        their confidences (N,)."""
        q_t = torch.as_tensor(np.asarray(q, dtype=np.float64), dtype=torch.float64)
        with torch.no_grad():
            points = self.points_world(q_t)
        uv = np.asarray(uv_px, dtype=np.float64)
        seen = bool(np.isfinite(uv).all(1).any())
        self.last = self.calibrator.observe(points, uv if seen else None, confidence)
        self.updates += int(self.last.updated)
        return self.last

    @property
    def camera(self) -> Camera:
        """The policy camera with the calibration in use."""
        return self.policy_camera.with_extrinsics(self.calibrator.T_cam_world)


class MarkerTracker(PointTracker):
    """:class:`PointTracker` on the four corners of the ArUco marker on the gripper.

    Args:
        robot: the robot model (its FK places the marker).
        marker: the marker on its end effector.
        camera: the policy's calibration to start from (raw image size).
        detection_size: (W, H) of the images the corners come from (same aspect as ``camera``).
        calibrator_options: :class:`OnlineCalibrator` settings (``pixel_sigma_px`` 0.5 by
            default: the marker corners' error in the simulator is 0.1 px median, 0.4 px at most).
    """

    def __init__(
        self,
        robot: RobotModel,
        marker: ArucoMarker,
        camera: Camera,
        detection_size: tuple[int, int],
        **calibrator_options: Any,
    ) -> None:
        self.robot, self.marker = robot, marker

        def corners_world(q: torch.Tensor) -> np.ndarray:
            return marker.points_world(robot(q.to(robot.dtype)).matrix[marker.arm])

        calibrator_options.setdefault("pixel_sigma_px", 0.5)
        super().__init__(corners_world, camera, detection_size, **calibrator_options)


class KeypointTracker(PointTracker):
    """:class:`PointTracker` on the link origins a :class:`KeypointDetector` finds.

    Args:
        robot: the robot model (built from its spec: :meth:`RobotModel.link_model` places the links).
        detector: the keypoint detector (its links, in its order).
        camera: the policy's calibration to start from (raw image size).
        detection_size: (W, H) of the images the keypoints come from (default: the detector's).
        calibrator_options: :class:`OnlineCalibrator` settings (``pixel_sigma_px`` by default the
            detector's validation median error at ``detection_size``, at least 0.5 px;
            ``ransac_px`` 4 of those: the calibrator's 5 px suits 480 px images, and in a 64 px
            one it let frames whose keypoints all moved by 3-8 px in, which pulled the fit away;
            ``bias_sigma_px`` that same error again: a network can be off on one link by about
            its typical error in one direction frame after frame, 0.6 px on MetaWorld's hand;
            ``min_motion_px`` 2 of those: the network's error changes with the pose, so frames of
            a pose that moved less than that in the image repeat their errors).
    """

    def __init__(
        self,
        robot: RobotModel,
        detector: KeypointDetector,
        camera: Camera,
        detection_size: tuple[int, int] | None = None,
        **calibrator_options: Any,
    ) -> None:
        if detector.info.robot != robot.name:
            raise CalibrationError(f"the keypoint detector was trained for {detector.info.robot!r}, not {robot.name!r}")
        self.robot, self.detector = robot, detector
        links = robot.link_model(list(detector.names)).to(torch.float64)
        size = detection_size or detector.image_size
        error = detector.pixel_error_px * size[0] / detector.image_size[0]
        calibrator_options.setdefault("pixel_sigma_px", max(0.5, error) if np.isfinite(error) else 1.0)
        calibrator_options.setdefault("ransac_px", 4.0 * calibrator_options["pixel_sigma_px"])
        calibrator_options.setdefault("bias_sigma_px", calibrator_options["pixel_sigma_px"])
        calibrator_options.setdefault("min_motion_px", 2.0 * calibrator_options["pixel_sigma_px"])

        def links_world(q: torch.Tensor) -> np.ndarray:
            return links(q).position.numpy()

        super().__init__(links_world, camera, size, **calibrator_options)


def tracker_for(
    robot: RobotModel,
    points: ArucoMarker | KeypointDetector,
    camera: Camera,
    detection_size: tuple[int, int] | None = None,
    **calibrator_options: Any,
) -> PointTracker:
    """The tracker of what is detected: a :class:`MarkerTracker` for an :class:`ArucoMarker`
    (``detection_size`` default: ``camera``'s), a :class:`KeypointTracker` for a
    :class:`KeypointDetector` (default: the detector's image size)."""
    if isinstance(points, ArucoMarker):
        return MarkerTracker(robot, points, camera, detection_size or camera.size, **calibrator_options)
    if isinstance(points, KeypointDetector):
        return KeypointTracker(robot, points, camera, detection_size, **calibrator_options)
    raise CalibrationError(f"points must be an ArucoMarker or a KeypointDetector, got {type(points).__name__}")


def detector_for(points: ArucoMarker | KeypointDetector) -> MarkerDetector | KeypointDetector:
    """What finds ``points`` in an image: a :class:`MarkerDetector`, or the keypoint detector itself."""
    return MarkerDetector(points) if isinstance(points, ArucoMarker) else points


class SelfCalibratingPolicy:
    """Wrap a policy (``select_action(obs, camera=)``, ``reset()``, ``camera``) so that its camera
    keeps itself calibrated from the robot in its images: the ArUco marker on the gripper or,
    markerless, a keypoint detector's links.

    Args:
        policy: e.g. a :class:`~geoprop_fk.policy.DiffusionPolicy`.
        robot: the robot model.
        points: what to detect: an :class:`ArucoMarker` or a :class:`KeypointDetector`.
        detection_size: (W, H) of the images :meth:`select_action` detects in (default: the
            policy's images themselves).
        calibrator_options: :class:`OnlineCalibrator` settings.
    """

    def __init__(
        self,
        policy: Any,
        robot: RobotModel,
        points: ArucoMarker | KeypointDetector,
        detection_size: tuple[int, int] | None = None,
        **calibrator_options: Any,
    ) -> None:
        self.policy = policy
        size = detection_size or policy.camera.size
        self.tracker = tracker_for(robot, points, policy.camera, size, **calibrator_options)
        self.detector = detector_for(points)

    def reset(self) -> None:
        """A new episode: the policy's queues are cleared; the calibration is kept (the camera
        does not move back when the robot resets)."""
        self.policy.reset()

    @property
    def camera(self) -> Camera:
        return self.tracker.camera

    def select_action(self, obs: Mapping[str, Any], detection_image: np.ndarray | None = None) -> np.ndarray:
        """Detect the points (in ``detection_image``, else in the policy's own image), update the
        calibration, then act with it. ``obs`` as the policy takes it (``qpos`` included)."""
        image = detection_image if detection_image is not None else _policy_image(obs, self.policy)
        found = self.detector.detect(np.asarray(image))
        self.tracker.observe(obs["qpos"], found.uv_px, found.confidence)
        return self.policy.select_action(obs, camera=self.tracker.camera)


def _policy_image(obs: Mapping[str, Any], policy: Any) -> np.ndarray:
    key = policy.image_key
    if key in obs:
        return obs[key]
    images = obs.get("images", {})
    name = key.removeprefix("img_")
    if name not in images:
        raise CalibrationError(f"the observation has no image {key!r} to detect the robot in; pass detection_image=")
    return images[name]
