"""``GeopropDiffusionPolicy``: LeRobot's DiffusionPolicy whose observation encoder is geoprop-fk's.

LeRobot's own pieces do the rest: ``DiffusionModel``'s conditional UNet, noise scheduler,
``compute_loss``, ``conditional_sample`` and ``generate_actions``, ``DiffusionPolicy``'s
``forward`` / ``select_action`` queues and ``PreTrainedPolicy``'s save/load. What changes:

- ``GeopropDiffusionModel._prepare_global_conditioning``: the UNet's global condition is
  ``encoder(images, q, valid, intrinsics).flat`` (B, F) of a geoprop-fk encoder, where q (B, Th, J)
  are the joint angles in radians that the dataset's ``observation.state`` (B, Th, S), in dataset
  units, maps to by feature name (the robot spec's ``lerobot:`` section), and the images are the
  last ``n_obs_steps`` frames of one camera (or of each of ``config.cameras``, each with its own
  calibration), resized and cropped by geoprop-fk's ``ImagePreprocessor`` (a random crop per
  sample in training shifts that sample's principal point).
- The state window is ``config.state_frames`` long (the look-ahead's history); LeRobot's
  ``observation.state`` of ``n_obs_steps`` frames is its tail, so LeRobot's checks hold.
- ``save_pretrained`` also writes ``camera.json`` (the calibration of the recorded images; with
  several cameras the first's, and ``camera_<name>.json`` for each) and, for a spec given as a
  file, ``robot.yaml``; ``from_pretrained`` reads them back.
"""

from __future__ import annotations

import shutil
import warnings
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.policies.diffusion.modeling_diffusion import (
    DiffusionConditionalUnet1d,
    DiffusionModel,
    DiffusionPolicy,
    _make_noise_scheduler,
)
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from torch import Tensor

from geoprop_fk.camera import Camera, CameraRig
from geoprop_fk.nn import build_encoder
from geoprop_fk.nn.encoder_base import StateVisionEncoder
from geoprop_fk.policy import (
    NormalisedOffsets,
    PolicyView,
    encoder_images_of_views,
    executed_actions,
    proprio_range,
    state_tail,
)

from .configuration_geoprop_diffusion import GeopropDiffusionConfig
from .state_map import BoundStateMap, dataset_camera, dataset_robot

#: Batch key of the full state window (B, Th, S) the encoder reads (``observation.state`` keeps To).
STATE_WINDOW = "observation.state_window"
#: Batch key of the window's validity (B, Th) bool (False: copies padding an episode's start).
STATE_VALID = "observation.state_valid"
CAMERA_FILE, ROBOT_FILE = "camera.json", "robot.yaml"


def camera_file_name(camera: str) -> str:
    """The file a saved several-camera policy keeps camera ``camera``'s calibration in."""
    return f"camera_{camera}.json"


