"""Camera calibration: intrinsics from board images, extrinsics from a known board pose or by
hand-eye (board on the gripper), differentiable refinement through our FK and projection."""

from .boards import Board, CalibrationError, CharucoSpec, CheckerBoard, parse_board
from .detect import detect_corners, detect_in_files, list_images, read_image
from .extrinsics import (
    HandEyeResult,
    board_pose_in_camera,
    calibrate_hand_eye,
    check_motion_diversity,
    extrinsics_from_board_pose,
    hand_eye_from_detections,
)
from .intrinsics import IntrinsicsResult, calibrate_intrinsics, calibrate_intrinsics_from_detections
from .refine import RefinementResult, refine_hand_eye

__all__ = [
    "Board",
    "CalibrationError",
    "CharucoSpec",
    "CheckerBoard",
    "HandEyeResult",
    "IntrinsicsResult",
    "RefinementResult",
    "board_pose_in_camera",
    "calibrate_hand_eye",
    "calibrate_intrinsics",
    "calibrate_intrinsics_from_detections",
    "check_motion_diversity",
    "detect_corners",
    "detect_in_files",
    "extrinsics_from_board_pose",
    "hand_eye_from_detections",
    "list_images",
    "parse_board",
    "read_image",
    "refine_hand_eye",
]
