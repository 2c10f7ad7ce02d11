"""geoprop-fk: ground robot proprioception in vision (GeoProp).

Joint states -> URDF-driven differentiable FK -> EE poses -> calibrated camera projection ->
feature-grid sampling in a torch adapter. Conventions (see README): ``T_a_b`` maps points from
frame b to frame a; quaternions are wxyz; cameras use OpenCV axes (x right, y down, z forward).

The public names below are imported on first use, so ``import geoprop_fk`` (and the command
line's ``--help``) does not pay for torch, OpenCV or MuJoCo until they are needed.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ._gl import set_default_gl_backend

set_default_gl_backend()  # before anything imports mujoco (pytorch-kinematics does)

from .exceptions import (  # noqa: E402
    CameraError,
    GeoPropError,
    JointInputError,
    RobotDescriptionError,
    RobotSpecError,
)

__version__ = "0.1.0"

#: public name -> module that defines it (imported lazily by ``__getattr__``).
_LAZY = {
    "EEPoses": "geoprop_fk.kinematics",
    "RobotModel": "geoprop_fk.kinematics",
    "RobotSpec": "geoprop_fk.kinematics",
    "available_specs": "geoprop_fk.kinematics",
    "load_spec": "geoprop_fk.kinematics",
    "Camera": "geoprop_fk.camera",
    "CameraRig": "geoprop_fk.camera",
    "ExtrinsicDrift": "geoprop_fk.camera",
    "FeatureGrid": "geoprop_fk.camera",
    "sample_drifts": "geoprop_fk.camera",
    "GeoPropAdapter": "geoprop_fk.nn",
    "EncoderSettings": "geoprop_fk.nn",
    "build_encoder": "geoprop_fk.nn",
}

if TYPE_CHECKING:  # for type checkers and IDEs
    from .camera import Camera, CameraRig, ExtrinsicDrift, FeatureGrid, sample_drifts
    from .kinematics import EEPoses, RobotModel, RobotSpec, available_specs, load_spec
    from .nn import EncoderSettings, GeoPropAdapter, build_encoder


def __getattr__(name: str) -> object:
    """Resolve a public name on first use (``from geoprop_fk import RobotModel`` works as usual)."""
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'geoprop_fk' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "Camera",
    "CameraError",
    "CameraRig",
    "EEPoses",
    "EncoderSettings",
    "ExtrinsicDrift",
    "FeatureGrid",
    "GeoPropAdapter",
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