class GeopropDiffusionModel(DiffusionModel):
    """LeRobot's DiffusionModel with a geoprop-fk encoder as its global conditioning.

    Args:
        config: the policy config (features set).
        camera: calibration of the recorded images of ``config.image_key``; with several cameras
            ``{camera: Camera}`` for each of ``config.camera_names``.
    """

    def __init__(self, config: GeopropDiffusionConfig, camera: Camera | Mapping[str, Camera]) -> None:
        torch.nn.Module.__init__(self)  # DiffusionModel.__init__ would build LeRobot's RGB encoder
        self.config = config
        ours = config.policy_config()
        cameras = {config.camera_name: camera} if isinstance(camera, Camera) else dict(camera)
        #: each camera as the encoder sees it, in token order
        self.views = {name: PolicyView(cam, ours.image_size, ours.crop_size) for name, cam in cameras.items()}
        nominal = {name: view.nominal_camera for name, view in self.views.items()}
        self.encoder: StateVisionEncoder = build_encoder(
            config.encoder,
            config.robot,
            self.nominal_camera if len(nominal) == 1 else nominal,
            ours.encoder_settings(),
            **ours.encoder_options(),
        )
        #: Th, the state frames per sample (the dataset's window: config.observation_delta_indices)
        self.state_frames = self.encoder.state_frames_needed(config.n_obs_steps)
        if self.state_frames != config.state_frames:
            raise ValueError(
                f"encoder {config.encoder!r} reads {self.state_frames} state frames but config.state_frames "
                f"is {config.state_frames}"
            )
        names = config.state_names
        if names is None:
            raise ValueError(
                "the dataset's observation.state has no feature names (meta/info.json, features.observation.state."
                "names), and they say which value is which joint: give them with --policy.state_names='[...]' "
                f"(state_names in Python), in the order of the state vector{_spec_names_hint(config.robot)}"
            )
        if config.robot is None and self.encoder.uses_state:
            from geoprop_fk.kinematics import available_specs

            raise ValueError(
                f"encoder {config.encoder!r} needs a robot spec: give --policy.robot=<name or YAML path> (robot in "
                f"Python); shipped specs: {available_specs()} (a LeRobot dataset's meta.robot_type, e.g. "
                "so101_follower, names the robot but not a spec)"
            )
        self.state_map = BoundStateMap(config.robot, names) if config.robot is not None else None
        self.unet = DiffusionConditionalUnet1d(config, global_cond_dim=self.encoder.flat_dim(config.n_obs_steps))
        if config.compile_model:
            self.unet = torch.compile(self.unet, mode=config.compile_mode)
        self.noise_scheduler = _make_noise_scheduler(
            config.noise_scheduler_type,
            num_train_timesteps=config.num_train_timesteps,
            beta_start=config.beta_start,
            beta_end=config.beta_end,
            beta_schedule=config.beta_schedule,
            clip_sample=config.clip_sample,
            clip_sample_range=config.clip_sample_range,
            prediction_type=config.prediction_type,
        )
        self.num_inference_steps = config.num_inference_steps or self.noise_scheduler.config.num_train_timesteps

    @property
    def view(self) -> PolicyView:
        """The (first) camera as the encoder sees it."""
        return next(iter(self.views.values()))

    @property
    def camera(self) -> Camera:
        """The calibration of the recorded images (the first camera's with several)."""
        return self.view.camera

    @property
    def cameras(self) -> CameraRig:
        """The calibrations of every camera's recorded images, in token order."""
        return CameraRig({name: view.camera for name, view in self.views.items()})

    @property
    def nominal_camera(self) -> Camera:
        """The camera of the encoder's centre-cropped input (the first's with several)."""
        return self.view.nominal_camera

    def joint_angles(self, state: Tensor) -> Tensor:
        """Dataset-unit states (..., S) -> joint angles (..., J) in radians, the spec's order."""
        assert self.state_map is not None
        return self.state_map.to_robot(state.float())

    def global_condition(self, batch: dict[str, Tensor], camera: Camera | Mapping[str, Camera] | None = None) -> Tensor:
        """The UNet's condition (B, F).

        Args:
            batch: ``observation.images.<camera>`` (B, T, 3, H, W) in [0, 1] (T >= To) of each
                camera the encoder sees, else ``observation.images`` (B, T, n_cams, 3, H, W)
                (LeRobot's stack of all cameras), ``observation.state_window`` (B, Th, S) in
                dataset units (else ``observation.state``), optional ``observation.state_valid``
                (B, Th) bool.
            camera: a calibration of the recorded images to use instead of the trained one
                (drift); with several cameras a Camera replaces the one of its name, a mapping
                those it names.
        """
        cfg = self.config
        train = self.training and cfg.crop_is_random

        def frames_of(name: str) -> Tensor:
            key = f"{OBS_IMAGES}.{name}"
            if key in batch:
                return batch[key]
            if OBS_IMAGES in batch:  # LeRobot's stack of every camera (B, T, n_cams, 3, H, W)
                return batch[OBS_IMAGES][:, :, list(cfg.image_features).index(key)]
            raise ValueError(f"the batch has no images {key!r} (keys: {sorted(batch)})")

        images, kwargs = encoder_images_of_views(self.views, frames_of, cfg.n_obs_steps, train, camera)
        if self.encoder.uses_state:
            kwargs["q"] = self.joint_angles(
                state_tail(batch.get(STATE_WINDOW, batch[OBS_STATE]), self.state_frames, "state")
            )
            if STATE_VALID in batch:
                kwargs["valid"] = batch[STATE_VALID][:, -self.state_frames :]
        return self.encoder(images, **kwargs).flat

    def _prepare_global_conditioning(self, batch: dict[str, Tensor]) -> Tensor:
        return self.global_condition(batch)


