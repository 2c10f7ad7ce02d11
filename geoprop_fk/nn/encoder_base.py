"""What every encoder (GeoProp and the baselines) shares: inputs, state, camera, backbone.

Inputs of ``forward`` (one interface for all encoders):

- ``images``: float (B, C, H, W) or (B, To, C, H, W), normalised as the backbone expects; H x W
  must be the camera's image size (use ``camera.for_policy_input(224)`` and the like).
- ``q``: joint-state history (B, Th, J), oldest -> newest, Th >= To (the last To frames line up
  with the images; earlier ones feed the look-ahead); or (B, J) when To = 1 and there is no
  history. FK and projection run inside, differentiably.
- or ``ee_positions`` (B, Th, A, 3) (and optionally ``proprio`` (B, Th, A, 8)) for robots whose
  state is already Cartesian (MetaWorld's hand position).
- ``gripper``: optional normalised opening (B, Th, A) overriding the one read from ``q``.
- ``valid``: optional (B, Th) bool, False for frames padded at the start of an episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from ..camera import Camera, FeatureGrid
from ..exceptions import GeoPropError, JointInputError
from ..kinematics import RobotModel, as_robot_model
from .backbones import Backbone, build_backbone
from .film import PROPRIO_DIM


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
class RobotState:
    """Per-frame EE state: positions (B, Th, A, 3), proprio (B, Th, A, 8), valid (B, Th) or None."""

    positions: torch.Tensor
    proprio: torch.Tensor
    valid: torch.Tensor | None


class StateVisionEncoder(nn.Module):
    """Base class of every encoder; subclasses implement :meth:`encode`.

    Args:
        robot: RobotModel, spec name, URDF path/XML (then pass ``ee_links``), or None for
            Cartesian state (then give ``num_arms`` and pass ``ee_positions`` to forward).
        camera: Camera or camera-file path; required by encoders that project.
        backbone: ``resnet18`` or a timm ViT name.
        d_model: token width D.
        image_size: (W, H) of the images; defaults to the camera's size (else 224 x 224).
        backbone_weights: optional local state-dict file for the backbone.
    """

    uses_state: bool = True
    uses_camera: bool = True

    def __init__(
        self,
        robot: RobotModel | str | Path | None = None,
        camera: Camera | str | Path | None = None,
        backbone: str = "resnet18",
        d_model: int = 128,
        image_size: tuple[int, int] | None = None,
        num_arms: int | None = None,
        backbone_weights: str | Path | None = None,
        ee_links: list[str] | None = None,
    ) -> None:
        super().__init__()
        self.robot: RobotModel | None = None
        if robot is not None:
            self.robot = as_robot_model(robot, **({"ee_links": ee_links} if ee_links else {}))
        if self.robot is None and num_arms is None and self.uses_state:
            num_arms = 1
        self.num_arms = self.robot.num_arms if self.robot is not None else int(num_arms or 1)
        if num_arms is not None and self.robot is not None and num_arms != self.robot.num_arms:
            raise GeoPropError(f"num_arms={num_arms} but robot {self.robot.name} has {self.robot.num_arms} arms")
        self.camera: Camera | None = None
        cam = None
        if camera is not None:
            cam = camera if isinstance(camera, Camera) else Camera.from_file(camera)
        elif self.uses_camera:
            raise GeoPropError(f"{type(self).__name__} projects the end effector and needs a camera (Camera or file)")
        if image_size is None:
            image_size = cam.size if cam is not None else (224, 224)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        if cam is not None:
            self.set_camera(cam)  # checks that the camera's image size is the encoder's
        self.d_model = d_model
        self.backbone: Backbone = build_backbone(backbone, self.image_size, backbone_weights)
        if self.extra_input_channels():
            self.backbone.expand_input_channels(self.extra_input_channels())
        self.grids = self.backbone.grids(*self.image_size)
        self.target_grid: FeatureGrid = self.grids[self.backbone.sampling_level]
        self.global_proj = nn.Linear(self.backbone.pooled_dim, d_model)

    def extra_input_channels(self) -> int:
        """Image channels beyond RGB that the encoder adds itself (heatmaps)."""
        return 0

    # ------------------------------------------------------------------ camera
    def set_camera(self, camera: Camera | str | Path) -> None:
        """Swap the camera at run time (e.g. a drifted copy for the robustness study)."""
        cam = camera if isinstance(camera, Camera) else Camera.from_file(camera)
        if cam.size != self.image_size:
            raise GeoPropError(
                f"camera {cam.name!r} is {cam.width}x{cam.height} but the encoder takes {self.image_size[0]}x"
                f"{self.image_size[1]} images; use camera.resized(...) or camera.for_policy_input(...)"
            )
        self.camera = cam

    # ------------------------------------------------------------------ sizes
    def tokens_per_frame(self) -> int:
        raise NotImplementedError

    def output_shape(self, obs_horizon: int = 1) -> tuple[int, int]:
        """(N, D) of ``tokens`` for ``obs_horizon`` frames."""
        return obs_horizon * self.tokens_per_frame(), self.d_model

    def flat_dim(self, obs_horizon: int = 1) -> int:
        n, d = self.output_shape(obs_horizon)
        return n * d

    def num_parameters(self, trainable_only: bool = False) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)

    # ------------------------------------------------------------------ inputs
    def _images(self, images: torch.Tensor) -> tuple[torch.Tensor, int, int]:
        """(B, [To,] C, H, W) -> (B*To, C, H, W), B, To."""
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
    ) -> RobotState:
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
            p = self.robot.proprio(q, gripper)  # (B, Th, A, 8)
            positions = p[..., :3]
        else:
            if ee_positions.dim() == 3:
                ee_positions = ee_positions[:, :, None] if A == 1 else ee_positions[:, None]
            if ee_positions.dim() != 4 or ee_positions.shape[0] != B or ee_positions.shape[2:] != (A, 3):
                raise JointInputError(f"ee_positions must be (B={B}, Th, A={A}, 3), got {tuple(ee_positions.shape)}")
            positions = ee_positions
            if proprio is None:
                quat = torch.zeros(*positions.shape[:-1], 4, dtype=positions.dtype, device=positions.device)
                quat[..., 0] = 1.0
                g = torch.zeros_like(positions[..., :1]) if gripper is None else gripper[..., None].to(positions)
                p = torch.cat((positions, quat, g), -1)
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
        return RobotState(positions, p, valid)

    def project(self, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World positions (..., 3) -> (uv_px (..., 2), visible (...))."""
        if self.camera is None:
            raise GeoPropError(f"{type(self).__name__} has no camera")
        uv, _, visible = self.camera.project(positions)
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
        camera: Camera | None = None,
    ) -> EncoderOutput:
        """Encode a batch (see the module docstring for the inputs).

        ``camera``, when given, replaces the encoder's camera (``set_camera``) for this call and
        the following ones, e.g. to evaluate a trained model with a drifted calibration.
        """
        if camera is not None:
            self.set_camera(camera)
        frames, B, To = self._images(images)
        state = None
        if self.uses_state:
            state = self._state(B, To, q, ee_positions, proprio, gripper, valid)
        return self.encode(frames, B, To, state)

    def encode(self, frames: torch.Tensor, B: int, To: int, state: RobotState | None) -> EncoderOutput:
        raise NotImplementedError

    def global_token(self, pooled: torch.Tensor) -> torch.Tensor:
        """(B*To, pooled_dim) -> (B*To, 1, D)."""
        return self.global_proj(pooled)[:, None]
