"""``DiffusionPolicy``: Diffusion Policy (Chi et al., 2023) around any geoprop-fk encoder.

- Observation: a window of ``obs_horizon`` images of one camera (or of each of several,
  ``config.cameras``, e.g. front + wrist) and ``state_frames`` state frames
  (the look-ahead needs more history than the images), exactly as :class:`DemoWindowDataset`
  yields it, so a dataset sample or an env observation goes in as it is (uint8 HWC images;
  conversion, resize, crop and normalisation happen here).
- State: ``joint`` mode feeds joint states ``qpos`` (B, Th, J) through the robot's FK;
  ``cartesian`` mode feeds ``ee_pos`` (B, Th, A, 3) with ``ee_quat_wxyz`` and ``gripper`` as
  the proprio vector. The proprio vector of the state MLPs is min-max normalised with the
  dataset statistics (stored in the encoder's buffers).
- Actions: min-max normalised to [-1, 1]; a ConditionalUnet1D predicts the noise of a chunk of
  ``action_horizon`` actions that starts at t - To + 1 (DP's alignment); DDPM noise in training,
  DDIM sampling at inference (diffusers' schedulers).
- ``save_pretrained(dir)`` / ``DiffusionPolicy.from_pretrained(dir)``: config.json,
  model.safetensors (normalisation statistics included), camera.json (the calibration of the
  recorded images; with several cameras the first, and cameras.json all of them) and robot.yaml
  (the robot spec) - loadable without the training code.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from ..camera import Camera, CameraRig
from ..data.layout import image_key
from ..exceptions import GeoPropError
from ..kinematics.robot import as_robot_model
from ..nn import build_encoder
from ..nn.backbones import ChannelsLastMaxPool2d
from ..nn.encoder_base import StateVisionEncoder, as_camera_rig
from .actions import clamp_to_limits, executed_actions
from .config import PolicyConfig
from .control import ActionQueue, ObservationHistory, stack_windows
from .ddim import DDIMUpdate
from .observation import PolicyView, cartesian_proprio, encoder_images_of_views, state_tail
from .unet1d import ConditionalUnet1D

if TYPE_CHECKING:
    from ..data.dataset import DemoWindowDataset

CONFIG_FILE, WEIGHTS_FILE, CAMERA_FILE, ROBOT_FILE, STATS_FILE, RIG_FILE = (
    "config.json",
    "model.safetensors",
    "camera.json",
    "robot.yaml",
    "stats.json",
    "cameras.json",
)
#: Action dimensions whose dataset range is below twice this are centred, not scaled up.
_MIN_ACTION_HALF_RANGE = 1e-4
#: Optional batch entry: per-sample camera extrinsics T_cam_world (B, 4, 4) of the images (of the
#: first camera with several), passed to the encoder's ``extrinsics`` (the training loop's
#: extrinsic-drift augmentation).
EXTRINSICS_KEY = "T_cam_world"


def _policy_rig(config: PolicyConfig, camera: Camera | CameraRig | Mapping[str, Camera]) -> CameraRig:
    """The cameras of a policy, named and ordered as its config says."""
    if isinstance(camera, Camera) and not config.cameras:
        return CameraRig({config.camera or camera.name: camera})
    rig = as_camera_rig(camera)
    names = config.camera_names or tuple(rig)
    missing = [n for n in names if n not in rig]
    if missing or len(rig) != len(names):
        raise GeoPropError(f"the policy sees cameras {list(names)} but was given calibrations of {list(rig)}")
    return CameraRig({n: rig[n] for n in names})


def _readable_as_umask_allows(path: Path) -> None:
    """Give ``path`` the mode a plain file write gets (0644 under umask 022): safetensors 0.8
    writes its file 0600, so a policy folder shared with another user or container would not load."""
    umask = os.umask(0)
    os.umask(umask)
    path.chmod(0o666 & ~umask)


class DiffusionPolicy(nn.Module):
    """Diffusion Policy with a geoprop-fk encoder.

    Args:
        config: the policy's :class:`PolicyConfig` (``action_dim`` set).
        camera: calibration of the recorded images (the policy resizes/crops and adapts it); with
            ``config.cameras``, a CameraRig or mapping name -> Camera holding each of them.
        action_stats: {"min": (action_dim,), "max": (action_dim,)} from the dataset.
        proprio_stats: {"min": (A*8,), "max": (A*8,)} of the proprio vector, or None.
        robot: robot spec name/path for ``joint`` mode (default ``config.robot``).
    """

    def __init__(
        self,
        config: PolicyConfig,
        camera: Camera | CameraRig | Mapping[str, Camera],
        action_stats: Mapping[str, Any] | None = None,
        proprio_stats: Mapping[str, Any] | None = None,
        robot: str | Path | None = None,
    ) -> None:
        super().__init__()
        from diffusers import DDIMScheduler, DDPMScheduler

        if config.action_dim is None or config.action_dim < 1:
            raise GeoPropError(f"config.action_dim must be set from the dataset, got {config.action_dim}")
        self.config = config
        #: each camera as the encoder sees it, in token order
        self.views = {
            name: PolicyView(cam, config.image_size, config.crop_size)
            for name, cam in _policy_rig(config, camera).items()
        }
        self.robot_source = robot if robot is not None else config.robot
        if config.state_mode == "joint" and self.robot_source is None:
            raise GeoPropError("state_mode='joint' needs a robot spec (config.robot or robot=...)")
        self.encoder: StateVisionEncoder = build_encoder(
            config.encoder,
            self.robot_source if config.state_mode == "joint" else None,
            self.nominal_camera if len(self.views) == 1 else {n: v.nominal_camera for n, v in self.views.items()},
            config.encoder_settings(),
            **config.encoder_options(),
        )
        self.unet = ConditionalUnet1D(
            config.action_dim,
            self.encoder.flat_dim(config.obs_horizon),
            diffusion_step_embed_dim=config.diffusion_step_embed_dim,
            down_dims=config.down_dims,
            kernel_size=config.kernel_size,
            cond_predict_scale=config.cond_predict_scale,
        )
        schedule = {
            "num_train_timesteps": config.num_train_timesteps,
            "beta_schedule": config.beta_schedule,
            "clip_sample": True,
            "prediction_type": config.prediction_type,
        }
        self.noise_scheduler = DDPMScheduler(**schedule)
        self.sampler = DDIMScheduler(**schedule, set_alpha_to_one=True, steps_offset=0)
        self._ddim_updates: dict[int, DDIMUpdate] | None = None  # set by optimize_for_inference
        self._compiled_denoise: Any = None  # optimize_for_inference(compile_step=True): torch.compile(_denoise)
        self.register_buffer("action_centre", torch.zeros(config.action_dim))
        self.register_buffer("action_half_range", torch.ones(config.action_dim))
        if action_stats is not None:
            self.set_action_stats(action_stats)
        if proprio_stats is not None:
            self.encoder.set_state_normalisation(proprio_stats["min"], proprio_stats["max"])
        #: (action_dim, 2) joint position limits the relative-action targets are clamped to
        self.action_limits = torch.full((config.action_dim, 2), float("inf")) * torch.tensor([-1.0, 1.0])
        if config.uses_relative_actions:
            robot = self.encoder.robot if self.encoder.robot is not None else as_robot_model(self.robot_source)
            if robot.num_joints == config.action_dim:  # else action_reference names the mismatch
                self.action_limits = robot.position_limits.detach().to("cpu", torch.float32).clone()
        self._history: ObservationHistory | None = None
        self._actions = ActionQueue()

    # ------------------------------------------------------------------ cameras, sizes and keys
    @property
    def view(self) -> PolicyView:
        """The (first) camera as the encoder sees it."""
        return next(iter(self.views.values()))

    @property
    def camera(self) -> Camera:
        """The calibration of the recorded images (raw size; with several cameras the first's)."""
        return self.view.camera

    @property
    def cameras(self) -> CameraRig:
        """The calibrations of every camera's recorded images, in token order."""
        return CameraRig({name: view.camera for name, view in self.views.items()})

    @property
    def nominal_camera(self) -> Camera:
        """The camera of the policy's centre-cropped input (the first's with several)."""
        return self.view.nominal_camera

    @property
    def state_frames(self) -> int:
        """Th, the state window: To plus the look-ahead fit's extra history (the built encoder's
        count, equal to :attr:`PolicyConfig.state_frames` but without re-deriving it every step)."""
        return self.encoder.state_frames_needed(self.config.obs_horizon)

    @property
    def image_key(self) -> str:
        """The frame key of the (first) camera's images."""
        return self.image_keys[0]

    @property
    def image_keys(self) -> list[str]:
        """The frame keys of every camera's images (``img_<camera>``), in token order."""
        return [image_key(name) for name in self.views]

    @property
    def observation_keys(self) -> list[str]:
        cfg = self.config
        state = ["qpos"] if cfg.state_mode == "joint" else [cfg.ee_position_key, "ee_quat_wxyz", "gripper"]
        return [*self.image_keys, *state]

    def demo_windows(self, source: Any, episode_indices: list[int] | None = None) -> DemoWindowDataset:
        """The training windows of a demonstration store (zarr path, LeRobotDataset folder or an
        opened store) as this policy reads them: its horizons, state window and observation keys."""
        from ..data.dataset import DemoWindowDataset

        return DemoWindowDataset(
            source,
            obs_horizon=self.config.obs_horizon,
            action_horizon=self.config.action_horizon,
            obs_keys=self.observation_keys,
            state_frames=self.state_frames,
            episode_indices=episode_indices,
        )

    def set_action_stats(self, stats: Mapping[str, Any]) -> None:
        low = torch.as_tensor(np.asarray(stats["min"], dtype=np.float32)).reshape(-1)
        high = torch.as_tensor(np.asarray(stats["max"], dtype=np.float32)).reshape(-1)
        if low.numel() != self.config.action_dim or high.numel() != self.config.action_dim:
            raise GeoPropError(
                f"action statistics have {low.numel()} values but the policy's actions have {self.config.action_dim}"
            )
        with torch.no_grad():
            self.action_centre.copy_((low + high) / 2)
            self.action_half_range.copy_(((high - low) / 2).clamp_min(_MIN_ACTION_HALF_RANGE))

    def action_reference(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """What the predicted actions are relative to: the newest joint state q_t (B, 1,
        action_dim) with ``relative_actions``, else zeros (B, 1, action_dim)."""
        device = self.action_centre.device
        if not self.config.uses_relative_actions:
            n = len(next(iter(batch.values())))
            return torch.zeros(n, 1, self.config.action_dim, device=device)
        if "qpos" not in batch:
            raise GeoPropError(f"relative actions need 'qpos' in the batch (keys: {sorted(batch)})")
        q_t = torch.as_tensor(batch["qpos"])[:, -1].to(device=device, dtype=torch.float32)
        if q_t.shape[-1] != self.config.action_dim:
            raise GeoPropError(
                f"relative actions need one action per joint: 'qpos' has {q_t.shape[-1]} values, "
                f"the actions {self.config.action_dim}"
            )
        return q_t[:, None]

    def normalise_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return (actions - self.action_centre) / self.action_half_range

    def unnormalise_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return actions * self.action_half_range + self.action_centre

    # ------------------------------------------------------------------ observation encoding
    def encoder_inputs(
        self,
        batch: Mapping[str, torch.Tensor],
        train: bool,
        camera: Camera | Mapping[str, Camera] | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """A batch of windows -> (images (B, To, 3, h, w), keyword arguments of the encoder).

        ``camera``: a calibration of the recorded images to use instead of the trained one (a
        drifted camera at evaluation time; the rendered images stay the same); with several
        cameras, a Camera replaces the one of its name and a mapping those it names. A batch
        entry ``T_cam_world`` (B, 4, 4) gives each sample its own extrinsics (:data:`EXTRINSICS_KEY`;
        the first camera's with several). With several cameras, the images and the encoder's
        ``camera`` and ``intrinsics`` are mappings camera name -> value.
        """
        cfg = self.config
        device = self.action_centre.device

        def frames_of(name: str) -> torch.Tensor:
            key = image_key(name)
            if key not in batch:
                raise GeoPropError(f"the batch has no images {key!r} (keys: {sorted(batch)})")
            return batch[key]

        images, kwargs = encoder_images_of_views(
            self.views, frames_of, cfg.obs_horizon, train, camera, generator, device
        )
        th = self.state_frames

        def state(name: str) -> torch.Tensor:
            if name not in batch:
                raise GeoPropError(
                    f"the batch lacks {name!r} for state_mode={cfg.state_mode!r} (keys: {sorted(batch)})"
                )
            hint = f" (DemoWindowDataset(state_frames={th}))"
            return state_tail(batch[name], th, name, hint).to(device)

        if EXTRINSICS_KEY in batch:  # per-sample T_cam_world (B, 4, 4), e.g. train-time extrinsic drifts
            T = torch.as_tensor(batch[EXTRINSICS_KEY])  # the encoder keeps them beside the camera
            kwargs["extrinsics"] = T if len(self.views) == 1 else {next(iter(self.views)): T}
        if "valid" in batch:
            kwargs["valid"] = torch.as_tensor(batch["valid"])[:, -th:].to(device)
        if self.encoder.uses_state:
            if cfg.state_mode == "joint":
                kwargs["q"] = state("qpos")
            else:
                pos, quat, grip = state(cfg.ee_position_key), state("ee_quat_wxyz"), state("gripper")
                kwargs["proprio"] = cartesian_proprio(pos, quat, grip, batch_dims=2)
                kwargs["ee_positions"] = kwargs["proprio"][..., :3]
        return images, kwargs

    def condition(
        self,
        batch: Mapping[str, torch.Tensor],
        train: bool,
        camera: Camera | Mapping[str, Camera] | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """The UNet's global condition (B, F)."""
        images, kwargs = self.encoder_inputs(batch, train, camera, generator)
        return self.encoder(images, **kwargs).flat

    # ------------------------------------------------------------------ training
    def compute_loss(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """DDPM noise-prediction loss of a batch of windows (``action`` (B, Ta, action_dim))."""
        actions = torch.as_tensor(batch["action"]).to(self.action_centre)
        if actions.shape[1:] != (self.config.action_horizon, self.config.action_dim):
            raise GeoPropError(
                f"actions must be (B, Ta={self.config.action_horizon}, {self.config.action_dim}), got {tuple(actions.shape)}"
            )
        cond = self.condition(batch, train=True, generator=generator)
        target = self.normalise_actions(actions - self.action_reference(batch))
        # noise drawn on the CPU (the step generators are CPU generators), the same on every device
        noise = torch.randn(target.shape, generator=generator, dtype=target.dtype).to(target.device)
        steps = torch.randint(
            0, self.noise_scheduler.config.num_train_timesteps, (target.shape[0],), generator=generator
        ).to(target.device)
        noisy = self.noise_scheduler.add_noise(target, noise, steps)
        pred = self.unet(noisy, steps, cond.to(noisy.dtype) if cond.dtype != noisy.dtype else cond)
        goal = noise if self.config.prediction_type == "epsilon" else target
        return torch.nn.functional.mse_loss(pred.float(), goal)

    def forward(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """The training loss (:meth:`compute_loss`), as ``forward`` so DDP wrappers sync gradients."""
        return self.compute_loss(batch, generator)

    # ------------------------------------------------------------------ inference
    def optimize_for_inference(self, compile_unet: bool = False, compile_step: bool = False) -> DiffusionPolicy:
        """Make batch-1 sampling faster on CPU; for a policy that only acts from now on.

        Puts the policy in eval mode, runs the UNet's convolutions as unfold + matmul
        (:meth:`ConditionalUnet1D.convs_as_matmul`; the same weights, actions equal to about
        1e-6), the ResNet stem's max-pool in channels-last order (exactly the same values;
        :class:`~geoprop_fk.nn.backbones.ChannelsLastMaxPool2d`) and the DDIM updates with
        precomputed coefficients (:class:`~geoprop_fk.policy.ddim.DDIMUpdate`). ``compile_unet`` also
        compiles the UNet's forward with ``torch.compile`` (inductor, static shapes: the first
        call at each new batch size compiles, about a minute with a cold cache; needs a C++
        compiler). ``compile_step`` instead compiles the control step: the encoder's ``encode``
        (backbone, projection, FiLM, fusion, tokens; the FK before it stays eager) and the whole
        DDIM chain (every UNet call and update of one chunk) as one graph, so one guard check per
        chunk instead of one per step and fusion across steps. It compiles again for each new
        batch size, number of DDIM steps or camera object passed per call: about 3 minutes with
        a cold inductor cache on the 2-core CPU, 15-50 s once cached. Weights,
        ``save_pretrained`` and the config are unchanged. The speed-ups are measured by
        ``benchmarks/policy.py --sections latency unet kernels``. Returns self.
        """
        self.eval()
        self._ddim_updates = {}  # DDIMUpdate per num_inference_steps, built at first use
        self.unet.convs_as_matmul(True)
        for module in self.modules():
            if isinstance(module, ChannelsLastMaxPool2d):
                module.channels_last = True
        if compile_step:
            if self.encoder.uses_camera:  # cache the projection constants as floats now, so that the
                # compiled encode finds them cached rather than breaking its graph at Tensor.item()
                for cam in self.encoder.cameras.values():
                    self.encoder.projecting_camera(cam).projection_constants(torch.float32, self.action_centre.device)
            self.encoder.encode = torch.compile(self.encoder.encode, dynamic=False)
            self._compiled_denoise = torch.compile(self._denoise, dynamic=False)
        elif compile_unet:
            self.unet.forward = torch.compile(self.unet.forward, dynamic=False)
        return self

    def _denoise(self, x: torch.Tensor, film: list[torch.Tensor], update: DDIMUpdate) -> torch.Tensor:
        """The DDIM chain from ``x`` (B, Ta, action_dim): UNet call k with ``film[i][k]``, then
        ``update(k, ...)``, for every step of ``update``."""
        for k in range(len(update.coefficients)):
            x = update(k, self.unet(x, None, None, film=[f[k] for f in film]), x)
        return x

    @torch.no_grad()
    def predict_action(
        self,
        batch: Mapping[str, torch.Tensor],
        camera: Camera | Mapping[str, Camera] | None = None,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Sample an action chunk (B, Ta, action_dim) in the dataset's units (DDIM, eta = 0).

        ``noise``: the initial sample (B, Ta, action_dim); with it the result of each sample is
        independent of the others in the batch (drawn from ``generator`` otherwise).
        """
        cond = self.condition(batch, train=False, camera=camera)
        shape = (cond.shape[0], self.config.action_horizon, self.config.action_dim)
        if noise is not None:
            if tuple(noise.shape) != shape:
                raise GeoPropError(f"noise must be {shape}, got {tuple(noise.shape)}")
            x = noise.to(device=cond.device, dtype=torch.float32)
        else:
            x = torch.randn(shape, generator=generator).to(cond.device)
        steps = self.config.num_inference_steps
        self.sampler.set_timesteps(steps)
        # the conditioning of every step at once (one matmul per block, not one per block and step)
        film = self.unet.film_terms(self.sampler.timesteps, cond)
        if self._ddim_updates is not None:  # optimize_for_inference: the same updates, coefficients kept
            update = self._ddim_updates.get(steps)
            if update is None:
                update = self._ddim_updates[steps] = DDIMUpdate(self.sampler)
            x = (self._compiled_denoise or self._denoise)(x, film, update)
        else:
            for k, t in enumerate(self.sampler.timesteps):
                out = self.unet(x, None, None, film=[f[k] for f in film])
                x = self.sampler.step(out, t, x, generator=generator).prev_sample
        actions = self.unnormalise_actions(x)
        if not self.config.uses_relative_actions:
            return actions  # within the dataset's range: the sampler clips to [-1, 1]
        # offsets from q_t can add up past the joint limits (an untrained policy's do): clamp the targets
        return clamp_to_limits(actions + self.action_reference(batch), *self.action_limits.unbind(-1))

    def executed_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        """The actions (B, n_action_steps, action_dim) of a chunk that a control loop executes."""
        return executed_actions(chunk, self.config.obs_horizon, self.config.n_action_steps)

    def new_history(self) -> ObservationHistory:
        return ObservationHistory(self.state_frames, self.observation_keys)

    def reset(self) -> None:
        """Forget the observation and action queues (call at every env reset)."""
        self._history = self.new_history()
        self._actions.clear()

    def select_action(self, obs: Mapping[str, Any], camera: Camera | Mapping[str, Camera] | None = None) -> np.ndarray:
        """One control step: push the env observation, return the next action (action_dim,).

        Keeps the observation and action queues; a new chunk is sampled every
        ``n_action_steps`` calls. Call :meth:`reset` when the env resets.
        """
        if self._history is None:
            self.reset()
        assert self._history is not None
        self._history.push(obs)
        if self._actions.empty:
            chunk = self.predict_action(stack_windows([self._history.window()]), camera=camera)
            self._actions.refill(self.executed_actions(chunk)[0].cpu().numpy())
        return self._actions.pop()

    # ------------------------------------------------------------------ save / load
    def save_pretrained(self, directory: str | Path) -> Path:
        """Write config.json, model.safetensors, camera.json, robot.yaml and stats.json."""
        from safetensors.torch import save_file

        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(state, str(out / WEIGHTS_FILE))
        _readable_as_umask_allows(out / WEIGHTS_FILE)
        (out / CONFIG_FILE).write_text(json.dumps(self.config.to_dict(), indent=2) + "\n")
        self.camera.save(out / CAMERA_FILE)
        if len(self.views) > 1:
            self.cameras.save(out / RIG_FILE)
        robot = self.encoder.robot
        spec = getattr(robot, "spec", None) if robot is not None else None
        if spec is not None and getattr(spec, "source", None) is not None:
            shutil.copyfile(spec.source, out / ROBOT_FILE)
        stats = {
            "action_min": self.unnormalise_actions(-torch.ones(self.config.action_dim)).tolist(),
            "action_max": self.unnormalise_actions(torch.ones(self.config.action_dim)).tolist(),
            "proprio_centre": self.encoder.proprio_centre.flatten().tolist(),
            "proprio_half_range": self.encoder.proprio_half_range.flatten().tolist(),
        }
        (out / STATS_FILE).write_text(json.dumps(stats, indent=2) + "\n")
        return out

    @classmethod
    def from_pretrained(cls, directory: str | Path, map_location: str | torch.device = "cpu") -> DiffusionPolicy:
        """Load a policy written by :meth:`save_pretrained` (no training code needed)."""
        from safetensors.torch import load_file

        src = Path(directory)
        for name in (CONFIG_FILE, WEIGHTS_FILE, CAMERA_FILE):
            if not (src / name).is_file():
                raise GeoPropError(f"{src} is not a saved policy: {name} is missing")
        config = PolicyConfig.from_dict(json.loads((src / CONFIG_FILE).read_text()))
        robot = src / ROBOT_FILE if (src / ROBOT_FILE).is_file() else config.robot
        camera = CameraRig.from_file(src / RIG_FILE) if config.cameras else Camera.from_file(src / CAMERA_FILE)
        policy = cls(config, camera, robot=robot)
        state = load_file(str(src / WEIGHTS_FILE), device=str(map_location))
        own = policy.state_dict()
        resized = [
            (k, tuple(v.shape), tuple(own[k].shape)) for k, v in state.items() if k in own and v.shape != own[k].shape
        ]
        if resized:
            key, saved, built = resized[0]
            raise GeoPropError(
                f"{src / WEIGHTS_FILE} does not match {src / CONFIG_FILE}: {len(resized)} weights of another shape, "
                f"e.g. {key}: {saved} saved, {built} for the config (weights of another run?)"
            )
        missing, unexpected = policy.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise GeoPropError(
                f"{src / WEIGHTS_FILE} does not match the config: missing {missing[:5]}, unexpected {unexpected[:5]}"
            )
        return policy.to(map_location).eval()
