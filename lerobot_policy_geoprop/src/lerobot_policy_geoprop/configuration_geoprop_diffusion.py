"""``GeopropDiffusionConfig``: LeRobot's ``DiffusionConfig`` with a geoprop-fk observation encoder.

Everything of LeRobot's Diffusion Policy stays as LeRobot defines it (UNet, noise scheduler,
horizon/n_obs_steps/n_action_steps, optimiser and scheduler presets, ``resize_shape`` /
``crop_shape`` / ``crop_is_random``); the fields below choose and configure the encoder that
replaces LeRobot's ResNet + spatial-softmax image encoder and its raw state concatenation.

Differences from ``diffusion``:
- ``observation.state`` and the images stay in the dataset's units (normalisation IDENTITY): the
  policy maps the state by feature name to the robot spec's joints in radians and runs FK; the
  images go to the encoder in [0, 1] (it resizes, crops and normalises them itself, shifting the
  principal point of each crop). Actions are min-max normalised as in LeRobot.
- The observation window is ``state_frames`` long (GeoProp's look-ahead fits a quadratic to
  more state frames than ``n_obs_steps``); the encoder sees the last ``n_obs_steps`` images.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.utils.constants import OBS_IMAGES, OBS_STATE

from geoprop_fk.policy import PolicyConfig


@PreTrainedConfig.register_subclass("geoprop_diffusion")
@dataclass
class GeopropDiffusionConfig(DiffusionConfig):
    """LeRobot Diffusion Policy around a geoprop-fk encoder.

    Args:
        encoder: a name of ``geoprop_fk.nn.ENCODERS``: ``geoprop`` (Full), ``geoprop_base`` /
            ``geoprop_mot`` / ``geoprop_film``, ``no_proprio``, ``vanilla``, ``vanilla_raw``,
            ``heatmap``, ``rc_pe``.
        robot: robot spec name (``so101``, ``panda``) or YAML path; its joints (and optional
            ``lerobot:`` section) say how ``observation.state`` maps to joint angles. None: the
            robot named in the dataset's metadata (geoprop-fk's LeRobot writer stores it).
        camera: the camera the encoder sees (``observation.images.<camera>``; None: the first).
        camera_file: calibration (JSON/YAML camera file) of that camera's recorded images. None:
            the calibration stored in the dataset's metadata (geoprop-fk's LeRobot writer puts it
            there); one of the two is required.
        cameras: several cameras the encoder sees, in token order (``["front", "wrist"]``; ``["*"]``:
            every ``observation.images.*`` of the dataset); None: ``camera`` alone. Each camera's
            images go through the backbone (shared, or one per camera with LeRobot's
            ``use_separate_rgb_encoder_per_camera``) and give that camera's tokens from its own
            calibration. A wrist camera is declared by its calibration's mount (the link it sits
            on and ``T_link_cam``, as ``geoprop-fk calibrate handeye --eye-in-hand`` writes it):
            its extrinsics then follow FK of the state at every frame.
        camera_files: {camera: calibration file} for ``cameras`` (a camera missing here takes
            the dataset's metadata, as ``camera_file`` does).
        backbone_width: ResNet stem width (64 = standard ResNet, 16 = the CPU miniature).
        d_model: token width of the encoder.
        global_pool_level: the backbone level that LeRobot's ``spatial_softmax_num_keypoints``
            pool (-1: the last, as LeRobot's Diffusion Policy; 0: the stride-4 level).
        history, lookahead_steps, history_stride: GeoProp's look-ahead fit (frames, steps ahead,
            steps between fitted frames).
        state_hidden: hidden width of the Vanilla state MLP (None: d_model).
        state_names, action_names: the dataset's ``observation.state`` / ``action`` feature
            names; filled from the dataset when the policy is made and saved with it.
        relative_actions: predict the action chunk as offsets from the newest state s_t (as
            geoprop-fk's own Diffusion Policy does for joint targets: a demo moves the joints by a
            few percent of their range per step, which absolute targets leave almost nothing of in
            the normalised loss), clamped to the joint limits. Needs action names = state names.
            None: on exactly when they are equal (joint-target datasets). The processors still
            min-max the absolute actions as LeRobot does; the offsets live inside the model.
    """

    encoder: str = "geoprop"
    robot: str | None = None
    camera: str | None = None
    camera_file: str | None = None
    cameras: list[str] | None = None
    camera_files: dict[str, str] | None = None
    backbone_width: int = 16
    d_model: int = 64
    global_pool_level: int = -1
    history: int = 4
    lookahead_steps: int = 1
    history_stride: int = 1
    state_hidden: int | None = None
    state_names: list[str] | None = None
    action_names: list[str] | None = None
    relative_actions: bool | None = None

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,  # [0, 1]: the encoder normalises its own input
            "STATE": NormalizationMode.IDENTITY,  # dataset units: mapped to radians by name, then FK
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        from geoprop_fk.nn import ENCODERS

        if self.encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {self.encoder!r}; choose one of {sorted(ENCODERS)}")
        if self.pretrained_backbone_weights is not None:
            raise ValueError(
                f"pretrained_backbone_weights={self.pretrained_backbone_weights!r}: the geoprop encoders build "
                "their backbone from scratch here; leave it None"
            )
        for name in ("history", "lookahead_steps", "history_stride", "backbone_width", "d_model"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.cameras is not None:
            self.cameras = [str(c) for c in self.cameras]
            if (
                not self.cameras
                or len(set(self.cameras)) != len(self.cameras)
                or ("*" in self.cameras and len(self.cameras) > 1)
            ):
                raise ValueError(
                    f"cameras must name distinct cameras (or be ['*'] for all of them), got {self.cameras}"
                )
            if self.camera is not None and self.cameras != ["*"] and self.camera != self.cameras[0]:
                raise ValueError(f"camera={self.camera!r} must be the first of cameras={self.cameras} (or None)")

    # ------------------------------------------------------------------ geometry of the windows
    def policy_config(self) -> PolicyConfig:
        """The geoprop-fk PolicyConfig whose encoder options equal this config's (LeRobot's (H, W)
        ``resize_shape`` / ``crop_shape`` become our (W, H) ``image_size`` / ``crop_size``)."""

        def wh(hw: tuple[int, int] | None) -> tuple[int, int] | None:
            return None if hw is None else (int(hw[1]), int(hw[0]))

        same = "encoder robot backbone_width d_model global_pool_level history lookahead_steps history_stride"
        # several cameras: their names (["*"]: the dataset's, once the features are known)
        names = self.camera_names if self.cameras is not None else []
        return PolicyConfig(
            **{name: getattr(self, name) for name in (*same.split(), "state_hidden", "n_action_steps", "down_dims")},
            camera=names[0] if names else self.camera,
            cameras=tuple(names) if len(names) > 1 else None,
            separate_backbones=self.use_separate_rgb_encoder_per_camera,
            image_size=wh(self.resize_shape),
            crop_size=wh(self.crop_shape),
            backbone=self.vision_backbone,
            backbone_norm="group" if self.use_group_norm else "batch",
            spatial_softmax_keypoints=self.spatial_softmax_num_keypoints,  # LeRobot's own field (32)
            obs_horizon=self.n_obs_steps,
            action_horizon=self.horizon,
            action_dim=self.action_feature.shape[0] if self.action_feature is not None else None,
        )

    @property
    def state_frames(self) -> int:
        """Th, the state window: ``n_obs_steps`` plus the look-ahead fit's extra history."""
        return self.policy_config().state_frames

    @property
    def observation_delta_indices(self) -> list:
        """Every observation key gets ``state_frames`` frames (LeRobot has one window for all)."""
        return list(range(1 - self.state_frames, 1))

    @property
    def image_key(self) -> str:
        """``observation.images.<camera>`` of the (first) camera the encoder sees."""
        if self.cameras is not None and self.cameras != ["*"]:
            return f"{OBS_IMAGES}.{self.cameras[0]}"
        if self.camera is not None:
            return f"{OBS_IMAGES}.{self.camera}"
        if not self.image_features:
            raise ValueError("the policy has no image features (observation.images.<camera>)")
        return next(iter(self.image_features))

    @property
    def camera_name(self) -> str:
        return self.image_key.removeprefix(f"{OBS_IMAGES}.")

    @property
    def camera_names(self) -> list[str]:
        """The cameras the encoder sees, in token order (``cameras``, else ``camera`` / the first)."""
        if self.cameras is None:
            return [self.camera_name] if (self.camera is not None or self.image_features) else []
        if self.cameras == ["*"]:
            return [key.removeprefix(f"{OBS_IMAGES}.") for key in self.image_features]
        return list(self.cameras)

    @property
    def image_keys(self) -> list[str]:
        """``observation.images.<camera>`` of every camera the encoder sees."""
        return [f"{OBS_IMAGES}.{name}" for name in self.camera_names]

    def validate_features(self) -> None:
        """Check the features; cameras the encoder does not see leave ``input_features`` (LeRobot
        stacks every image feature, so an unused camera of another size, or one missing at
        ``select_action``, would refuse a policy that never reads it)."""
        if self.image_features:
            used = self.image_keys if self.cameras is not None else [self.image_key]
            for key in used:
                if key not in self.image_features:
                    raise ValueError(
                        f"camera {key.removeprefix(OBS_IMAGES + '.')!r}: no {key!r} among the images "
                        f"{sorted(self.image_features)}"
                    )
            self.input_features = {
                key: feature
                for key, feature in self.input_features.items()
                if key in used or key not in self.image_features
            }
        super().validate_features()
        if self.robot_state_feature is None:
            raise ValueError(
                f"the policy needs {OBS_STATE!r} among its input features, got {sorted(self.input_features)}"
            )
