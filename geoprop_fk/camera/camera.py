"""``Camera``: intrinsics, optional distortion, extrinsics ``T_cam_world`` and image size.

OpenCV conventions throughout (x right, y down, z forward; ``p_cam = R p_world + t``; pixel
(0, 0) is the centre of the top-left pixel). Cameras are immutable values: image transforms and
drift return new cameras. Parameters are kept as float64 torch tensors; a camera built from
tensors that require grad stays differentiable w.r.t. them (calibration refines K and the
extrinsics through :meth:`Camera.project`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, overload

import numpy as np
import torch

from ..exceptions import CameraError
from .drift import ExtrinsicDrift
from .files import CameraFields, camera_fields_from_dict, read_camera_fields, write_camera
from .mount import CameraMount
from .projection import DIST_SIZES, ProjectionConstants, constants_from, project_with
from .transforms import make_T, validate_rotation

ArrayLike = np.ndarray | torch.Tensor | Sequence[Any]


def _as_tensor(value: ArrayLike, shape: tuple[int, ...], what: str, name: str) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        tensor = value if value.dtype == torch.float64 else value.to(torch.float64)
    else:
        try:
            tensor = torch.as_tensor(np.asarray(value, dtype=np.float64))
        except (TypeError, ValueError) as err:
            raise CameraError(f"camera {name!r}: {what} must be numeric, got {value!r}") from err
    if tuple(tensor.shape) != shape:
        raise CameraError(f"camera {name!r}: {what} must have shape {shape}, got {tuple(tensor.shape)}")
    if not bool(torch.isfinite(tensor.detach()).all()):
        raise CameraError(f"camera {name!r}: {what} has non-finite values: {tensor.detach().tolist()}")
    return tensor


NO_EXTRINSICS_HINT = (
    "give them with Camera.from_file(path, T_cam_world=T) or camera.with_extrinsics(T), or estimate them with "
    "`geoprop-fk calibrate handeye` / `geoprop-fk calibrate board-pose --intrinsics <this file>`"
)


def _check_principal_point(cx: float, cy: float, width: int, height: int, name: str) -> None:
    """Refuse a principal point outside the image (pixel centres at integers: [-0.5, W - 0.5])."""
    if -0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5:
        return
    raise CameraError(
        f"camera {name!r}: K's principal point (cx, cy) = ({cx:.2f}, {cy:.2f}) lies outside its {width}x{height} "
        f"image (expected cx in [-0.5, {width - 0.5}], cy in [-0.5, {height - 0.5}]); K was probably calibrated at "
        "another resolution: build the camera at that size and use resized(w, h) or for_policy_input(size)"
    )


def center_crop_offset(size: tuple[int, int], crop: tuple[int, int]) -> tuple[int, int]:
    """(x0, y0) of a centre crop ``crop`` (W, H) of an image ``size`` (W, H), as torchvision's CenterCrop."""
    return int(round((size[0] - crop[0]) / 2.0)), int(round((size[1] - crop[1]) / 2.0))