class GeopropDiffusionPolicy(DiffusionPolicy):
    """LeRobot's Diffusion Policy with a geoprop-fk observation encoder (see the module docstring).

    Args:
        config: the policy config.
        dataset_meta: LeRobotDatasetMetadata (``make_policy`` passes it): the feature names of
            ``observation.state`` / ``action``, the calibration if the dataset stores one, and the
            states for the proprio statistics.
        dataset_stats: unused (LeRobot's processors normalise the actions).
    """

    config_class = GeopropDiffusionConfig
    name = "geoprop_diffusion"

    def __init__(
        self,
        config: GeopropDiffusionConfig,
        dataset_meta: Any = None,
        dataset_stats: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self.config = config
        if dataset_meta is not None:
            _fill_names(config, dataset_meta)
            config.robot = config.robot or dataset_robot(dataset_meta)
        if config.relative_actions is None:
            config.relative_actions = config.state_names is not None and config.state_names == config.action_names
        if config.relative_actions and (config.state_names is None or config.state_names != config.action_names):
            raise ValueError(
                f"relative_actions needs the action names to equal the state names, got actions "
                f"{config.action_names} and states {config.state_names}"
            )
        camera = _policy_cameras(config, dataset_meta)
        self._queues: dict[str, deque] | None = None
        self._observed = 0
        self.diffusion = GeopropDiffusionModel(config, camera)
        self.relative = NormalisedOffsets(config.action_feature.shape[0])
        if dataset_meta is not None:
            self._fit_statistics(
                dataset_columns(dataset_meta), dataset_stats if dataset_stats is not None else dataset_meta.stats
            )
        self.reset()

    def _fit_statistics(self, columns: dict[str, np.ndarray], stats: dict[str, Any]) -> None:
        """The proprio range and the relative actions' statistics from the dataset's frames."""
        model = self.diffusion
        robot = model.encoder.robot
        q = model.joint_angles(torch.from_numpy(columns[OBS_STATE])) if model.state_map is not None else None
        if model.encoder.uses_state and robot is not None and q is not None:
            with torch.no_grad():
                model.encoder.set_state_normalisation(*proprio_range(robot.proprio(q.to(robot.position_limits.device))))
        if not self.config.relative_actions:
            return
        low, high = (np.asarray(stats[ACTION][k], dtype=np.float32).reshape(-1) for k in ("min", "max"))
        self.relative.fit(
            columns[OBS_STATE], columns[ACTION], columns["episode_index"], self.config.action_delta_indices, low, high
        )
        if robot is not None and model.state_map is not None and len(robot.joint_names) == len(low):
            limits = robot.position_limits.detach().double().cpu()  # (J, 2) radians
            self.relative.set_limits(torch.as_tensor(model.state_map.from_robot(limits.T)).float())

    @property
    def encoder(self) -> StateVisionEncoder:
        return self.diffusion.encoder

    @property
    def camera(self) -> Camera:
        """The calibration of the recorded images (the first camera's with several)."""
        return self.diffusion.camera

    @property
    def cameras(self) -> CameraRig:
        """The calibrations of every camera the encoder sees, in token order."""
        return self.diffusion.cameras

    # ------------------------------------------------------------------ training
    def _windows(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Split the long state window off ``observation.state`` (which keeps the last To frames)."""
        batch = dict(batch)
        window = batch[OBS_STATE]
        if window.dim() == 2:  # (B, S): a single frame
            window = window[:, None]
        batch[STATE_WINDOW] = window
        batch[OBS_STATE] = window[:, -self.config.n_obs_steps :]
        pad = batch.get(f"{OBS_STATE}_is_pad")
        if pad is not None and STATE_VALID not in batch:
            batch[STATE_VALID] = ~pad.bool()
        for key in self.config.image_features:
            if key in batch and batch[key].dim() == 5:
                batch[key] = batch[key][:, -self.config.n_obs_steps :]
        return batch

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, None]:
        batch = self._windows(batch)
        if self.config.relative_actions:
            batch[ACTION] = self.relative.to_offsets(batch[ACTION], batch[OBS_STATE][:, -1])
        return super().forward(batch)

    # ------------------------------------------------------------------ inference
    def reset(self) -> None:
        """Clear the queues (call on env.reset()); the state queue holds ``state_frames`` frames."""
        super().reset()
        assert self._queues is not None
        self._queues[OBS_STATE] = deque(maxlen=self.diffusion.state_frames)
        self._observed = 0

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """The executed actions (B, n_action_steps, action_dim), normalised, from the queues."""
        assert self._queues is not None
        window = {k: torch.stack(list(self._queues[k]), dim=1) for k in batch if k in self._queues}
        th = self.diffusion.state_frames
        valid = torch.arange(th, device=window[OBS_STATE].device) >= th - min(self._observed, th)
        window[STATE_VALID] = valid.expand(window[OBS_STATE].shape[0], th)
        chunk = self.predict_window_chunk(window, noise=noise)
        return executed_actions(chunk, self.config.n_obs_steps, self.config.n_action_steps)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise: Tensor | None = None) -> Tensor:
        """LeRobot's select_action (observation/action queues); counts the real frames seen."""
        self._observed += 1
        return super().select_action(batch, noise=noise)

    @torch.no_grad()
    def predict_window_chunk(
        self,
        batch: dict[str, Tensor],
        noise: Tensor | None = None,
        camera: Camera | Mapping[str, Camera] | None = None,
    ) -> Tensor:
        """The whole chunk (B, horizon, action_dim), normalised, from an explicit window (no queues).

        Args:
            batch: ``observation.images.<camera>`` (B, To.., 3, H, W) in [0, 1] (the policy's cameras
                only), ``observation.state``
                (B, Th, S) in dataset units, optional ``observation.state_valid`` (B, Th) bool.
            noise: the initial sample (B, horizon, action_dim) (None: drawn).
            camera: a calibration of the recorded images to use instead of the trained one.
        """
        batch = self._windows(batch)
        cond = self.diffusion.global_condition(batch, camera=camera)
        chunk = self.diffusion.conditional_sample(cond.shape[0], global_cond=cond, noise=noise)
        if not self.config.relative_actions:  # else the offsets -> normalised absolute actions
            return chunk
        return self.relative.from_offsets(chunk, batch[OBS_STATE][:, -1])

    # ------------------------------------------------------------------ save / load
    def _save_pretrained(self, save_directory: Path) -> None:
        super()._save_pretrained(save_directory)
        self.camera.save(Path(save_directory) / CAMERA_FILE)
        if len(self.cameras) > 1:
            for name, cam in self.cameras.items():
                cam.save(Path(save_directory) / camera_file_name(name))
        robot = self.config.robot
        if robot is not None and Path(robot).suffix in (".yaml", ".yml") and Path(robot).is_file():
            shutil.copyfile(robot, Path(save_directory) / ROBOT_FILE)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, config: Any = None, **kwargs: Any) -> Any:
        """LeRobot's from_pretrained; the camera (and robot spec file) saved beside the weights win."""
        from lerobot.configs.policies import PreTrainedConfig

        src = Path(pretrained_name_or_path)
        if config is None:
            config = PreTrainedConfig.from_pretrained(pretrained_name_or_path)
        if (src / CAMERA_FILE).is_file():
            config.camera_file = str(src / CAMERA_FILE)
        saved = {name: src / camera_file_name(name) for name in (config.camera_names if config.cameras else [])}
        if saved and all(path.is_file() for path in saved.values()):
            config.camera_files = {name: str(path) for name, path in saved.items()}
        if (src / ROBOT_FILE).is_file():
            config.robot = str(src / ROBOT_FILE)
        kwargs.setdefault("strict", True)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)


