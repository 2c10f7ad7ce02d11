"""``PolicyConfig``: everything that defines a Diffusion Policy (saved as ``config.json``).

Variants compare fairly because the encoder is one field: data, backbone, UNet, schedule and
seed are otherwise identical. Two presets: :func:`PolicyConfig.cpu` (the miniature that trains
on a 2-core CPU: 16-32-64-128 GroupNorm ResNet-18, 84 px crops of 96 px images, UNet 64-128-256,
DDIM 10) and :func:`PolicyConfig.paper` (224 px, full ResNet-18, UNet 256-512-1024).
"""

from __future__ import annotations

import inspect
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any

from ..exceptions import GeoPropError

if TYPE_CHECKING:
    from ..nn import EncoderSettings

STATE_MODES = ("joint", "cartesian")
#: The state mode of the policies an environment kind runs: the tabletop's joint states through FK,
#: MetaWorld's end-effector pose (its datasets record no joint states of a known robot).
STATE_MODE_OF_ENV = {"tabletop": "joint", "metaworld": "cartesian"}
#: what the UNet predicts from a noised chunk: the noise (Diffusion Policy's choice) or the clean chunk
PREDICTION_TYPES = ("epsilon", "sample")
#: config fields added after policies were first saved, with the value that reproduces those policies
ADDED_WITH_OLD_BEHAVIOUR = {"cameras": None, "separate_backbones": False}


