"""Camera calibration: intrinsics from board images, extrinsics from a known board pose or by
hand-eye (board on the gripper), differentiable refinement through our FK and projection, and
online extrinsics from the robot's own motion (:class:`OnlineCalibrator`), kept from the ArUco
marker on the gripper or, markerless, from the links a keypoint network finds
(:class:`KeypointDetector`, :func:`train_keypoints`) while a policy works (:class:`MarkerTracker`,
:class:`KeypointTracker`, :class:`SelfCalibratingPolicy`; the marker itself is
:mod:`geoprop_fk.markers`, below both this package and the simulator).

Public names are imported on first use, so the command line's parser (``calibration.cli``) does
not pay for torch or OpenCV until a command runs.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

#: What online calibration detects: the ArUco marker on the gripper, or a keypoint detector's links.
ONLINE_CALIBRATION = ("marker", "keypoints")

#: public name -> module that defines it, relative to this package (imported lazily by ``__getattr__``;
#: the boards live below both the calibration tools and the simulator).
_LAZY = {
    "Board": "..boards",
    "CalibrationError": "..exceptions",
    "CharucoSpec": "..boards",
    "CheckerBoard": "..boards",
    "parse_board": "..boards",
    "detect_corners": "detect",
    "detect_in_files": "detect",
    "list_images": "detect",
    "read_image": "detect",
    "HandEyeResult": "extrinsics",
    "board_pose_in_camera": "extrinsics",
    "calibrate_hand_eye": "extrinsics",
    "check_motion_diversity": "extrinsics",
    "extrinsics_from_board_pose": "extrinsics",
    "hand_eye_from_detections": "extrinsics",
    "joint_states_by_name": "extrinsics",
    "joints_moving_link": "extrinsics",
    "IntrinsicsResult": "intrinsics",
    "calibrate_intrinsics": "intrinsics",
    "calibrate_intrinsics_from_detections": "intrinsics",
    "ArucoMarker": "..markers",
    "Detection": "..markers",
    "MarkerDetector": "..markers",
    "MarkerTracker": "tracking",
    "KeypointTracker": "tracking",
    "PointTracker": "tracking",
    "KeypointDetector": "keypoints",
    "KeypointTraining": "keypoints",
    "default_keypoint_links": "keypoints",
    "train_keypoints": "keypoints",
    "SelfCalibratingPolicy": "tracking",
    "OnlineCalibrator": "online",
    "OnlineUpdate": "online",
    "JointRefinementResult": "refine",
    "RefinementResult": "refine",
    "hand_eye_rms_px": "refine",
    "refine_hand_eye": "refine",
    "refine_intrinsics_and_hand_eye": "refine",
}

if TYPE_CHECKING:  # for type checkers and IDEs
    from ..boards import Board, CharucoSpec, CheckerBoard, parse_board
    from ..exceptions import CalibrationError
    from ..markers import ArucoMarker, Detection, MarkerDetector
    from .detect import detect_corners, detect_in_files, list_images, read_image
    from .extrinsics import (
        HandEyeResult,
        board_pose_in_camera,
        calibrate_hand_eye,
        check_motion_diversity,
        extrinsics_from_board_pose,
        hand_eye_from_detections,
        joint_states_by_name,
        joints_moving_link,
    )
    from .intrinsics import IntrinsicsResult, calibrate_intrinsics, calibrate_intrinsics_from_detections
    from .keypoints import KeypointDetector, KeypointTraining, default_keypoint_links, train_keypoints
    from .online import OnlineCalibrator, OnlineUpdate
    from .refine import (
        JointRefinementResult,
        RefinementResult,
        hand_eye_rms_px,
        refine_hand_eye,
        refine_intrinsics_and_hand_eye,
    )
    from .tracking import KeypointTracker, MarkerTracker, PointTracker, SelfCalibratingPolicy


def __getattr__(name: str) -> object:
    """Resolve a public name on first use (``from geoprop_fk.calibration import X`` works as usual)."""
    if name in _LAZY:
        module = _LAZY[name]
        value = getattr(importlib.import_module(module if module.startswith(".") else f".{module}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "ArucoMarker",
    "Board",
    "CalibrationError",
    "CharucoSpec",
    "CheckerBoard",
    "Detection",
    "HandEyeResult",
    "IntrinsicsResult",
    "JointRefinementResult",
    "KeypointDetector",
    "KeypointTracker",
    "KeypointTraining",
    "MarkerDetector",
    "MarkerTracker",
    "ONLINE_CALIBRATION",
    "OnlineCalibrator",
    "OnlineUpdate",
    "PointTracker",
    "RefinementResult",
    "SelfCalibratingPolicy",
    "board_pose_in_camera",
    "calibrate_hand_eye",
    "calibrate_intrinsics",
    "calibrate_intrinsics_from_detections",
    "check_motion_diversity",
    "default_keypoint_links",
    "detect_corners",
    "detect_in_files",
    "extrinsics_from_board_pose",
    "hand_eye_from_detections",
    "hand_eye_rms_px",
    "joint_states_by_name",
    "joints_moving_link",
    "list_images",
    "parse_board",
    "read_image",
    "refine_hand_eye",
    "refine_intrinsics_and_hand_eye",
    "train_keypoints",
]
