"""URDF/MJCF-driven differentiable forward kinematics."""

from .robot import EEPoses, RobotModel, as_robot_model
from .spec import ArmSpec, GripperSpec, RobotSpec, available_specs, load_spec
from .tree import KinematicTree, mjcf_tree, urdf_tree

__all__ = [
    "ArmSpec",
    "EEPoses",
    "GripperSpec",
    "KinematicTree",
    "RobotModel",
    "RobotSpec",
    "as_robot_model",
    "available_specs",
    "load_spec",
    "mjcf_tree",
    "urdf_tree",
]
