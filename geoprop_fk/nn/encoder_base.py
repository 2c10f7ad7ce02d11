"""What every encoder (GeoProp and the baselines) shares: inputs, state, camera, backbone.

Inputs of ``forward`` (one interface for all encoders):

- ``images``: float (B, C, H, W) or (B, To, C, H, W), normalised as the backbone expects; H x W
  must be the camera's image size (use ``camera.for_policy_input(224)`` and the like).
- ``q``: joint-state history (B, Th, J), oldest -> newest, Th >= To (the last To frames line up
  with the images; earlier ones feed the look-ahead); or (B, J) when To = 1 and there is no
  history. FK and projection run inside, differentiably.
- or ``ee_positions`` (B, Th, A, 3) and ``proprio`` (B, Th, A, 8) = [x, y, z, qw, qx, qy, qz, g]
  for robots whose state is already Cartesian (MetaWorld's hand position, orientation from FK and
  gripper opening). Encoders that read orientation or gripper (Vanilla, raw state, GeoProp with
  FiLM) refuse Cartesian input without ``proprio`` instead of inventing an identity quaternion.
- ``gripper``: optional normalised opening (B, Th, A) overriding the one read from ``q``.
- ``valid``: optional (B, Th) bool, False for frames padded at the start of an episode.
- ``camera``: a Camera for this call only (e.g. a drifted calibration at evaluation time); the
  encoder's own camera is unchanged afterwards.
- ``intrinsics``: optional per-sample K (B, 3, 3) of the images, e.g. after per-sample random
  crops (the crop offset moves the principal point). Pixels are mapped from the camera's K with
  ``uv' = K_b K^-1 [u, v, 1]`` (exact for any distortion, which acts before K) and visibility is
  recomputed for the image size.
- ``extrinsics``: optional per-sample ``T_cam_world`` (B, 4, 4) of the images, replacing the
  camera's extrinsics sample by sample (its intrinsics and distortion stay), e.g. random drifts
  while training or data from several camera placements. Applied as the rigid motion of the
  projected positions ``T_world_cam @ T_cam_world_b`` (projecting ``r`` with camera_b equals
  projecting that motion of ``r`` with the call's camera); state MLPs still read the true state.

The proprio vector that state MLPs (Vanilla, FiLM) read is normalised to about [-1, 1] with
:meth:`StateVisionEncoder.set_state_normalisation` (dataset min/max; identity until set).
Positions used for projection are never normalised.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..camera import Camera, FeatureGrid
from ..camera.projection import MIN_DEPTH
from ..exceptions import CameraError, GeoPropError, JointInputError
from ..kinematics import RobotModel, as_robot_model
from .backbones import Backbone, build_backbone
from .film import PROPRIO_DIM

#: Images whose largest value exceeds this are taken for 0..255 pixel values (normalised images
#: of any usual normalisation stay within about [-3, 3]).
_MAX_NORMALISED_PIXEL = 20.0
#: Half-ranges below this are treated as constant dimensions (e.g. a fixed orientation).
_MIN_HALF_RANGE = 1e-2


@dataclass
class EncoderOutput:
    """Tokens for the policy and what the encoder saw.

    Attributes:
        tokens: (B, N, D), frame-major (all tokens of frame 0, then frame 1, ...).
        flat: (B, F) one conditioning vector (usually ``tokens.flatten(1)``).
        uv_px: projected EE pixels (B, To, A, 2) (None for encoders that do not project).
        visible: (B, To, A) bool, EE in front of the camera and inside the image.
        uv_pred_px / visible_pred: the same for the look-ahead position (GeoProp with motion).
    """

    tokens: torch.Tensor
    flat: torch.Tensor
    uv_px: torch.Tensor | None = None
    visible: torch.Tensor | None = None
    uv_pred_px: torch.Tensor | None = None
    visible_pred: torch.Tensor | None = None


@dataclass
class EncoderInputs:
    """What one call of ``forward`` hands to :meth:`StateVisionEncoder.encode`.

    Attributes:
        positions: EE positions (B, Th, A, 3) in the world frame (None without state).
        proprio: normalised proprio (B, Th, A, 8), or None when the encoder does not read it.
        valid: (B, Th) bool or None.
        camera: the camera of this call.
        intrinsics: per-sample K (B, 3, 3) or None.
        extrinsic_motions: per-sample world-frame motions (B, 4, 4) ``T_world_cam @ T_cam_world_b``
            applied to the positions before projecting, or None (see ``extrinsics`` above).
    """

    positions: torch.Tensor | None
    proprio: torch.Tensor | None
    valid: torch.Tensor | None
    camera: Camera | None
    intrinsics: torch.Tensor | None
    extrinsic_motions: torch.Tensor | None = None


@dataclass(frozen=True)
class EncoderSettings:
    """The settings every encoder shares (one object, so that no encoder restates them).

    Attributes:
        backbone: ``resnet18`` / ``resnet34`` or a timm ViT name.
        backbone_width: ResNet stem width (64 = the standard ResNet; 16 gives 16-32-64-128).
        backbone_norm: ResNet normalisation, ``"batch"`` or ``"group"`` (Diffusion Policy's
            ``obs_encoder_group_norm``: BatchNorm and EMA weights do not mix).
        d_model: token width D.
        image_size: (W, H) of the images; None: the camera's size (else 224 x 224).
        num_arms: arms for Cartesian state without a robot model.
        backbone_weights: optional local state-dict file for the backbone.
        ee_links: EE links when ``urdf`` is a URDF path or XML.
        spatial_softmax_keypoints: pool a backbone level into this many spatial-softmax
            keypoints for the global token (Diffusion Policy's pooling); None: its mean.
        global_pool_level: the backbone level the global token pools (an index into its levels;
            -1, the default: the last, as Diffusion Policy; 0: a ResNet's stride-4 level).
        sampling_stride: stride in pixels of the level whose grid the levels are fused onto and
            the EE is sampled from (None: 16, the paper's 14 x 14 cells at 224 px; a ResNet also
            takes 4 or 8, which keep that cell density on small crops).
    """

    backbone: str = "resnet18"
    backbone_width: int = 64
    backbone_norm: str = "batch"
    d_model: int = 128
    image_size: tuple[int, int] | None = None
    num_arms: int | None = None
    backbone_weights: str | Path | None = None
    ee_links: tuple[str, ...] | None = None
    spatial_softmax_keypoints: int | None = None
    global_pool_level: int = -1
    sampling_stride: int | None = None


def _full_precision(x: torch.Tensor) -> torch.autocast:
    """A context that switches autocast off for ``x``'s device (geometry stays in x's dtype)."""
    return torch.autocast(x.device.type, enabled=False)


def _as_camera(camera: Camera | str | Path) -> Camera:
    return camera if isinstance(camera, Camera) else Camera.from_file(camera)


class StateVisionEncoder(nn.Module):
    """Base class of every encoder; subclasses implement :meth:`encode`.

    Args:
        urdf: RobotModel, spec name (``"panda"``), URDF path or XML (then set
            ``settings.ee_links``), or None for Cartesian state (then set ``settings.num_arms``
            and pass ``ee_positions`` to forward).
        camera: Camera or camera-file path; required by encoders that project.
        settings: the backbone, token width and grid (:class:`EncoderSettings`; None: its defaults).
    """

    uses_state: bool = True
    uses_camera: bool = True
    #: whether the encoder reads the proprio vector (orientation, gripper), not only positions
    reads_proprio: bool = True

    def __init__(
        self,
        urdf: RobotModel | str | Path | None = None,
        camera: Camera | str | Path | None = None,
        *,
        settings: EncoderSettings | None = None,
    ) -> None:
        settings = settings if settings is not None else EncoderSettings()
        if not isinstance(settings, EncoderSettings):
            raise GeoPropError(f"settings must be an EncoderSettings, got {type(settings).__name__}")
        ee_links, num_arms, image_size = settings.ee_links, settings.num_arms, settings.image_size
        super().__init__()
        self.robot: RobotModel | None = None
        if urdf is not None:
            self.robot = as_robot_model(urdf, **({"ee_links": list(ee_links)} if ee_links else {}))
        if num_arms is not None and self.robot is not None and num_arms != self.robot.num_arms:
            raise GeoPropError(f"num_arms={num_arms} but robot {self.robot.name} has {self.robot.num_arms} arms")
        self.num_arms = self.robot.num_arms if self.robot is not None else int(num_arms or 1)
        cam = _as_camera(camera) if camera is not None else None
        if cam is None and self.uses_camera:
            raise GeoPropError(f"{type(self).__name__} projects the end effector and needs a camera (Camera or file)")
        if image_size is None:
            image_size = cam.size if cam is not None else (224, 224)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.camera: Camera | None = self._checked_camera(cam) if cam is not None else None
        self.settings = settings
        self.d_model = d_model = settings.d_model
        self.backbone: Backbone = build_backbone(
            settings.backbone,
            self.image_size,
            settings.backbone_weights,
            width=settings.backbone_width,
            norm=settings.backbone_norm,
            spatial_softmax_keypoints=settings.spatial_softmax_keypoints,
            global_pool_level=settings.global_pool_level,
            sampling_stride=settings.sampling_stride,
        )
        if self.extra_input_channels():
            self.backbone.expand_input_channels(self.extra_input_channels())
        self.grids = self.backbone.grids(*self.image_size)
        self.target_grid: FeatureGrid = self.grids[self.backbone.sampling_level]
        self.global_proj = nn.Linear(self.backbone.pooled_dim, d_model)
        # min-max normalisation of the proprio vector per arm: (p - centre) / half_range
        self.register_buffer("proprio_centre", torch.zeros(self.num_arms, PROPRIO_DIM))
        self.register_buffer("proprio_half_range", torch.ones(self.num_arms, PROPRIO_DIM))
        self._warned = set()

    def extra_input_channels(self) -> int:
        """Image channels beyond RGB that the encoder adds itself (heatmaps)."""
        return 0

    # ------------------------------------------------------------------ camera
    def _checked_camera(self, camera: Camera | str | Path) -> Camera:
        cam = _as_camera(camera)
        if cam.size != self.image_size:
            raise GeoPropError(
                f"camera {cam.name!r} is {cam.width}x{cam.height} but the encoder takes {self.image_size[0]}x"
                f"{self.image_size[1]} images; use camera.resized(...) or camera.for_policy_input(...)"
            )
        return cam

    def set_camera(self, camera: Camera | str | Path) -> None:
        """Replace the encoder's camera for good (a new calibration). For one call, pass
        ``camera=`` to ``forward`` instead."""
        self.camera = self._checked_camera(camera)

    # ------------------------------------------------------------------ state normalisation
    def set_state_normalisation(self, low: torch.Tensor, high: torch.Tensor) -> None:
        """Min-max normalise the proprio vector to [-1, 1] with dataset statistics.

        Args:
            low, high: per-dimension minimum and maximum, (8,) or (A, 8) (or flat (A * 8,)).
                Dimensions whose range is (nearly) zero are centred; their half-range is clamped to
                at least 0.01 so that noise on them is not blown up.
        """
        A = self.num_arms
        low_t = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
        high_t = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
        if low_t.numel() == PROPRIO_DIM:
            low_t, high_t = low_t.repeat(A), high_t.repeat(A)
        if low_t.numel() != A * PROPRIO_DIM or high_t.numel() != A * PROPRIO_DIM:
            raise GeoPropError(
                f"state statistics must have {PROPRIO_DIM} or {A}x{PROPRIO_DIM} values, got {low_t.numel()} and {high_t.numel()}"
            )
        if (high_t < low_t).any() or not (torch.isfinite(low_t).all() and torch.isfinite(high_t).all()):
            raise GeoPropError(
                f"state statistics need finite low <= high, got low={low_t.tolist()} high={high_t.tolist()}"
            )
        with torch.no_grad():
            self.proprio_centre.copy_(((low_t + high_t) / 2).view(A, PROPRIO_DIM))
            self.proprio_half_range.copy_(((high_t - low_t) / 2).clamp_min(_MIN_HALF_RANGE).view(A, PROPRIO_DIM))

    def normalise_proprio(self, proprio: torch.Tensor) -> torch.Tensor:
        """(..., A, 8) raw -> normalised (about [-1, 1] over the dataset)."""
        return (proprio - self.proprio_centre.to(proprio)) / self.proprio_half_range.to(proprio)

    # ------------------------------------------------------------------ sizes
    def tokens_per_frame(self) -> int:
        raise NotImplementedError

    def output_shape(self, obs_horizon: int = 1) -> tuple[int, int]:
        """(N, D) of ``tokens`` for ``obs_horizon`` frames."""
        return obs_horizon * self.tokens_per_frame(), self.d_model

    def flat_dim(self, obs_horizon: int = 1) -> int:
        n, d = self.output_shape(obs_horizon)
        return n * d

    def state_frames_needed(self, obs_horizon: int) -> int:
        """State frames per sample the encoder uses for ``obs_horizon`` observation frames."""
        return obs_horizon

    @classmethod
    def state_frames_for(cls, obs_horizon: int, **options: Any) -> int:
        """:meth:`state_frames_needed` of an encoder built with ``options``, without building it."""
        return obs_horizon

    def num_parameters(self, trainable_only: bool = False) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)

    # ------------------------------------------------------------------ inputs
    def _warn_once(self, key: str, message: str, depth: int) -> None:
        """Warn once per encoder; ``depth``: calls between the user's ``encoder(...)`` and here."""
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(message, stacklevel=depth + 4)  # + this frame and Module.__call__'s two

    def _images(self, images: torch.Tensor) -> tuple[torch.Tensor, int, int]:
        """(B, [To,] C, H, W) -> (B*To, C, H, W), B, To; checks dtype, size and value range."""
        if not isinstance(images, torch.Tensor) or images.dim() not in (4, 5):
            shape = tuple(images.shape) if isinstance(images, torch.Tensor) else type(images).__name__
            raise GeoPropError(f"images must be a float tensor (B, C, H, W) or (B, To, C, H, W), got {shape}")
        if not images.is_floating_point():
            raise GeoPropError(
                f"images must be float (normalised), got {images.dtype}; convert uint8 with .float() / 255"
            )
        if images.dim() == 4:
            images = images[:, None]
        B, To, C, H, W = images.shape
        if (W, H) != self.image_size:
            raise GeoPropError(
                f"images are {W}x{H} but the encoder (and its camera) expect {self.image_size[0]}x{self.image_size[1]}"
            )
        if C != 3:
            raise GeoPropError(f"images must have 3 channels (RGB), got {C}")
        finite = torch.isfinite(images)
        if not bool(finite.all()):
            bad = int((~finite).sum())
            raise GeoPropError(f"images contain {bad} nan/inf values (of {images.numel()})")
        peak = float(images.detach().abs().amax())
        if peak > _MAX_NORMALISED_PIXEL:
            raise GeoPropError(
                f"images reach {peak:.1f}: they look like 0..255 pixel values; divide by 255 (and normalise) first"
            )
        weight_dtype = next(self.backbone.parameters()).dtype
        if images.dtype != weight_dtype and not torch.is_autocast_enabled(images.device.type):
            self._warn_once(
                f"dtype {images.dtype}",
                f"images are {images.dtype} but the encoder's weights are {weight_dtype}; converting the images "
                f"(pass {weight_dtype} images, or move the encoder with .to(dtype))",
                depth=2,
            )
            images = images.to(weight_dtype)
        return images.reshape(B * To, C, H, W), B, To

    def _state(
        self,
        B: int,
        To: int,
        q: torch.Tensor | None,
        ee_positions: torch.Tensor | None,
        proprio: torch.Tensor | None,
        gripper: torch.Tensor | None,
        valid: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """-> positions (B, Th, A, 3), normalised proprio (B, Th, A, 8) or None."""
        A = self.num_arms
        if (q is None) == (ee_positions is None):
            raise JointInputError("pass exactly one of q (joint states) or ee_positions (Cartesian EE positions)")
        if q is not None:
            if self.robot is None:
                raise JointInputError("this encoder was built without a robot model; pass ee_positions instead of q")
            if q.dim() == 2:
                q = q[:, None]
            if q.dim() != 3 or q.shape[0] != B:
                raise JointInputError(f"q must be (B={B}, Th, J={self.robot.num_joints}), got {tuple(q.shape)}")
            with _full_precision(q):  # FK in float32/64 even under bf16 autocast (mm-level errors otherwise)
                p = self.robot.proprio(q, gripper)  # (B, Th, A, 8)
            positions = p[..., :3]
        else:
            if ee_positions.dim() == 3:
                ee_positions = ee_positions[:, :, None] if A == 1 else ee_positions[:, None]
            if ee_positions.dim() != 4 or ee_positions.shape[0] != B or ee_positions.shape[2:] != (A, 3):
                raise JointInputError(f"ee_positions must be (B={B}, Th, A={A}, 3), got {tuple(ee_positions.shape)}")
            positions = ee_positions
            if proprio is None:
                if self.reads_proprio:
                    raise JointInputError(
                        f"{type(self).__name__} reads the EE orientation and gripper opening: pass proprio (B, Th, A, 8) = "
                        "[x, y, z, qw, qx, qy, qz, g] with ee_positions (e.g. orientation from FK, MetaWorld's gripper)"
                    )
                p = None
            else:
                if proprio.shape != (*positions.shape[:-1], PROPRIO_DIM):
                    raise JointInputError(
                        f"proprio must be {(*positions.shape[:-1], PROPRIO_DIM)}, got {tuple(proprio.shape)}"
                    )
                p = proprio
        Th = positions.shape[1]
        if Th < To:
            raise JointInputError(f"the state history has {Th} frames but the images have {To}; need at least {To}")
        if not torch.isfinite(positions).all():
            raise JointInputError("end-effector positions contain nan/inf")
        if valid is not None and valid.shape != (B, Th):
            raise JointInputError(f"valid must be (B={B}, Th={Th}) bool, got {tuple(valid.shape)}")
        if p is not None:
            p = self.normalise_proprio(p)
        return positions, p

    def _intrinsics(self, intrinsics: torch.Tensor | None, B: int, camera: Camera | None) -> torch.Tensor | None:
        if intrinsics is None or not self.uses_camera:  # encoders without a camera ignore it, as the camera
            return None
        if camera is None:
            raise GeoPropError(f"{type(self).__name__} has no camera to apply the intrinsics to")
        K = torch.as_tensor(intrinsics)
        if K.shape == (3, 3):
            K = K.expand(B, 3, 3)
        if K.shape != (B, 3, 3) or not bool(torch.isfinite(K).all()):
            raise CameraError(f"intrinsics must be finite per-sample K of shape (B={B}, 3, 3), got {tuple(K.shape)}")
        return K

    def _extrinsic_motions(self, extrinsics: torch.Tensor | None, B: int, camera: Camera | None) -> torch.Tensor | None:
        """Per-sample T_cam_world (B, 4, 4) -> the world motions T_world_cam @ T_cam_world_b (float64,
        on the CPU like the camera; :meth:`project` moves them to the positions). The extrinsics are
        data here: no gradient flows into them (a Camera's own T_cam_world stays differentiable)."""
        if extrinsics is None or not self.uses_camera:  # encoders without a camera ignore it, as the camera
            return None
        if camera is None:
            raise GeoPropError(f"{type(self).__name__} has no camera to apply the extrinsics to")
        T = torch.as_tensor(extrinsics).detach().to(device="cpu", dtype=torch.float64)
        if T.shape != (B, 4, 4) or not bool(torch.isfinite(T).all()):
            raise CameraError(
                f"extrinsics must be finite per-sample T_cam_world of shape (B={B}, 4, 4), got {tuple(T.shape)}"
            )
        R = T[:, :3, :3]
        eye = torch.eye(3, dtype=T.dtype).expand_as(R)
        bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype)
        rigid = (R @ R.transpose(1, 2) - eye).abs().amax(dim=(1, 2)) < 1e-6
        rigid &= torch.linalg.det(R) > 0
        rigid &= (T[:, 3] - bottom).abs().amax(dim=1) < 1e-9
        if not bool(rigid.all()):
            bad = torch.nonzero(~rigid).flatten().tolist()
            raise CameraError(
                f"extrinsics of samples {bad} are not rigid transforms (R orthonormal with det +1, last row 0 0 0 1)"
            )
        T_world_cam = torch.linalg.inv(camera.T_cam_world.detach().to(torch.float64))
        return T_world_cam @ T

    def project(self, inputs: EncoderInputs, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World positions (B, ..., 3) -> (uv_px (B, ..., 2), visible (B, ...)) with this call's
        camera (and per-sample intrinsics and extrinsics)."""
        if inputs.camera is None:
            raise GeoPropError(f"{type(self).__name__} has no camera")
        with _full_precision(positions):  # motion and projection in full precision under autocast (sub-pixel)
            if inputs.extrinsic_motions is not None:  # camera_b's view of r = the call's camera's view of M_b r
                M = inputs.extrinsic_motions.to(positions)
                M = M.view(M.shape[0], *([1] * (positions.dim() - 2)), 4, 4)
                positions = (M[..., :3, :3] @ positions[..., None])[..., 0] + M[..., :3, 3]
            uv, depth, visible = inputs.camera.project(positions)
            if inputs.intrinsics is not None:
                K = inputs.camera.K.to(uv)
                M = inputs.intrinsics.to(uv) @ torch.linalg.inv(K)  # (B, 3, 3): camera pixels -> sample pixels
                M = M.view(M.shape[0], *([1] * (uv.dim() - 2)), 3, 3)
                uv = (M[..., :2, :2] @ uv[..., None])[..., 0] + M[..., :2, 2]
                W, H = self.image_size
                inside = (uv >= -0.5).all(-1) & (uv[..., 0] <= W - 0.5) & (uv[..., 1] <= H - 0.5)
                visible = (depth > MIN_DEPTH) & inside
        return uv, visible

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        images: torch.Tensor,
        q: torch.Tensor | None = None,
        *,
        ee_positions: torch.Tensor | None = None,
        proprio: torch.Tensor | None = None,
        gripper: torch.Tensor | None = None,
        valid: torch.Tensor | None = None,
        camera: Camera | str | Path | None = None,
        intrinsics: torch.Tensor | None = None,
        extrinsics: torch.Tensor | None = None,
    ) -> EncoderOutput:
        """Encode a batch (see the module docstring for the inputs).

        ``camera``, when given, is used for this call only (e.g. a drifted calibration at
        evaluation time); ``set_camera`` replaces the encoder's camera for good.
        """
        cam = self._checked_camera(camera) if camera is not None else self.camera
        frames, B, To = self._images(images)
        positions = proprio_n = None
        if self.uses_state:
            positions, proprio_n = self._state(B, To, q, ee_positions, proprio, gripper, valid)
        inputs = EncoderInputs(
            positions,
            proprio_n,
            valid,
            cam if self.uses_camera else None,
            self._intrinsics(intrinsics, B, cam),
            self._extrinsic_motions(extrinsics, B, cam),
        )
        out = self.encode(frames, B, To, inputs)
        if out.visible is not None and out.visible.numel() and not bool(out.visible.any()):
            self._warn_once(
                "out_of_view",
                f"{type(self).__name__}: every end effector of this batch is out of view of camera "
                f"{cam.name if cam else None!r} (behind it or outside the image): check the calibration and the frames",
                depth=1,
            )
        return out

    def encode(self, frames: torch.Tensor, B: int, To: int, inputs: EncoderInputs) -> EncoderOutput:
        raise NotImplementedError

    def global_token(self, pooled: torch.Tensor) -> torch.Tensor:
        """(B*To, pooled_dim) -> (B*To, 1, D)."""
        return self.global_proj(pooled)[:, None]
