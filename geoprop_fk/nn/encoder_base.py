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
  encoder's own camera is unchanged afterwards. With a rig: a Camera replaces the rig's camera of
  its name, a mapping (or CameraRig) the cameras it names.
- ``intrinsics``: optional per-sample K (B, 3, 3) of the images, e.g. after per-sample random
  crops (the crop offset moves the principal point). Pixels are mapped from the camera's K with
  ``uv' = K_b K^-1 [u, v, 1]`` (exact for any distortion, which acts before K) and visibility is
  recomputed for the image size.
- ``extrinsics``: optional per-sample ``T_cam_world`` (B, 4, 4) of the images, replacing the
  camera's extrinsics sample by sample (its intrinsics and distortion stay), e.g. random drifts
  while training or data from several camera placements. Applied as the rigid motion of the
  projected positions ``T_world_cam @ T_cam_world_b`` (projecting ``r`` with camera_b equals
  projecting that motion of ``r`` with the call's camera); state MLPs still read the true state.

Several cameras (a :class:`~geoprop_fk.camera.CameraRig`, e.g. front + wrist): ``images``,
``intrinsics`` and ``extrinsics`` become mappings camera name -> tensor (a one-camera encoder also
takes its tensors bare). Each camera's images go through the backbone (one shared backbone, or one
per camera with ``EncoderSettings(separate_backbones=True)``, LeRobot's
``use_separate_rgb_encoder_per_camera``) and give that camera's tokens from that camera's
calibration alone (GeoProp: grounded and look-ahead tokens per (camera, arm); out-of-view per
camera). Tokens are frame-major, then camera-major (frame 0: camera 0's tokens, camera 1's, ...),
each camera's plus a learned camera embedding; ``flat`` concatenates the cameras' own ``flat``
frame by frame. Every camera takes the same image size. A camera mounted on a robot link
(:class:`~geoprop_fk.camera.CameraMount`, eye-in-hand) takes its extrinsics at every frame from FK
of ``q`` in the same pass (differentiable), whatever fixed extrinsics it carries; it needs joint
state, and per-sample ``extrinsics`` do not apply to it.