@dataclass
class PolicyConfig:
    """Diffusion Policy around any encoder of :data:`geoprop_fk.nn.ENCODERS`.

    Attributes:
        ``encoder``: ``geoprop`` (Full), ``geoprop_base`` / ``geoprop_mot`` / ``geoprop_film``
            (ablations), ``no_proprio``, ``vanilla``, ``vanilla_raw``, ``heatmap``, ``rc_pe``.
        ``state_mode``: ``joint`` (joint states through FK; joint-target actions, the tabletop) or
            ``cartesian`` (EE position + orientation + gripper from the observation; EE-delta
            actions, MetaWorld).
        ``robot``: robot spec name or path for ``joint`` mode (None: the dataset's robot; unused in
            ``cartesian`` mode).
        ``ee_position_key``: the observation key of the EE position in ``cartesian`` mode (``ee_pos``;
            MetaWorld also records ``tcp_pos``, the point between the fingers): what is
            projected and what the state MLPs read as [x, y, z].
        ``camera``: name of the dataset/env camera the policy sees (with ``cameras``: the first).
        ``cameras``: several dataset/env cameras the policy sees, in token order (e.g.
            ``("front", "wrist")``; a camera mounted on a link follows FK); None: ``camera`` alone.
        ``separate_backbones``: with several cameras, one backbone per camera instead of a shared one
            (LeRobot's ``use_separate_rgb_encoder_per_camera``).
        ``image_size``: (W, H) the images are resized to before cropping (None: as recorded).
        ``crop_size``: (W, H) of the random crop in training / centre crop at inference (DP's
            augmentation; None: no crop). Each crop shifts its camera's principal point.
        backbone, backbone_width, backbone_norm, d_model: the encoder's backbone and token width.
        ``spatial_softmax_keypoints``: the global token pools the last backbone level into this many
            spatial-softmax keypoints, as Diffusion Policy's ResNet does (it keeps *where* things
            are, e.g. the button); None: the mean over positions.
        ``global_pool_level``: the backbone level the global token pools (-1: the last, as Diffusion
            Policy; 0: a ResNet's stride-4 level, 14x14 cells for 56 px crops where the last is
            2x2).
        ``sampling_stride``: stride of the backbone level the EE is sampled from (None: 16, the
            paper's 14 x 14 cells at 224 px; 8 or 4 keep that density on a small crop).
        history, lookahead_steps, history_stride: GeoProp's look-ahead fit.
        ``state_hidden``: the Vanilla state MLP's hidden width (parameter-matched control).
        ``obs_horizon``: To; action_horizon: Ta (the predicted chunk); n_action_steps: actions executed
            per prediction.
        down_dims, kernel_size, diffusion_step_embed_dim, cond_predict_scale: the 1D UNet.
        num_train_timesteps, num_inference_steps, beta_schedule, prediction_type: DDPM training,
            DDIM sampling.
        ``action_dim``: set from the dataset.
        ``relative_actions``: predict joint targets as offsets from the newest observed joint state
            q_t (normalised as offsets; :meth:`DiffusionPolicy.predict_action` adds q_t back).
            A demonstration moves the joints by at most a few hundredths of a radian per step, a
            few percent of their range, so absolute targets leave almost nothing of the motion in
            the normalised loss. None: True in ``joint`` mode, False in ``cartesian`` mode
            (MetaWorld's actions are EE deltas already). The network of ``no_proprio`` still sees
            no state; only its outputs are anchored at q_t.
    """

    encoder: str = "geoprop"  # geoprop | geoprop_base | geoprop_mot | geoprop_film | no_proprio | vanilla | vanilla_raw | heatmap | rc_pe
    state_mode: str = "joint"  # joint (FK of joint states) or cartesian (EE position/orientation/gripper)
    robot: str | None = None  # robot spec name or path (None: the dataset's robot)
    ee_position_key: str = "ee_pos"  # cartesian mode: observation key of the EE position (MetaWorld: or tcp_pos)
    camera: str | None = None  # dataset camera the policy sees (None: the first)
    cameras: tuple[str, ...] | None = None  # several cameras in token order (None: camera alone)
    separate_backbones: bool = False  # several cameras: one backbone per camera (else shared)
    image_size: tuple[int, int] | None = None  # (W, H) to resize the images to before cropping (None: as recorded)
    # (W, H) random crop in training, centre crop at inference (None: no crop)
    crop_size: tuple[int, int] | None = (84, 84)
    backbone: str = "resnet18"  # resnet18 | resnet34 | a timm ViT name
    backbone_width: int = 16  # ResNet stem width: 64 = standard, 16 = 16-32-64-128
    backbone_norm: str = "group"  # batch | group (GroupNorm, DP's obs_encoder_group_norm)
    d_model: int = 64  # token width D
    spatial_softmax_keypoints: int | None = 32  # global token: spatial-softmax keypoints (None: average pool)
    global_pool_level: int = -1  # backbone level the global token pools (-1: the last)
    sampling_stride: int | None = None  # stride of the level the EE is sampled from (None: 16)
    history: int = 4  # frames in GeoProp's quadratic look-ahead fit
    lookahead_steps: int = 1  # control steps from the newest frame to the look-ahead point
    history_stride: int = 1  # control steps between the frames of the look-ahead fit
    state_hidden: int | None = None  # hidden width of the Vanilla state MLP (None: d_model)
    obs_horizon: int = 2  # observation frames To
    action_horizon: int = 16  # predicted action chunk Ta (a multiple of 2^(levels-1))
    n_action_steps: int = 8  # actions executed per prediction
    down_dims: tuple[int, ...] = (64, 128, 256)  # 1D UNet channels per level
    kernel_size: int = 5  # 1D UNet kernel size
    diffusion_step_embed_dim: int = 64  # diffusion-step embedding width
    cond_predict_scale: bool = True  # UNet conditioning predicts scale and bias (DP's cond_predict_scale)
    num_train_timesteps: int = 100  # DDPM training timesteps
    num_inference_steps: int = 10  # DDIM sampling steps
    beta_schedule: str = "squaredcos_cap_v2"  # diffusers beta schedule
    prediction_type: str = "epsilon"  # epsilon | sample
    action_dim: int | None = None  # action size (set from the dataset)
    relative_actions: bool | None = None  # joint targets as offsets from the newest joint state (None: joint mode)

    def __post_init__(self) -> None:
        from ..nn import ENCODERS

        if self.encoder not in ENCODERS:
            raise GeoPropError(f"unknown encoder {self.encoder!r}; choose one of {sorted(ENCODERS)}")
        if self.state_mode not in STATE_MODES:
            raise GeoPropError(f"unknown state_mode {self.state_mode!r}; choose one of {STATE_MODES}")
        if self.prediction_type not in PREDICTION_TYPES:
            raise GeoPropError(f"unknown prediction_type {self.prediction_type!r}; choose one of {PREDICTION_TYPES}")
        for name in ("obs_horizon", "action_horizon", "n_action_steps", "num_inference_steps", "num_train_timesteps"):
            if int(getattr(self, name)) < 1:
                raise GeoPropError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.n_action_steps > self.action_horizon - self.obs_horizon + 1:
            raise GeoPropError(
                f"n_action_steps={self.n_action_steps} exceeds the chunk's future actions "
                f"(action_horizon - obs_horizon + 1 = {self.action_horizon - self.obs_horizon + 1})"
            )
        if divmod(self.action_horizon, 2 ** (len(self.down_dims) - 1))[1]:  # no percent sign: draccus help
            raise GeoPropError(
                f"action_horizon={self.action_horizon} must be divisible by 2**(len(down_dims)-1) = "
                f"{2 ** (len(self.down_dims) - 1)} (the UNet halves it per level)"
            )
        if self.num_inference_steps > self.num_train_timesteps:
            raise GeoPropError(
                f"num_inference_steps={self.num_inference_steps} > num_train_timesteps={self.num_train_timesteps}"
            )
        for name in ("image_size", "crop_size"):
            value = getattr(self, name)
            if value is not None:
                value = tuple(int(v) for v in value)
                if len(value) != 2 or min(value) < 16:
                    raise GeoPropError(f"{name} must be (W, H) with both >= 16, got {value}")
                setattr(self, name, value)
        self.down_dims = tuple(int(d) for d in self.down_dims)
        if self.cameras is not None:
            cams = (self.cameras,) if isinstance(self.cameras, str) else tuple(str(c) for c in self.cameras)
            if not cams or len(set(cams)) != len(cams):
                raise GeoPropError(f"cameras must name distinct cameras, got {list(cams)}")
            if self.camera is not None and self.camera != cams[0]:
                raise GeoPropError(f"camera={self.camera!r} must be the first of cameras={list(cams)} (or None)")
            self.cameras, self.camera = cams, cams[0]
        if not isinstance(self.ee_position_key, str) or not self.ee_position_key:
            raise GeoPropError(
                f"ee_position_key must be an observation key such as 'ee_pos', got {self.ee_position_key!r}"
            )
        if self.relative_actions and self.state_mode != "joint":
            raise GeoPropError(
                "relative_actions=True needs state_mode='joint' (joint targets relative to the joint state); "
                f"state_mode={self.state_mode!r} actions are used as recorded"
            )

    @property
    def camera_names(self) -> tuple[str, ...] | None:
        """The cameras the policy sees, in token order (None while ``camera`` is unresolved)."""
        if self.cameras is not None:
            return self.cameras
        return (self.camera,) if self.camera is not None else None

    @property
    def uses_relative_actions(self) -> bool:
        """Whether actions are offsets from the newest joint state (``relative_actions`` resolved)."""
        return self.state_mode == "joint" if self.relative_actions is None else bool(self.relative_actions)

    # ------------------------------------------------------------------ the encoder
    def encoder_settings(self) -> EncoderSettings:
        """What every encoder shares, from this config (ResNet width and normalisation only for
        a ResNet: a ViT keeps its own; one arm in Cartesian mode)."""
        from ..nn import EncoderSettings
        from ..nn.backbones import RESNETS

        resnet = self.backbone in RESNETS
        return EncoderSettings(
            backbone=self.backbone,
            d_model=self.d_model,
            spatial_softmax_keypoints=self.spatial_softmax_keypoints,
            global_pool_level=self.global_pool_level,
            sampling_stride=self.sampling_stride,
            num_arms=1 if self.state_mode == "cartesian" else None,
            separate_backbones=self.separate_backbones,
            **({"backbone_width": self.backbone_width, "backbone_norm": self.backbone_norm} if resnet else {}),
        )

    def encoder_options(self) -> dict[str, Any]:
        """The chosen encoder's own keywords, those of its constructor's that this config holds
        (GeoProp's look-ahead fit, Vanilla's state width)."""
        from ..nn import ENCODERS

        own = {
            "history": self.history,
            "lookahead_steps": self.lookahead_steps,
            "history_stride": self.history_stride,
            "state_hidden": self.state_hidden,
        }
        taken = inspect.signature(ENCODERS[self.encoder][0]).parameters
        return {name: value for name, value in own.items() if name in taken and value is not None}

    @property
    def state_frames(self) -> int:
        """Th, the state window: state frames per sample, To plus the look-ahead fit's extra history."""
        from ..nn import ENCODERS

        cls, defaults = ENCODERS[self.encoder]
        return cls.state_frames_for(self.obs_horizon, **{**defaults, **self.encoder_options()})

    # ------------------------------------------------------------------ presets
    @classmethod
    def cpu(cls, **overrides: Any) -> PolicyConfig:
        """The CPU miniature (the defaults)."""
        return cls(**overrides)

    @classmethod
    def paper(cls, **overrides: Any) -> PolicyConfig:
        """The paper's setting: 224 px, full-width ResNet-18 (GroupNorm), obs horizon 2, chunk 32."""
        settings: dict[str, Any] = {
            "image_size": (256, 256),
            "crop_size": (224, 224),
            "backbone_width": 64,
            "d_model": 128,
            "action_horizon": 32,
            "n_action_steps": 16,
            "down_dims": (256, 512, 1024),
            "diffusion_step_embed_dim": 128,
            "num_inference_steps": 100,
        }
        return cls(**{**settings, **overrides})

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise GeoPropError(f"unknown policy config keys {unknown}; known: {sorted(known)}")
        # fields added since, whose defaults are what every policy written before them did
        missing = sorted(known - set(data) - set(ADDED_WITH_OLD_BEHAVIOUR))
        if missing:  # a default here could silently change what an older policy does
            raise GeoPropError(
                f"policy config misses {missing}: it was written by another geoprop-fk version; "
                "add them with the values that policy was trained with"
            )
        values = dict(data)
        for key in ("image_size", "crop_size", "down_dims", "cameras"):
            if values.get(key) is not None:
                values[key] = tuple(values[key])
        return cls(**values)

    @property
    def policy_image_size(self) -> tuple[int, int] | None:
        """(W, H) of the images the encoder sees (the crop, else the resized size)."""
        return self.crop_size or self.image_size
