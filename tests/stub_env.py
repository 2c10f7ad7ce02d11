"""A stand-in evaluation env whose outcomes are known in advance: the episode of seed ``s``
succeeds at step :func:`success_step` (or never), whatever the policy does, and its ``ee_pos``
observation is the last action's first three values, so ``final_ee_pos`` records what the policy
did. It takes :class:`geoprop_fk.evaluation.envs.EvaluationEnv`'s constructor arguments."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

CALIB = Path(__file__).resolve().parent.parent / "calib" / "panda_front.json"
JOINTS = 8  # the Panda spec's joints (7 arm + finger)


def success_step(seed: int) -> int | None:
    """The step at which the episode of ``seed`` succeeds: never for seeds divisible by 5,
    else 2 + seed % 4 (episodes of different lengths, so the envs finish at different times)."""
    return None if seed % 5 == 0 else 2 + seed % 4


class ScriptedSuccessEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(
        self,
        kind: str,
        task: str,
        image_size: tuple[int, int],
        camera_name: str,
        keys: list[str],
        robot: str = "panda",
        max_steps: int | None = None,
        torch_threads: int | None = None,
    ) -> None:
        from geoprop_fk.camera import Camera

        super().__init__()
        W, H = image_size
        self.camera = Camera.from_file(CALIB).resized(W, H)
        self.camera_name, self.keys = camera_name, list(keys)
        self.max_steps = int(max_steps or 10)
        self.image_key = f"img_{camera_name}"
        self.observation_space = gym.spaces.Dict(
            {
                self.image_key: gym.spaces.Box(0, 255, (H, W, 3), np.uint8),
                "qpos": gym.spaces.Box(-np.inf, np.inf, (JOINTS,), np.float64),
                "ee_pos": gym.spaces.Box(-np.inf, np.inf, (1, 3), np.float64),
            }
        )
        self.action_space = gym.spaces.Box(-3.0, 3.0, (JOINTS,), np.float64)
        self._seed, self._t, self._last = 0, 0, np.zeros(JOINTS)
        self._image = np.zeros((H, W, 3), np.uint8)

    def _obs(self) -> dict[str, np.ndarray]:
        from geoprop_fk.kinematics import RobotModel

        q = RobotModel.from_spec("panda").home().double().numpy()
        return {self.image_key: self._image, "qpos": q + 0.01 * self._t, "ee_pos": self._last[None, :3].copy()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._seed, self._t, self._last = int(seed or 0), 0, np.zeros(JOINTS)
        self._image = np.random.default_rng(self._seed).integers(0, 255, self._image.shape, dtype=np.uint8)
        config = {"object": [float(self._seed), 0.0, 0.0]}
        return self._obs(), {"success": False, "step": 0, "initial_config": json.dumps(config)}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        self._t += 1
        self._last = np.asarray(action, dtype=np.float64)
        success = self._t == success_step(self._seed)
        truncated = self._t >= self.max_steps
        return self._obs(), float(success), success, truncated, {"success": success, "step": self._t}

    def camera_dict(self) -> dict[str, Any]:
        return self.camera.to_dict()
