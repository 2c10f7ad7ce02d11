"""Calibrated cameras: projection, image transforms, feature-grid mapping, files and drift."""

from .camera import Camera, read_camera
from .drift import ExtrinsicDrift, sample_drifts
from .files import write_camera
from .grid import FeatureGrid
from .projection import project_points
from .rig import CameraRig
from .transforms import look_at

__all__ = [
    "Camera",
    "CameraRig",
    "ExtrinsicDrift",
    "FeatureGrid",
    "look_at",
    "project_points",
    "read_camera",
    "sample_drifts",
    "write_camera",
]
