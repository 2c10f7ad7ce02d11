"""Calibrated cameras: projection, image transforms, feature-grid mapping, files and drift."""

from .camera import Camera, read_camera
from .drift import ExtrinsicDrift, sample_drifts
from .files import write_camera
from .grid import FeatureGrid
from .mount import CameraMount, mounted_T_cam_world
from .projection import project_points
from .rig import CameraRig
from .transforms import look_at

__all__ = [
    "Camera",
    "CameraMount",
    "CameraRig",
    "ExtrinsicDrift",
    "FeatureGrid",
    "look_at",
    "mounted_T_cam_world",
    "project_points",
    "read_camera",
    "sample_drifts",
    "write_camera",
]
