"""Cameras fixed to a robot link (eye-in-hand): the extrinsics follow the link's forward kinematics.

A mounted camera's pose in its link's frame, ``T_link_cam`` (OpenCV camera axes: x right, y
down, z forward), is constant; at every joint state ``T_world_cam = T_world_link(q) @ T_link_cam``
and the camera's extrinsics are its rigid inverse, ``T_cam_world``. :func:`mounted_T_cam_world`
computes them in torch, differentiably (w.r.t. the link pose, hence the joint values through FK,
and w.r.t. ``T_link_cam``), for any batch of link poses.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..exceptions import CameraError
from .transforms import validate_rotation


@dataclass(frozen=True, eq=False)  # compare with allclose: T_link_cam is an array
class CameraMount:
    """Where a camera sits on the robot.

    Attributes:
        link: the robot link (URDF link, MJCF body) the camera is fixed to.
        T_link_cam: (4, 4) float64, the camera's pose (OpenCV axes) in the link's frame.
    """

    link: str
    T_link_cam: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.link, str) or not self.link:
            raise CameraError(f"a camera mount needs the name of a robot link, got {self.link!r}")
        try:
            T = np.asarray(
                self.T_link_cam.detach().cpu() if isinstance(self.T_link_cam, torch.Tensor) else self.T_link_cam,
                dtype=np.float64,
            )
        except (TypeError, ValueError) as err:
            raise CameraError(f"mount on {self.link!r}: T_link_cam must be a numeric 4x4 matrix") from err
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise CameraError(f"mount on {self.link!r}: T_link_cam must be a finite 4x4 matrix, got shape {T.shape}")
        if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-12:
            raise CameraError(
                f"mount on {self.link!r}: T_link_cam's last row must be [0, 0, 0, 1], got {T[3].tolist()}"
            )
        validate_rotation(T[:3, :3], f"mount on {self.link!r}: T_link_cam's rotation")
        object.__setattr__(self, "T_link_cam", T)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "camera mount") -> CameraMount:
        """``{"link": name, "T_link_cam": 4x4 list of rows}`` (the camera file's ``mount``)."""
        if not isinstance(data, Mapping) or "link" not in data or "T_link_cam" not in data:
            raise CameraError(f"{source}: 'mount' must be a mapping with 'link' and 'T_link_cam', got {data!r}")
        try:
            return cls(str(data["link"]), np.asarray(data["T_link_cam"], dtype=np.float64))
        except (TypeError, ValueError) as err:
            raise CameraError(f"{source}: mount's T_link_cam must be a 4x4 list of numbers") from err
        except CameraError as err:
            raise CameraError(f"{source}: {err}") from err

    def to_dict(self) -> dict[str, Any]:
        return {"link": self.link, "T_link_cam": self.T_link_cam.tolist()}

    def T_cam_world(self, T_world_link: torch.Tensor) -> torch.Tensor:
        """The camera's extrinsics (..., 4, 4) for link poses ``T_world_link`` (..., 4, 4), in their
        dtype and device; :func:`mounted_T_cam_world`."""
        T_link_cam = torch.as_tensor(self.T_link_cam, dtype=T_world_link.dtype, device=T_world_link.device)
        return mounted_T_cam_world(T_world_link, T_link_cam)

    def allclose(self, other: CameraMount | None, atol: float = 1e-12) -> bool:
        return (
            other is not None
            and self.link == other.link
            and np.allclose(self.T_link_cam, other.T_link_cam, atol=atol, rtol=0)
        )


def mounted_T_cam_world(T_world_link: torch.Tensor, T_link_cam: torch.Tensor) -> torch.Tensor:
    """``T_cam_world = (T_world_link @ T_link_cam)^-1`` (..., 4, 4), inverted as a rigid transform
    (``[R^T, -R^T t]``: exact for rotations, and cheap), differentiable w.r.t. both."""
    if T_world_link.shape[-2:] != (4, 4) or T_link_cam.shape != (4, 4):
        raise CameraError(
            f"mounted_T_cam_world needs T_world_link (..., 4, 4) and T_link_cam (4, 4), got "
            f"{tuple(T_world_link.shape)} and {tuple(T_link_cam.shape)}"
        )
    return invert_rigid(T_world_link @ T_link_cam)


def invert_rigid(T: torch.Tensor) -> torch.Tensor:
    """The inverse (..., 4, 4) of rigid transforms ``T`` (..., 4, 4): ``[R^T, -R^T t]``, exact for
    rotations and differentiable (torch's counterpart of :func:`~geoprop_fk.camera.transforms.invert_T`)."""
    R_t = T[..., :3, :3].transpose(-1, -2)
    t = -(R_t @ T[..., :3, 3:4])
    bottom = torch.zeros_like(T[..., 3:4, :])
    bottom[..., 3] = 1.0
    return torch.cat((torch.cat((R_t, t), -1), bottom), -2)