class Camera:
    """A calibrated pinhole camera (OpenCV model).

    Args:
        K: intrinsics (3, 3): [[fx, s, cx], [0, fy, cy], [0, 0, 1]]; the principal point (cx, cy)
            must lie inside the image ([-0.5, width - 0.5] x [-0.5, height - 0.5]).
        T_cam_world: extrinsics (4, 4), maps world points into the camera frame; None for an
            intrinsics-only camera (e.g. read from a ROS camera_info file), which cannot project
            until extrinsics are given (:meth:`with_extrinsics`).
        width, height: image size in pixels.
        dist: OpenCV distortion coefficients (4, 5, 8 or 12 values) or None.
        name: a label, e.g. the camera's name in the scene.
        mount: for a camera fixed to a robot link (eye-in-hand), where it sits
            (:class:`~geoprop_fk.camera.mount.CameraMount`, or its dict); its extrinsics at a joint
            state come from the link's FK (:meth:`at_link_pose`). None: a camera fixed in the world.

    Raises:
        CameraError: malformed K, T_cam_world, distortion or size, or a principal point outside
            the image (a K calibrated at another resolution).
    """

    def __init__(
        self,
        K: ArrayLike,
        T_cam_world: ArrayLike | None,
        width: int,
        height: int,
        dist: ArrayLike | None = None,
        name: str | None = None,
        mount: CameraMount | dict[str, Any] | None = None,
    ) -> None:
        self.name = name or "camera"
        self.mount = CameraMount.from_dict(mount, f"camera {self.name!r}") if isinstance(mount, dict) else mount
        if self.mount is not None and not isinstance(self.mount, CameraMount):
            raise CameraError(f"camera {self.name!r}: mount must be a CameraMount or its dict, got {mount!r}")
        if not (isinstance(width, (int, np.integer)) and isinstance(height, (int, np.integer))):
            raise CameraError(f"camera {self.name!r}: width and height must be integers, got {width!r}, {height!r}")
        if width <= 0 or height <= 0:
            raise CameraError(f"camera {self.name!r}: image size must be positive, got {width}x{height}")
        self.width, self.height = int(width), int(height)
        self.K = _as_tensor(K, (3, 3), "K", self.name)
        K_np = self.K.detach().numpy()
        if K_np[0, 0] <= 0 or K_np[1, 1] <= 0:
            raise CameraError(
                f"camera {self.name!r}: focal lengths must be positive, got fx={K_np[0, 0]}, fy={K_np[1, 1]}"
            )
        if np.abs(K_np[1, 0]) + np.abs(K_np[2, :2]).sum() > 0 or K_np[2, 2] != 1.0:
            raise CameraError(f"camera {self.name!r}: K must be upper triangular with K[2, 2] = 1, got {K_np.tolist()}")
        _check_principal_point(float(K_np[0, 2]), float(K_np[1, 2]), self.width, self.height, self.name)
        self._T_cam_world: torch.Tensor | None = None
        if T_cam_world is not None:
            self._T_cam_world = _as_tensor(T_cam_world, (4, 4), "T_cam_world", self.name)
            T_np = self._T_cam_world.detach().numpy()
            if np.abs(T_np[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > 1e-12:
                raise CameraError(
                    f"camera {self.name!r}: T_cam_world's last row must be [0, 0, 0, 1], got {T_np[3].tolist()}"
                )
            validate_rotation(T_np[:3, :3], f"camera {self.name!r}: the rotation of T_cam_world")
        self.dist: torch.Tensor | None = None
        if dist is not None:
            d = (
                torch.as_tensor(np.asarray(dist, dtype=np.float64))
                if not isinstance(dist, torch.Tensor)
                else dist.double()
            )
            d = d.reshape(-1)
            if d.numel() not in DIST_SIZES:
                raise CameraError(f"camera {self.name!r}: distortion needs 4, 5, 8 or 12 coefficients, got {d.numel()}")
            if not bool(torch.isfinite(d.detach()).all()):
                raise CameraError(f"camera {self.name!r}: distortion has non-finite values {d.tolist()}")
            self.dist = d if bool(d.detach().abs().sum() > 0) or d.requires_grad else None
        self._cache: dict[tuple[torch.dtype, torch.device], ProjectionConstants] = {}

    # ------------------------------------------------------------------ accessors
    @property
    def has_extrinsics(self) -> bool:
        """False for an intrinsics-only camera (no ``T_cam_world`` yet)."""
        return self._T_cam_world is not None

    @property
    def T_cam_world(self) -> torch.Tensor:
        """Extrinsics (4, 4) float64; raises CameraError for an intrinsics-only camera."""
        if self._T_cam_world is None and self.mount is not None:
            raise CameraError(
                f"camera {self.name!r} is mounted on {self.mount.link!r} and has no fixed T_cam_world: its extrinsics "
                "follow FK: camera.at_link_pose(T_world_link) gives them at a joint state (the adapter and the "
                "policies take a mounted camera as it is and place it from the joint states they are given)"
            )
        if self._T_cam_world is None:
            raise CameraError(f"camera {self.name!r} has intrinsics only (no T_cam_world); {NO_EXTRINSICS_HINT}")
        return self._T_cam_world

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.width, self.height

    @property
    def T_world_cam(self) -> torch.Tensor:
        """Camera pose in the world (4, 4)."""
        return torch.linalg.inv(self.T_cam_world)

    @property
    def position_world(self) -> torch.Tensor:
        """Camera centre in the world frame (3,)."""
        R, t = self.T_cam_world[:3, :3], self.T_cam_world[:3, 3]
        return -R.T @ t

    def projection_constants(self, dtype: torch.dtype, device: torch.device) -> ProjectionConstants:
        """Projection constants in (dtype, device); cached unless the camera is being differentiated."""
        T_cam_world = self.T_cam_world  # raises for an intrinsics-only camera
        differentiable = (
            self.K.requires_grad or T_cam_world.requires_grad or (self.dist is not None and self.dist.requires_grad)
        )
        key = (dtype, device)
        if differentiable or key not in self._cache:
            consts = constants_from(
                self.K.to(dtype=dtype, device=device),
                T_cam_world.to(dtype=dtype, device=device),
                self.width,
                self.height,
                self.dist.to(dtype=dtype, device=device) if self.dist is not None else None,
                constant=not differentiable,
            )
            if differentiable:
                return consts
            self._cache[key] = consts
        return self._cache[key]

    # ------------------------------------------------------------------ projection
    @overload
    def project(self, points_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]: ...
    @overload
    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def project(self, points_world):  # noqa: ANN001, ANN201 - overloads above
        """World points (..., 3) -> (uv_px (..., 2), depth (...), visible (...)).

        torch in, torch out (differentiable w.r.t. the points and, when they require grad, K,
        T_cam_world and dist); numpy in, numpy out (float64).
        """
        as_numpy = not isinstance(points_world, torch.Tensor)
        if as_numpy:
            points = torch.as_tensor(np.asarray(points_world, dtype=np.float64))
        else:
            points = points_world
        if points.dim() == 0 or points.shape[-1] != 3:
            raise CameraError(f"camera {self.name!r}: points must have shape (..., 3), got {tuple(points.shape)}")
        if not points.is_floating_point():
            points = points.to(torch.float64)
        uv, depth, visible = project_with(points, self.projection_constants(points.dtype, points.device))
        if as_numpy:
            return uv.numpy(), depth.numpy(), visible.numpy()
        return uv, depth, visible

    # ------------------------------------------------------------------ image transforms
    def _with(self, K: np.ndarray | torch.Tensor, width: int, height: int, T: ArrayLike | None = None) -> Camera:
        return Camera(K, self._T_cam_world if T is None else T, width, height, self.dist, self.name, self.mount)

    def resized(self, width: int, height: int) -> Camera:
        """The camera of the image resized (stretched) to ``width x height``.

        With pixel centres at integers: u' = (u + 0.5) * sx - 0.5, sx = width / self.width.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.clone()
        K[0, :] = K[0, :] * sx
        K[1, :] = K[1, :] * sy
        K[0, 2] = (self.K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * sy - 0.5
        return self._with(K, width, height)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> Camera:
        """The camera of the crop ``[y0:y0+height, x0:x0+width]`` of its image.

        Raises:
            CameraError: the crop does not contain the principal point.
        """
        if width <= 0 or height <= 0:
            raise CameraError(f"camera {self.name!r}: crop size must be positive, got {width}x{height}")
        K = self.K.clone()
        K[0, 2] = self.K[0, 2] - x0
        K[1, 2] = self.K[1, 2] - y0
        return self._with(K, width, height)

    def center_cropped(self, width: int, height: int) -> Camera:
        """The camera after ``torchvision.transforms.CenterCrop((height, width))``."""
        x0, y0 = center_crop_offset(self.size, (width, height))
        return self.cropped(x0, y0, width, height)

    def resized_shorter_side(self, size: int) -> Camera:
        """The camera after ``torchvision.transforms.Resize(size)`` (shorter side -> size)."""
        if self.width <= self.height:
            width, height = size, int(size * self.height / self.width)
        else:
            width, height = int(size * self.width / self.height), size
        return self.resized(width, height)

    def for_policy_input(self, size: int) -> Camera:
        """Resize the shorter side to ``size`` then centre-crop ``size x size`` (the usual policy
        preprocessing, e.g. 640x480 -> 224x224)."""
        return self.resized_shorter_side(size).center_cropped(size, size)

    # ------------------------------------------------------------------ extrinsics
    def with_extrinsics(self, T_cam_world: ArrayLike) -> Camera:
        """Same intrinsics, new ``T_cam_world`` (4, 4)."""
        if T_cam_world is None:
            raise CameraError(f"camera {self.name!r}: with_extrinsics needs a 4x4 T_cam_world, got None")
        return self._with(self.K, self.width, self.height, T_cam_world)

    def intrinsics_only(self) -> Camera:
        """Same intrinsics, distortion and mount, no extrinsics."""
        return Camera(self.K, None, self.width, self.height, self.dist, self.name, self.mount)

    def renamed(self, name: str) -> Camera:
        """The same camera (intrinsics, extrinsics, distortion, mount) under another name."""
        return Camera(self.K, self._T_cam_world, self.width, self.height, self.dist, name, self.mount)

    def mounted(self, link: str, T_link_cam: ArrayLike) -> Camera:
        """The same camera fixed to robot link ``link`` at ``T_link_cam`` (4, 4), its pose (OpenCV
        axes) in the link's frame; the extrinsics stay until :meth:`at_link_pose` replaces them."""
        mount = CameraMount(link, T_link_cam)  # validates and converts it (tensor or array) to float64
        return Camera(self.K, self._T_cam_world, self.width, self.height, self.dist, self.name, mount)

    def at_link_pose(self, T_world_link: ArrayLike) -> Camera:
        """A mounted camera with the extrinsics of its link at pose ``T_world_link`` (4, 4) (from
        FK: ``robot.link_model([camera.mount.link])(q).matrix[..., 0, :, :]``). A tensor that
        requires grad keeps the camera differentiable w.r.t. it (and so w.r.t. the joint values).

        Raises:
            CameraError: the camera has no mount, or the pose is not (4, 4).
        """
        if self.mount is None:
            raise CameraError(f"camera {self.name!r} is fixed in the world (no mount): it has no link pose to follow")
        T = (
            torch.as_tensor(np.asarray(T_world_link, dtype=np.float64))
            if not isinstance(T_world_link, torch.Tensor)
            else T_world_link
        )
        if T.shape != (4, 4):
            raise CameraError(f"camera {self.name!r}: at_link_pose needs one link pose (4, 4), got {tuple(T.shape)}")
        return self.with_extrinsics(self.mount.T_cam_world(T.double()))

    def perturbed(
        self,
        translation_m: Sequence[float] = (0.0, 0.0, 0.0),
        rotation_deg: Sequence[float] = (0.0, 0.0, 0.0),
        frame: str = "camera",
    ) -> Camera:
        """A drifted copy of this camera; see :class:`geoprop_fk.camera.drift.ExtrinsicDrift`."""
        return ExtrinsicDrift.from_components(translation_m, rotation_deg, frame).apply(self)

    # ------------------------------------------------------------------ construction and files
    @classmethod
    def from_mujoco(cls, model: Any, data: Any, camera_name: str, width: int, height: int) -> Camera:
        """The OpenCV model of a MuJoCo camera (after ``mj_forward``/``mj_kinematics``).

        ``fy = 0.5 H / tan(fovy / 2)``, ``fx = fy``, principal point at the image centre
        ((W - 1) / 2, (H - 1) / 2 in pixel-centre coordinates). MuJoCo cameras look along -z with
        y up, so ``R_cam_world = (cam_xmat @ diag(1, -1, -1))^T`` and ``t = -R cam_xpos``.
        """
        try:
            cam = model.camera(camera_name)
        except KeyError as err:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise CameraError(f"MuJoCo model has no camera {camera_name!r}; cameras: {names}") from err
        if hasattr(model, "cam_sensorsize") and np.any(np.asarray(model.cam_sensorsize[cam.id]) > 0):
            raise CameraError(
                f"MuJoCo camera {camera_name!r} is defined by sensorsize/focal; only fovy cameras are supported (set fovy)"
            )
        xmat = np.asarray(data.cam_xmat[cam.id], dtype=np.float64).reshape(3, 3)
        R = (xmat @ np.diag([1.0, -1.0, -1.0])).T
        t = -R @ np.asarray(data.cam_xpos[cam.id], dtype=np.float64)
        return cls.from_fovy(float(model.cam_fovy[cam.id]), width, height, make_T(R, t), name=camera_name)

    @classmethod
    def from_fovy(
        cls, fovy_deg: float, width: int, height: int, T_cam_world: ArrayLike | None = None, name: str | None = None
    ) -> Camera:
        """A pinhole camera of vertical field of view ``fovy_deg`` as MuJoCo renders one:
        ``fy = 0.5 H / tan(fovy / 2)``, ``fx = fy``, principal point ((W - 1) / 2, (H - 1) / 2)."""
        if not 0.0 < float(fovy_deg) < 180.0:
            raise CameraError(f"camera {name or 'camera'!r}: fovy_deg must be in (0, 180), got {fovy_deg}")
        fy = 0.5 * height / math.tan(0.5 * math.radians(float(fovy_deg)))
        K = np.array([[fy, 0.0, (width - 1) / 2.0], [0.0, fy, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        return cls(K, T_cam_world, width, height, name=name)

    @classmethod
    def from_file(cls, path: str | Path, T_cam_world: ArrayLike | None = None) -> Camera:
        """Read a camera file (OpenCV FileStorage YAML, ROS camera_info YAML or JSON).

        Files with intrinsics only (ROS camera_info without its ``.extrinsics.yaml``, OpenCV
        ``camera_matrix`` + ``distortion_coefficients``) give an intrinsics-only camera unless
        ``T_cam_world`` (4, 4) is given; a given ``T_cam_world`` replaces the file's.
        """
        camera = cls._from_fields(read_camera_fields(path), Path(path).expanduser())
        return camera if T_cam_world is None else camera.with_extrinsics(T_cam_world)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str | Path = "camera dict") -> Camera:
        """The camera that :meth:`to_dict` wrote (``T_cam_world`` may be None: intrinsics only);
        ``source`` names the dict in error messages (a file path, a dataset attribute).

        Raises:
            CameraError: a missing key or a malformed value, named.
        """
        return cls._from_fields(camera_fields_from_dict(data, source), source)

    @classmethod
    def _from_fields(cls, fields: CameraFields, source: str | Path) -> Camera:
        try:
            return cls(**fields)
        except CameraError as err:
            raise CameraError(f"{source}: {err}") from err

    def save(self, path: str | Path, fmt: str | None = None) -> Path:
        """Write the camera (format from ``fmt`` or the suffix: .json, .yaml/.yml = OpenCV; use
        ``fmt="ros"`` for ROS camera_info). Atomic: an existing file is never half-overwritten."""
        return write_camera(self, path, fmt)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "K": self.K.detach().tolist(),
            "dist": self.dist.detach().tolist() if self.dist is not None else [],
            "T_cam_world": self._T_cam_world.detach().tolist() if self._T_cam_world is not None else None,
        } | ({"mount": self.mount.to_dict()} if self.mount is not None else {})

    def allclose(self, other: Camera, atol: float = 1e-12) -> bool:
        """Same size and parameters within ``atol`` (missing distortion terms count as zeros)."""
        if self.has_extrinsics != other.has_extrinsics or self.size != other.size:
            return False

        def close(a: torch.Tensor, b: torch.Tensor) -> bool:
            return torch.allclose(a.detach().double(), b.detach().double(), atol=atol, rtol=0)

        def dist12(c: Camera) -> torch.Tensor:  # every distortion model padded to OpenCV's 12 terms
            d = c.dist.detach().double() if c.dist is not None else torch.zeros(0, dtype=torch.float64)
            return torch.nn.functional.pad(d, (0, 12 - d.numel()))

        same_T = not self.has_extrinsics or close(self.T_cam_world, other.T_cam_world)
        same_mount = self.mount.allclose(other.mount, atol) if self.mount is not None else other.mount is None
        return close(self.K, other.K) and same_T and close(dist12(self), dist12(other)) and same_mount

    def __repr__(self) -> str:
        return (
            f"Camera(name={self.name!r}, {self.width}x{self.height}, fx={self.fx:.2f}, fy={self.fy:.2f}, "
            f"cx={self.cx:.2f}, cy={self.cy:.2f}, dist={'none' if self.dist is None else self.dist.numel()}"
            f"{'' if self.has_extrinsics else ', intrinsics only'}"
            f"{'' if self.mount is None else f', mounted on {self.mount.link!r}'})"
        )


def read_camera(path: str | Path) -> Camera:
    """Read a camera file (OpenCV FileStorage YAML, ROS camera_info YAML or JSON): :meth:`Camera.from_file`."""
    return Camera.from_file(path)