def _spec_names_hint(robot: str | None) -> str:
    """``"; the spec so101 expects [...]"`` (its LeRobot feature names, else its joints), or ""."""
    if robot is None:
        return ""
    try:
        from geoprop_fk.kinematics import load_spec

        spec = load_spec(robot)
    except Exception:  # the spec's own error comes later, where it is built
        return ""
    names = [f.name for f in spec.lerobot] if spec.lerobot else list(spec.joint_names or [])
    return f"; the spec {spec.name!r} expects {names}" if names else ""


def _fill_names(config: GeopropDiffusionConfig, meta: Any) -> None:
    """Set ``config.state_names`` / ``action_names`` from the dataset; refuse a different dataset."""
    for key, attr in ((OBS_STATE, "state_names"), (ACTION, "action_names")):
        names = meta.features.get(key, {}).get("names")
        if isinstance(names, dict):  # LeRobot sometimes nests them: {"motors": [...]}
            names = next(iter(names.values()))
        if names is None:
            continue
        names = [str(n) for n in names]
        saved = getattr(config, attr)
        if saved is not None and list(saved) != names:
            raise ValueError(f"the dataset's {key} names {names} differ from the policy's {attr} {list(saved)}")
        setattr(config, attr, names)


def camera_file_of(config: GeopropDiffusionConfig) -> dict[str, str]:
    """{camera: calibration file} the config gives: ``camera_files``, and ``camera_file`` for the
    first camera when ``camera_files`` does not name it (with one camera or several)."""
    given = config.camera_files or {}
    if not isinstance(given, Mapping) or not all(isinstance(v, (str, Path)) for v in given.values()):
        raise ValueError(
            f"camera_files must map camera names to calibration files ({{front: front.json, wrist: wrist.json}}), "
            f"got {config.camera_files!r}"
        )
    files = {str(name): str(path) for name, path in given.items()}
    if config.camera_file is not None:
        if not isinstance(config.camera_file, (str, Path)):
            raise ValueError(f"camera_file must be the path of one camera file, got {config.camera_file!r}")
        files.setdefault(config.camera_names[0], str(config.camera_file))
    return files


