"""geoprop-fk: ground robot proprioception in vision (GeoProp).

Joint states -> URDF-driven differentiable FK -> EE poses -> calibrated camera projection ->
feature-grid sampling in a torch adapter. Conventions (see README): ``T_a_b`` maps points from
frame b to frame a; quaternions are wxyz; cameras use OpenCV axes (x right, y down, z forward).
"""

from ._gl import set_default_gl_backend

set_default_gl_backend()  # before anything imports mujoco (pytorch-kinematics does)

from .exceptions import (  # noqa: E402
    CameraError,
    GeoPropError,
    JointInputError,
    RobotDescriptionError,
    RobotSpecError,
)
from .kinematics import EEPoses  # noqa: E402, RobotModel, RobotSpec, available_specs, load_spec

__version__ = "0.1.0"

_LAZY = {
    "GeoPropAdapter": ("geoprop_fk.nn", "GeoPropAdapter"),
    "build_encoder": ("geoprop_fk.nn", "build_encoder"),
}


def __getattr__(name: str) -> object:
    """``from geoprop_fk import GeoPropAdapter`` without importing torchvision/timm up front."""
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'geoprop_fk' has no attribute {name!r}")


__all__ = [
    "Camera",
    "CameraError",
    "CameraRig",
    "ExtrinsicDrift",
    "FeatureGrid",
    "GeoPropAdapter",
    "EEPoses",
    "GeoPropError",
    "JointInputError",
    "RobotDescriptionError",
    "RobotModel",
    "RobotSpec",
    "RobotSpecError",
    "__version__",
    "available_specs",
    "build_encoder",
    "load_spec",
    "sample_drifts",
]