The proprio vector that state MLPs (Vanilla, FiLM) read is normalised to about [-1, 1] with
:meth:`StateVisionEncoder.set_state_normalisation` (dataset min/max; identity until set).
Positions used for projection are never normalised.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..camera import Camera, CameraRig, FeatureGrid
from ..camera.projection import MIN_DEPTH
from ..exceptions import CameraError, GeoPropError, JointInputError, RobotSpecError
from ..kinematics import RobotModel, as_robot_model
from ..kinematics.robot import description_kind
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
        per_camera: with several cameras, each camera's own output (its tokens without the camera
            embedding, its pixels); the pixel fields above are then None.
    """

    tokens: torch.Tensor
    flat: torch.Tensor
    uv_px: torch.Tensor | None = None
    visible: torch.Tensor | None = None
    uv_pred_px: torch.Tensor | None = None
    visible_pred: torch.Tensor | None = None
    per_camera: dict[str, EncoderOutput] | None = None


@dataclass
class EncoderInputs:
    """What one call of ``forward`` hands to :meth:`StateVisionEncoder.encode`.

    Attributes:
        positions: EE positions (B, Th, A, 3) in the world frame (None without state).
        proprio: normalised proprio (B, Th, A, 8), or None when the encoder does not read it.
        valid: (B, Th) bool or None.
        camera: the camera of this call (for a mounted camera: its intrinsics with identity
            extrinsics, the frame motions below carrying its pose).
        intrinsics: per-sample K (B, 3, 3) or None.
        extrinsic_motions: per-sample world-frame motions (B, 4, 4) ``T_world_cam @ T_cam_world_b``
            applied to the positions before projecting, or None (see ``extrinsics`` above).
        frame_motions: a mounted camera's extrinsics per sample and observation frame,
            ``T_cam_world`` (B, To, 4, 4) from FK, applied to the positions of each frame before
            projecting with ``camera``; or None.
        backbone: the backbone of this camera (the shared one unless per-camera backbones).
        camera_name: the rig's name of this camera (None for encoders without a camera).
    """

    positions: torch.Tensor | None
    proprio: torch.Tensor | None
    valid: torch.Tensor | None
    camera: Camera | None
    intrinsics: torch.Tensor | None
    extrinsic_motions: torch.Tensor | None = None
    frame_motions: torch.Tensor | None = None
    backbone: Backbone | None = None
    camera_name: str | None = None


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
        separate_backbones: with several cameras, one backbone per camera instead of one shared
            by all (the heads after it are shared either way).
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
    separate_backbones: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.ee_links, str):  # one link: a tuple of one, not of its letters
            object.__setattr__(self, "ee_links", (self.ee_links,))
        elif self.ee_links is not None:
            object.__setattr__(self, "ee_links", tuple(str(link) for link in self.ee_links))
        if isinstance(self.d_model, bool) or not isinstance(self.d_model, int) or self.d_model < 1:
            raise GeoPropError(
                f"EncoderSettings d_model (the token width) must be a positive int, got {self.d_model!r}"
            )


def _full_precision(x: torch.Tensor) -> torch.autocast:
    """A context that switches autocast off for ``x``'s device (geometry stays in x's dtype)."""
    return torch.autocast(x.device.type, enabled=False)


def _as_camera(camera: Camera | str | Path) -> Camera:
    return camera if isinstance(camera, Camera) else Camera.from_file(camera)


#: what an encoder takes for its cameras: one Camera (or file), a CameraRig, or a mapping name -> Camera (or file)
CameraInput = Camera | CameraRig | str | Path | Mapping[str, Camera | str | Path]


def as_camera_rig(camera: CameraInput) -> CameraRig:
    """One camera, a rig or a mapping name -> Camera (or camera file) -> a CameraRig (a mapping's
    names are the rig's; a camera whose own name differs is renamed)."""
    if isinstance(camera, CameraRig):
        return camera
    if isinstance(camera, Mapping):
        cams = {}
        for name, cam in camera.items():
            cam = _as_camera(cam)
            cams[str(name)] = cam if cam.name == name else cam.renamed(str(name))
        return CameraRig(cams)
    if isinstance(camera, (Camera, str, Path)):
        return CameraRig([_as_camera(camera)])
    raise CameraError(
        f"camera must be a Camera, a camera file, a CameraRig or a mapping name -> Camera, got {type(camera).__name__}"
    )


class StateVisionEncoder(nn.Module):
    """Base class of every encoder; subclasses implement :meth:`encode`.

    Args:
        urdf: RobotModel, spec name (``"panda"``), URDF path or XML (then set
            ``settings.ee_links``), or None for Cartesian state (then set ``settings.num_arms``
            and pass ``ee_positions`` to forward).
        camera: Camera or camera-file path, or several cameras (a CameraRig or a mapping name ->
            Camera); required by encoders that project. Encoders that do not project take its
            image size and, with several cameras, the cameras' names (they see every camera's
            images, as GeoProp does).
        settings: the backbone, token width and grid (:class:`EncoderSettings`; None: its defaults).
    """

    uses_state: bool = True
    uses_camera: bool = True
    #: whether the encoder reads the proprio vector (orientation, gripper), not only positions
    reads_proprio: bool = True

    def __init__(
        self,
        urdf: RobotModel | str | Path | None = None,
        camera: CameraInput | None = None,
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
            self.robot = self._robot_model(urdf, ee_links)
        if num_arms is not None and self.robot is not None and num_arms != self.robot.num_arms:
            raise GeoPropError(f"num_arms={num_arms} but robot {self.robot.name} has {self.robot.num_arms} arms")
        self.num_arms = self.robot.num_arms if self.robot is not None else int(num_arms or 1)
        rig = as_camera_rig(camera) if camera is not None else None
        if rig is None and self.uses_camera:
            raise GeoPropError(f"{type(self).__name__} projects the end effector and needs a camera (Camera or file)")
        if image_size is None:
            image_size = next(iter(rig.values())).size if rig is not None else (224, 224)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        #: the encoder's cameras (None for an encoder built without one)
        self.cameras: CameraRig | None = self._checked_rig(rig) if rig is not None else None
        self.settings = settings
        self.d_model = d_model = settings.d_model
        self.backbone: Backbone = self._new_backbone(settings)
        names = self.camera_names
        # per-camera backbones: the first camera keeps ``backbone`` (a one-camera encoder's weights)
        self.camera_backbones = (
            nn.ModuleList([self._new_backbone(settings) for _ in names[1:]])
            if settings.separate_backbones and len(names) > 1
            else None
        )
        # a learned embedding per camera, added to its tokens (only with several cameras)
        self.camera_embedding = nn.Parameter(torch.randn(len(names), d_model) * 0.02) if len(names) > 1 else None
        # FK of the links that cameras are mounted on (non-persistent buffers only: no state-dict keys)
        self._mount_links: list[str] = []
        self.mount_models = nn.ModuleList()
        for cam in rig.values() if rig is not None and self.uses_camera else []:
            if cam.mount is not None:
                self._mount_model(cam)
        self._identity_views: dict[int, tuple[Camera, Camera]] = {}
        self.grids = self.backbone.grids(*self.image_size)
        self.target_grid: FeatureGrid = self.grids[self.backbone.sampling_level]
        self.global_proj = nn.Linear(self.backbone.pooled_dim, d_model)
        # min-max normalisation of the proprio vector per arm: (p - centre) / half_range
        self.register_buffer("proprio_centre", torch.zeros(self.num_arms, PROPRIO_DIM))
        self.register_buffer("proprio_half_range", torch.ones(self.num_arms, PROPRIO_DIM))
        self._warned = set()

    def _robot_model(self, urdf: RobotModel | str | Path, ee_links: tuple[str, ...] | None) -> RobotModel:
        """The encoder's own RobotModel: built from a spec, URDF or MJCF, or a copy of the one
        given (``.to()`` on the encoder moves and casts its copy, never the caller's model)."""
        if isinstance(urdf, RobotModel):
            as_robot_model(urdf, **({"ee_links": list(ee_links)} if ee_links else {}))  # checks ee_links
            return copy.deepcopy(urdf)
        kind = description_kind(urdf)
        if kind != "spec" and not ee_links:
            raise RobotSpecError(
                f"{type(self).__name__} built from a {kind.upper()} needs its end-effector link per arm: pass "
                "settings=EncoderSettings(ee_links=('tool0',)) with your URDF's tool or flange link (a spec name "
                "such as 'panda' names its own)"
            )
        return as_robot_model(urdf, **({"ee_links": list(ee_links)} if ee_links else {}))

    def _new_backbone(self, settings: EncoderSettings) -> Backbone:
        backbone = build_backbone(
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
            backbone.expand_input_channels(self.extra_input_channels())
        return backbone

    def extra_input_channels(self) -> int:
        """Image channels beyond RGB that the encoder adds itself (heatmaps)."""
        return 0

    # ------------------------------------------------------------------ camera
    @property
    def camera(self) -> Camera | None:
        """The encoder's (first) camera; :attr:`cameras` holds all of them."""
        return next(iter(self.cameras.values())) if self.cameras is not None else None

    @property
    def camera_names(self) -> list[str]:
        """The cameras' names in token order ([] for an encoder built without a camera)."""
        return list(self.cameras) if self.cameras is not None else []

    @property
    def num_cameras(self) -> int:
        """Cameras whose images the encoder reads (1 for an encoder built without a camera)."""
        return max(1, len(self.camera_names))

    def _checked_camera(self, camera: Camera | str | Path) -> Camera:
        cam = _as_camera(camera)
        if cam.size != self.image_size:
            raise GeoPropError(
                f"camera {cam.name!r} is {cam.width}x{cam.height} but the encoder takes {self.image_size[0]}x"
                f"{self.image_size[1]} images; use camera.resized(...) or camera.for_policy_input(...)"
            )
        return cam

    def _checked_rig(self, rig: CameraRig) -> CameraRig:
        return CameraRig({name: self._checked_camera(cam) for name, cam in rig.items()})

    def _call_cameras(self, camera: CameraInput | None) -> CameraRig | None:
        """The rig of one call: the encoder's, with the cameras that ``camera`` names replaced."""
        if camera is None or self.cameras is None:
            return self.cameras
        if isinstance(camera, (Camera, str, Path)):
            cam = self._checked_camera(camera)
            if len(self.cameras) == 1:  # one camera: it replaces the encoder's, whatever its name
                return CameraRig({self.camera_names[0]: cam})
            replacements = {cam.name: cam}
        else:
            replacements = dict(as_camera_rig(camera).items())
        unknown = sorted(set(replacements) - set(self.cameras))
        if unknown:
            raise CameraError(f"no camera {unknown} in the encoder's rig; its cameras: {self.camera_names}")
        return CameraRig({n: self._checked_camera(replacements.get(n, c)) for n, c in self.cameras.items()})

    def set_camera(self, camera: CameraInput) -> None:
        """Replace the encoder's camera for good (a new calibration): one Camera (with several
        cameras: the one of its name) or several. For one call, pass ``camera=`` to ``forward``
        instead."""
        rig = self._call_cameras(camera)
        if rig is None:
            raise GeoPropError(f"{type(self).__name__} was built without a camera; build it with one")
        self.cameras = rig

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
    def camera_tokens_per_frame(self) -> int:
        """Tokens per observation frame from one camera."""
        raise NotImplementedError

    def tokens_per_frame(self) -> int:
        """Tokens per observation frame, all cameras together."""
        return self.num_cameras * self.camera_tokens_per_frame()

    def output_shape(self, obs_horizon: int = 1) -> tuple[int, int]:
        """(N, D) of ``tokens`` for ``obs_horizon`` frames."""
        return obs_horizon * self.tokens_per_frame(), self.d_model

    def camera_flat_dim(self, obs_horizon: int = 1) -> int:
        """Size of one camera's ``flat`` for ``obs_horizon`` frames."""
        return obs_horizon * self.camera_tokens_per_frame() * self.d_model

    def flat_dim(self, obs_horizon: int = 1) -> int:
        return self.num_cameras * self.camera_flat_dim(obs_horizon)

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
        if B == 0 or To == 0:
            raise GeoPropError(f"images hold no frame (shape {tuple(images.shape)}): need B >= 1 and To >= 1")
        if C != 3 and W == 3:
            raise GeoPropError(
                f"images of shape {tuple(images.shape)} look channels-last; pass (B, To, 3, H, W) "
                "(e.g. images.permute(0, 1, 4, 2, 3))"
            )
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
                depth=3,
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
            q = self._joint_states(q, B)
            gripper = self._gripper(gripper)
            with _full_precision(q):  # FK in float32/64 even under bf16 autocast (mm-level errors otherwise)
                p = self.robot.proprio(q, gripper)  # (B, Th, A, 8)
            self._warn_outside_limits(q)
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
                if A == 1 and proprio.dim() == 3:
                    proprio = proprio[:, :, None]  # (B, Th, 8) of one arm, as ee_positions (B, Th, 3)
                if proprio.shape != (*positions.shape[:-1], PROPRIO_DIM):
                    raise JointInputError(
                        f"proprio must be {(*positions.shape[:-1], PROPRIO_DIM)}, got {tuple(proprio.shape)}"
                    )
                if not bool(torch.isfinite(proprio).all()):
                    raise JointInputError("proprio contains nan/inf")
                p = proprio
        Th = positions.shape[1]
        if Th < To:
            raise JointInputError(f"the state history has {Th} frames but the images have {To}; need at least {To}")
        if not torch.isfinite(positions).all():
            raise JointInputError("end-effector positions contain nan/inf")
        if valid is not None:
            self._check_valid(valid, B, Th)
        if p is not None:
            p = self.normalise_proprio(p)
        return positions, p

    def _joint_states(self, q: Any, B: int) -> torch.Tensor:
        """q (B, Th, J) or (B, J), a tensor, array or list -> (B, Th, J) in the robot's dtype
        (another float dtype converted, with a warning once)."""
        assert self.robot is not None
        if not isinstance(q, torch.Tensor):
            try:
                q = torch.as_tensor(q, dtype=self.robot.dtype, device=self.robot.device)
            except (TypeError, ValueError, RuntimeError) as err:
                raise JointInputError(f"q must be numeric joint states (B, Th, J), got {type(q).__name__}") from err
        given = tuple(q.shape)
        if q.dim() == 2:
            q = q[:, None]
        if q.dim() != 3 or q.shape[0] != B:
            raise JointInputError(f"q must be (B={B}, Th, J={self.robot.num_joints}) or (B={B}, J), got {given}")
        if q.is_floating_point() and q.dtype != self.robot.dtype:
            self._warn_once(
                f"q dtype {q.dtype}",
                f"q is {q.dtype} but the encoder's robot model computes FK in {self.robot.dtype}; converting q "
                f"(pass {self.robot.dtype} joint states; encoder.robot.to(dtype) sets the FK's precision)",
                depth=3,
            )
            q = q.to(self.robot.dtype)
        return q

    def _warn_outside_limits(self, q: torch.Tensor) -> None:
        """Warn when the first joint states an encoder is given lie outside the joint limits
        (degrees for radians?): checked once, so no later step pays for it (a training dataset's
        states are checked when it is opened)."""
        assert self.robot is not None
        if "joint limits" in self._warned:
            return
        try:
            self.robot.check_limits(q.detach(), what="q")
        except JointInputError as err:
            self._warn_once("joint limits", f"{err} (the FK is computed all the same)", depth=3)
        self._warned.add("joint limits")  # once: with or without a warning

    def _gripper(self, gripper: Any) -> torch.Tensor | None:
        """A gripper opening override (B, Th, A), checked: finite, and in [0, 1] with a warning otherwise."""
        if gripper is None:
            return None
        g = torch.as_tensor(gripper)
        if not bool(torch.isfinite(g).all()):
            raise JointInputError("gripper contains nan/inf (expected the normalised opening, 0 closed .. 1 open)")
        low, high = (float(g.min()), float(g.max())) if g.numel() else (0.0, 0.0)
        if low < -0.05 or high > 1.05:
            self._warn_once(
                "gripper range",
                f"gripper openings span [{low:.3g}, {high:.3g}]; expected the normalised opening in [0, 1] "
                "(0 closed, 1 open), not percent or metres",
                depth=3,
            )
        return g

    @staticmethod
    def _check_valid(valid: Any, B: int, Th: int) -> None:
        """``valid`` (B, Th) bool: True on the real frames, which are each row's last ones (padding first)."""
        if not isinstance(valid, torch.Tensor) or valid.dtype != torch.bool:
            kind = valid.dtype if isinstance(valid, torch.Tensor) else type(valid).__name__
            raise JointInputError(f"valid must be a bool tensor (B={B}, Th={Th}), got {kind} (use mask.bool())")
        if valid.shape != (B, Th):
            raise JointInputError(f"valid must be (B={B}, Th={Th}) bool, got {tuple(valid.shape)}")
        if bool((valid[:, :-1] & ~valid[:, 1:]).any()):
            row = int((valid[:, :-1] & ~valid[:, 1:]).any(1).nonzero()[0])
            raise JointInputError(
                f"valid row {row} is {valid[row].int().tolist()}: a row's valid frames must be its last ones "
                "(padding at the start of the history, False before True)"
            )

    def _intrinsics(self, intrinsics: torch.Tensor | None, B: int, camera: Camera | None) -> torch.Tensor | None:
        if intrinsics is None or not self.uses_camera:  # encoders without a camera ignore it, as the camera
            return None
        if camera is None:
            raise GeoPropError(f"{type(self).__name__} has no camera to apply the intrinsics to")
        K = torch.as_tensor(intrinsics)
        if K.shape == (3, 3):
            K = K.expand(B, 3, 3)
        if K.shape != (B, 3, 3):
            raise CameraError(f"intrinsics must be finite per-sample K of shape (B={B}, 3, 3), got {tuple(K.shape)}")
        Kd = K.detach()
        finite = torch.isfinite(Kd).flatten(1).all(1)
        zeros = Kd[:, 1, 0].abs() + Kd[:, 2, :2].abs().sum(-1)
        bad = ~finite | (Kd[:, 0, 0] <= 0) | (Kd[:, 1, 1] <= 0) | (zeros > 0) | (Kd[:, 2, 2] != 1)
        if bool(bad.any()):  # one host sync per call: every training step passes its crops' K
            if not bool(finite.all()):
                raise CameraError(
                    f"intrinsics must be finite per-sample K of shape (B={B}, 3, 3), got {tuple(K.shape)}"
                )
            b = int(bad.nonzero()[0])
            raise CameraError(
                f"intrinsics[{b}] = {Kd[b].tolist()} is not a camera matrix: expected [[fx, s, cx], [0, fy, cy], "
                "[0, 0, 1]] with fx, fy > 0 (as a Camera's K)"
            )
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
            if inputs.frame_motions is not None:  # a mounted camera: frame t's points in its pose at frame t
                M = inputs.frame_motions.to(positions)  # (B, To, 4, 4); positions (B, ..., To, A, 3)
                if positions.dim() < 4 or positions.shape[-3] != M.shape[1]:
                    raise GeoPropError(
                        f"a mounted camera projects positions (B, ..., To={M.shape[1]}, A, 3), got {tuple(positions.shape)}"
                    )
                M = M.view(M.shape[0], *([1] * (positions.dim() - 4)), M.shape[1], 1, 4, 4)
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

    # ------------------------------------------------------------------ several cameras
    def _per_camera(self, value: torch.Tensor | Mapping[str, torch.Tensor] | None, what: str, names: list[str]) -> dict:
        """A tensor (one camera) or a mapping camera name -> tensor -> {name: tensor or None}."""
        if value is None:
            return dict.fromkeys(names)
        if isinstance(value, Mapping):
            unknown = sorted(set(value) - set(names))
            if unknown:
                raise GeoPropError(
                    f"{what} for cameras {unknown} that the encoder does not have (its cameras: {names})"
                )
            return {name: value.get(name) for name in names}
        if len(names) > 1:
            raise GeoPropError(
                f"the encoder has {len(names)} cameras {names}: pass {what} as a mapping camera name -> tensor"
            )
        return {names[0]: value}

    def _camera_images(
        self, images: torch.Tensor | Mapping[str, torch.Tensor], names: list[str]
    ) -> tuple[dict[str, torch.Tensor], int, int]:
        """Images of every camera -> ({name: (B*To, C, H, W)}, B, To), checked alike."""
        by_name = self._per_camera(images, "images", names)
        missing = [n for n, x in by_name.items() if x is None]
        if missing:
            raise GeoPropError(f"images of cameras {missing} are missing (the encoder's cameras: {names})")
        frames, sizes = {}, {}
        for name, x in by_name.items():
            frames[name], *sizes[name] = self._images(x)
        if len(set(map(tuple, sizes.values()))) > 1:
            raise GeoPropError(f"every camera needs the same (B, To); got {sizes}")
        B, To = sizes[names[0]]
        return frames, B, To

    def backbone_for(self, inputs: EncoderInputs) -> Backbone:
        """The backbone of the camera of ``inputs`` (the shared one unless per-camera backbones)."""
        return inputs.backbone if inputs.backbone is not None else self.backbone

    def _mount_model(self, camera: Camera) -> RobotModel:
        """FK of the link ``camera`` is mounted on (built at its first use, then kept)."""
        assert camera.mount is not None
        link = camera.mount.link
        if link not in self._mount_links:
            if self.robot is None:
                raise GeoPropError(
                    f"camera {camera.name!r} is mounted on link {link!r}: its extrinsics follow FK of the joint "
                    "states, so the encoder needs the robot (joint-state mode), not Cartesian state"
                )
            self.mount_models.append(self.robot.link_model([link]))
            self._mount_links.append(link)
        return self.mount_models[self._mount_links.index(link)]

    def _mount_poses(self, camera: Camera, q: torch.Tensor | None, To: int) -> torch.Tensor:
        """A mounted camera's T_cam_world (B, To, 4, 4) at the newest To joint states of q (B, Th, J)."""
        assert camera.mount is not None
        model = self._mount_model(camera)  # refuses an encoder without a robot first
        if q is None:
            raise JointInputError(
                f"camera {camera.name!r} is mounted on {camera.mount.link!r}: pass q (joint states), its pose follows FK"
            )
        q = q[:, None] if q.dim() == 2 else q
        with _full_precision(q):
            T_world_link = model(q[:, -To:]).matrix[..., 0, :, :]  # (B, To, 4, 4)
        return camera.mount.T_cam_world(T_world_link)

    def projecting_camera(self, camera: Camera) -> Camera:
        """The camera the encoder projects with: ``camera`` itself, or for a mounted camera its
        copy with identity extrinsics (the points are moved into its frame first), kept per camera
        object so that its projection constants stay cached."""
        if camera.mount is None:
            return camera
        hit = self._identity_views.get(id(camera))
        if hit is None or hit[0] is not camera:
            if len(self._identity_views) > 16:
                self._identity_views.clear()
            hit = self._identity_views[id(camera)] = (camera, camera.with_extrinsics(torch.eye(4, dtype=torch.float64)))
        return hit[1]

    def _merged(self, outputs: dict[str, EncoderOutput], B: int, To: int) -> EncoderOutput:
        """Cameras' outputs -> one: tokens frame-major then camera-major (each camera's plus its
        embedding), ``flat`` the cameras' own flats frame by frame."""
        assert self.camera_embedding is not None
        D = self.d_model
        tokens = torch.cat(
            [out.tokens.view(B, To, -1, D) + self.camera_embedding[k] for k, out in enumerate(outputs.values())], 2
        )
        flat = torch.cat([out.flat.view(B, To, -1) for out in outputs.values()], 2)
        return EncoderOutput(tokens.reshape(B, -1, D), flat.reshape(B, -1), per_camera=outputs)

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        images: torch.Tensor | Mapping[str, torch.Tensor],
        q: torch.Tensor | None = None,
        *,
        ee_positions: torch.Tensor | None = None,
        proprio: torch.Tensor | None = None,
        gripper: torch.Tensor | None = None,
        valid: torch.Tensor | None = None,
        camera: CameraInput | None = None,
        intrinsics: torch.Tensor | Mapping[str, torch.Tensor] | None = None,
        extrinsics: torch.Tensor | Mapping[str, torch.Tensor] | None = None,
    ) -> EncoderOutput:
        """Encode a batch (see the module docstring for the inputs).

        ``camera``, when given, is used for this call only (e.g. a drifted calibration at
        evaluation time); ``set_camera`` replaces the encoder's camera for good.
        """
        rig = self._call_cameras(camera)
        names = list(rig) if rig is not None else ["images"]
        frames, B, To = self._camera_images(images, names)
        positions = proprio_n = None
        if self.uses_state:
            positions, proprio_n = self._state(B, To, q, ee_positions, proprio, gripper, valid)
        K_by = self._per_camera(intrinsics, "intrinsics", names)
        T_by = self._per_camera(extrinsics, "extrinsics", names)
        outputs = {}
        for k, name in enumerate(names):
            cam = rig[name] if rig is not None and self.uses_camera else None
            frame_motions = None
            if cam is not None and cam.mount is not None:
                if T_by[name] is not None and self.uses_camera:
                    raise CameraError(
                        f"camera {name!r} is mounted on {cam.mount.link!r}: its extrinsics follow FK, per-sample "
                        "extrinsics do not apply to it"
                    )
                frame_motions = self._mount_poses(cam, q, To)
                projecting = self.projecting_camera(cam)
            else:
                projecting = cam
            inputs = EncoderInputs(
                positions,
                proprio_n,
                valid,
                projecting,
                self._intrinsics(K_by[name], B, cam),
                self._extrinsic_motions(T_by[name], B, cam) if frame_motions is None else None,
                frame_motions,
                self.camera_backbones[k - 1] if self.camera_backbones is not None and k > 0 else None,
                name if rig is not None else None,
            )
            out = outputs[name] = self.encode(frames[name], B, To, inputs)
            if out.visible is not None and out.visible.numel() and not bool(out.visible.any()):
                self._warn_once(
                    f"out_of_view {name}",
                    f"{type(self).__name__}: every end effector of this batch is out of view of camera "
                    f"{name!r} (behind it or outside the image): check the calibration and the frames",
                    depth=1,
                )
        if len(outputs) == 1:
            return next(iter(outputs.values()))
        return self._merged(outputs, B, To)

    def encode(self, frames: torch.Tensor, B: int, To: int, inputs: EncoderInputs) -> EncoderOutput:
        raise NotImplementedError

    def global_token(self, pooled: torch.Tensor) -> torch.Tensor:
        """(B*To, pooled_dim) -> (B*To, 1, D)."""
        return self.global_proj(pooled)[:, None]
