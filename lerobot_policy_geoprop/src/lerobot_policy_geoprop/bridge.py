"""``LeRobotPolicyBridge``: a ``geoprop_diffusion`` policy saved by LeRobot (``lerobot-train``'s
``checkpoints/<step>/pretrained_model``, or ``save_pretrained`` of the plugin) behind the interface
geoprop-fk's rollout drives (``geoprop_fk.evaluation.EvaluatedPolicy``), so ``geoprop-fk evaluate``
and ``evaluate_policy`` roll it out. :func:`load_for_geoprop` is the loader this package registers
under geoprop-fk's entry-point group ``geoprop_fk.policy_loaders`` (pyproject.toml).

One decision step: our env window (``img_<cam>`` (B, Th, H, W, 3) uint8, ``qpos`` (B, Th, J)
radians, ``valid`` (B, Th)) -> LeRobot's batch (``observation.images.<cam>`` float (B, Th, 3, H, W)
in [0, 1], ``observation.state`` (B, Th, S) in the dataset's units through the robot spec's name/unit
map) -> the saved pre-processor -> the plugin's whole-chunk sampling -> the saved post-processor
(un-normalised actions in dataset units) -> joint targets in radians (the same map, by the
``action`` feature names).
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from geoprop_fk.data import image_key
from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.policy import ObservationHistory, executed_actions

from .state_map import BoundStateMap

if TYPE_CHECKING:
    import torch

    from geoprop_fk.camera import Camera

#: LeRobot's policy type of the plugin (``config.json`` ``type``).
LEROBOT_POLICY_TYPE = "geoprop_diffusion"


def is_lerobot_policy(directory: str | Path) -> bool:
    """A folder whose ``config.json`` is a LeRobot ``geoprop_diffusion`` config."""
    path = Path(directory) / "config.json"
    if not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("type") == LEROBOT_POLICY_TYPE
    except (json.JSONDecodeError, AttributeError):
        return False


class LeRobotPolicyBridge:
    """A LeRobot ``GeopropDiffusionPolicy`` with its processors, as evaluate_policy's policy.

    Args:
        policy: the plugin's ``GeopropDiffusionPolicy``.
        preprocessor, postprocessor: its LeRobot pipelines (saved beside it by lerobot-train).
    """

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any) -> None:
        self.policy, self.preprocessor, self.postprocessor = policy, preprocessor, postprocessor
        cfg = policy.config
        if cfg.robot is None:
            raise GeoPropError("the LeRobot policy names no robot spec (config.robot); the tabletop needs one")
        self.state_map = BoundStateMap(cfg.robot, cfg.state_names)
        if cfg.action_names is None:
            raise GeoPropError("the LeRobot policy stores no action names; cannot map its actions to joint targets")
        self.action_map = BoundStateMap(cfg.robot, cfg.action_names)
        if len(cfg.action_names) != cfg.action_feature.shape[0]:
            raise GeoPropError(
                f"action names {cfg.action_names} do not match the action size {cfg.action_feature.shape}"
            )
        #: what the evaluation reads, as our PolicyConfig (actions: joint targets, one per joint)
        self.config = replace(
            cfg.policy_config(),
            robot=str(cfg.robot),
            camera=cfg.camera_name,
            action_dim=len(self.action_map.joint_names),
        )

    @classmethod
    def from_pretrained(cls, directory: str | Path, device: str = "cpu") -> LeRobotPolicyBridge:
        """Load the policy and the processors LeRobot saved in ``directory``."""
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import make_pre_post_processors

        from .modeling_geoprop_diffusion import GeopropDiffusionPolicy

        config = PreTrainedConfig.from_pretrained(str(directory))
        config.device = device
        with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints "Loading weights from local directory"
            policy = GeopropDiffusionPolicy.from_pretrained(str(directory), config=config)
        overrides = {"device_processor": {"device": device}}
        pre, post = make_pre_post_processors(
            policy.config, pretrained_path=str(directory), preprocessor_overrides=overrides
        )
        return cls(policy, pre, post)

    # ------------------------------------------------------------------ what evaluate_policy reads
    @property
    def camera(self) -> Camera:
        return self.policy.camera

    @property
    def encoder(self) -> Any:
        return self.policy.encoder

    @property
    def image_key(self) -> str:
        return image_key(self.config.camera)

    @property
    def image_keys(self) -> list[str]:
        """``img_<camera>`` of every camera the policy sees, in its order."""
        return [image_key(name) for name in (self.config.cameras or (self.config.camera,))]

    @property
    def observation_keys(self) -> list[str]:
        return [*self.image_keys, "qpos"]

    @property
    def state_frames(self) -> int:
        return int(self.policy.diffusion.state_frames)

    def new_history(self) -> ObservationHistory:
        return ObservationHistory(self.state_frames, self.observation_keys)

    def eval(self) -> LeRobotPolicyBridge:
        self.policy.eval()
        return self

    def to(self, device: str | torch.device) -> LeRobotPolicyBridge:
        """Move the policy, and the pre-processor's device step with it (a new step for ``device``)."""
        from lerobot.processor import DeviceProcessorStep

        self.policy.to(device)
        self.preprocessor.steps = [
            DeviceProcessorStep(device=str(device), float_dtype=step.float_dtype)
            if isinstance(step, DeviceProcessorStep)
            else step
            for step in self.preprocessor.steps
        ]
        return self

    def lerobot_batch(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Our window batch -> LeRobot's observation batch (images [0, 1] CHW, state in dataset units)."""
        import torch

        out = {}
        for camera in self.config.cameras or (self.config.camera,):
            key = image_key(camera)
            images = torch.as_tensor(batch[key])
            if images.dtype != torch.uint8 or images.shape[-1] != 3:
                raise GeoPropError(f"{key} must be uint8 (B, T, H, W, 3), got {images.dtype} {tuple(images.shape)}")
            out[f"observation.images.{camera}"] = images.movedim(-1, -3).float() / 255.0
        qpos = torch.as_tensor(batch["qpos"], dtype=torch.float64)
        out["observation.state"] = self.state_map.from_robot(qpos).to(torch.float32)
        return out

    def predict_action(
        self,
        batch: dict[str, torch.Tensor],
        camera: Camera | None = None,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Joint targets (B, Ta, J) in radians for a batch of :meth:`new_history` windows."""
        import torch

        with torch.no_grad():
            observation = self.preprocessor(self.lerobot_batch(batch))
            device = observation["observation.state"].device
            if "valid" in batch:
                observation["observation.state_valid"] = torch.as_tensor(batch["valid"]).to(device)
            if noise is None:
                B = len(batch["qpos"])
                noise = torch.randn(B, self.config.action_horizon, self.config.action_dim, generator=generator)
            chunk = self.policy.predict_window_chunk(observation, noise=noise.to(device), camera=camera)
            actions = self.postprocessor(chunk)
        return torch.as_tensor(self.action_map.to_robot(actions.double()), dtype=torch.float32)

    def executed_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        """(B, n_action_steps, J): the chunk from the current step on (index To - 1)."""
        return executed_actions(chunk, self.config.obs_horizon, self.config.n_action_steps)


def load_for_geoprop(directory: str | Path) -> LeRobotPolicyBridge | None:
    """geoprop-fk's loader entry point: the bridge of a ``geoprop_diffusion`` folder, None for others."""
    return LeRobotPolicyBridge.from_pretrained(directory) if is_lerobot_policy(directory) else None
