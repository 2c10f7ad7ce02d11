"""A policy that keeps its camera calibrated while it works.

:class:`MarkerTracker` turns each frame's joint state (FK: the marker's corners in the world) and
the marker's detected corners into an :class:`~geoprop_fk.calibration.online.OnlineCalibrator`
update, and holds the camera the policy should use now. :class:`SelfCalibratingPolicy` wraps a
policy: every control step it detects the marker, updates the tracker and acts with the tracked
camera (``select_action(obs, camera=...)``). Detection runs on a larger image than the policy's
(a real camera's full frame; in the simulator the same camera rendered at ``detection_size``):
the tracker calibrates that image's camera, whose extrinsics are the policy camera's.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from ..camera import Camera
from ..exceptions import CalibrationError
from ..kinematics import RobotModel
from ..markers import ArucoMarker, MarkerDetector
from .online import OnlineCalibrator, OnlineUpdate


def detection_size_for(camera: Camera, height: int = 480) -> tuple[int, int]:
    """(W, H) of the detection image: the policy camera's image scaled by a whole factor to at
    least ``height`` rows (a whole factor keeps the aspect exact, so the two cameras share
    extrinsics and their intrinsics differ by :meth:`Camera.resized` only)."""
    factor = max(1, -(-height // camera.height))
    return camera.width * factor, camera.height * factor


class MarkerTracker:
    """FK + the marker's detected corners -> the policy camera's calibration now.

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
        W, H = int(detection_size[0]), int(detection_size[1])
        if abs(W / H - camera.width / camera.height) > 1e-9:
            raise CalibrationError(
                f"detection_size {W}x{H} must keep the policy camera's aspect ({camera.width}x{camera.height})"
            )
        self.robot, self.marker, self.policy_camera = robot, marker, camera
        self.detection_size = (W, H)
        calibrator_options.setdefault("pixel_sigma_px", 0.5)
        self.calibrator = OnlineCalibrator(camera.resized(W, H), **calibrator_options)
        self.last: OnlineUpdate | None = None
        self.updates = 0

    def reset(self, camera: Camera | None = None) -> None:
        """Forget the frames; start again from ``camera`` (default: the one given first)."""
        start = camera or self.policy_camera
        self.calibrator.reset(start.resized(*self.detection_size))
        self.last, self.updates = None, 0

    def observe(self, q: np.ndarray | torch.Tensor, uv_px: np.ndarray, confidence: np.ndarray) -> OnlineUpdate:
        """One frame: joint state ``q`` (J,), the marker's corners (4, 2) (NaN: not seen) and
        their confidences (4,)."""
        q_t = torch.as_tensor(np.asarray(q, dtype=np.float64), dtype=self.robot.dtype)
        with torch.no_grad():
            T_world_ee = self.robot(q_t).matrix[self.marker.arm]
        uv = np.asarray(uv_px, dtype=np.float64)
        seen = bool(np.isfinite(uv).all(1).any())
        self.last = self.calibrator.observe(self.marker.points_world(T_world_ee), uv if seen else None, confidence)
        self.updates += int(self.last.updated)
        return self.last

    @property
    def camera(self) -> Camera:
        """The policy camera with the calibration in use."""
        return self.policy_camera.with_extrinsics(self.calibrator.T_cam_world)


class SelfCalibratingPolicy:
    """Wrap a policy (``select_action(obs, camera=)``, ``reset()``, ``camera``) so that its camera
    keeps itself calibrated from the marker on the gripper.

    Args:
        policy: e.g. a :class:`~geoprop_fk.policy.DiffusionPolicy`.
        robot: the robot model.
        marker: the marker on the gripper.
        detection_size: (W, H) of the images :meth:`select_action` detects in (default: the
            policy's images themselves).
        calibrator_options: :class:`OnlineCalibrator` settings.
    """

    def __init__(
        self,
        policy: Any,
        robot: RobotModel,
        marker: ArucoMarker,
        detection_size: tuple[int, int] | None = None,
        **calibrator_options: Any,
    ) -> None:
        self.policy = policy
        self.detector = MarkerDetector(marker)
        self.tracker = MarkerTracker(
            robot, marker, policy.camera, detection_size or policy.camera.size, **calibrator_options
        )

    def reset(self) -> None:
        """A new episode: the policy's queues are cleared; the calibration is kept (the camera
        does not move back when the robot resets)."""
        self.policy.reset()

    @property
    def camera(self) -> Camera:
        return self.tracker.camera

    def select_action(self, obs: Mapping[str, Any], detection_image: np.ndarray | None = None) -> np.ndarray:
        """Detect the marker (in ``detection_image``, else in the policy's own image), update the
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
        raise CalibrationError(f"the observation has no image {key!r} to detect the marker in; pass detection_image=")
    return images[name]