def _policy_cameras(config: GeopropDiffusionConfig, meta: Any) -> Camera | dict[str, Camera]:
    """The calibration of the camera the encoder sees, or {camera: calibration} of several, each
    for its recorded images' size (one of the same aspect ratio is rescaled with a warning)."""
    files = camera_file_of(config)
    names = config.camera_names
    unknown = sorted(set(files) - set(names))
    if unknown:
        raise ValueError(
            f"camera_files names cameras {unknown} that the policy does not see ({names}); the policy's cameras "
            "are set by cameras=[...] (or camera= for one)"
        )
    cameras = {}
    for name in names:
        cam = Camera.from_file(files[name]) if name in files else _dataset_calibration(name, meta, len(names) > 1)
        if name in files and cam.name not in (name, "camera") and cam.name in names:
            warnings.warn(
                f"camera_files gives camera {name!r} the file {files[name]}, which calibrates camera {cam.name!r}: "
                "swapped files?",
                stacklevel=3,
            )
        cameras[name] = _for_image_size(config, name, cam)
    return cameras[names[0]] if config.cameras is None else cameras


def _for_image_size(config: GeopropDiffusionConfig, name: str, cam: Camera) -> Camera:
    """``cam`` for the (W, H) of ``observation.images.<name>``: as it is, rescaled when it is the
    same image at another resolution (a warning), refused otherwise."""
    feature = config.image_features.get(f"{OBS_IMAGES}.{name}")
    if feature is None or len(feature.shape) != 3:
        return cam
    height, width = int(feature.shape[1]), int(feature.shape[2])
    if cam.size == (width, height):
        return cam
    if abs(cam.width * height - cam.height * width) <= max(cam.width, cam.height, width, height):
        warnings.warn(
            f"camera {name!r}: the calibration is for {cam.width}x{cam.height} images, the dataset's are "
            f"{width}x{height}; rescaling K to them (the same camera at another resolution)",
            stacklevel=3,
        )
        return cam.resized(width, height)
    raise ValueError(
        f"camera {name!r}: the calibration is for {cam.width}x{cam.height} images but the dataset's "
        f"observation.images.{name} are {width}x{height} (another aspect ratio: another camera or a crop); "
        "calibrate the camera at the recorded resolution"
    )


def _dataset_calibration(camera: str, meta: Any, several: bool) -> Camera:
    found = dataset_camera(meta, camera) if meta is not None else None
    if found is None:
        option = (
            f"--policy.camera_files='{{{camera}: path/to/{camera}.json, ...}}'"
            if several
            else f"--policy.camera_file=path/to/{camera}.json"
        )
        raise ValueError(
            f"no calibration for camera {camera!r} (the dataset's metadata stores none): give its camera file with "
            f"{option} (camera_file / camera_files in Python). Make one with `geoprop-fk calibrate intrinsics` and "
            "then `calibrate handeye` (a camera on the gripper: `calibrate handeye --eye-in-hand`, which writes "
            "its mount)"
        )
    return found


def dataset_columns(meta: Any) -> dict[str, np.ndarray]:
    """``observation.state``, ``action`` (N, *) float32 and ``episode_index`` (N,) of every frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    keys = [k for k in (OBS_STATE, ACTION, "episode_index") if k in meta.features]
    table = LeRobotDataset(meta.repo_id, root=meta.root).hf_dataset.with_format("numpy", columns=keys)
    return {k: np.asarray(table[k]) for k in keys}
