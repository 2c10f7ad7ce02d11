"""MetaWorld v3 tasks (the paper's benchmark) with a calibrated, upright 'corner' camera.

- Images come from our own fast offscreen renderer on the task's MuJoCo model, at any size.
  MetaWorld's raw 'corner' image is upside down (rotated 180 degrees); we return it upright
  (``img[::-1, ::-1]``) and rotate the camera model to match: ``T_cam_world' = diag(-1, -1, 1, 1)
  @ T_cam_world`` (a roll of pi about the optical axis; K is unchanged because the principal
  point is the image centre).
- Proprio both as the Sawyer's 7 joint positions (FK through an MJCF :class:`RobotModel` built
  from the task's compiled model, agreeing with MuJoCo) and as the hand position ``obs[0:3]``
  (``ee_pos``, the ``hand`` body) with the hand's orientation ``ee_quat_wxyz`` (A=1, 4)
  (MuJoCo's ``xquat`` of the ``hand`` body, the Sawyer FK's orientation) and MetaWorld's
  gripper opening ``gripper`` (1,). ``tcp_pos`` (1, 3) is MetaWorld's ``tcp_center``, the point
  between the finger pads, about 4.5 cm below the hand body: what touches the objects
  (``PolicyConfig(ee_position_key="tcp_pos")`` grounds it instead of the hand).
- Actions are MetaWorld's: xyz mocap delta (x 0.01 m) and gripper effort, (4,).
- Scripted experts: ``metaworld.policies`` (they read the goal from the observation).
- Seeds: ``reset(seed=s)`` alone fixes the episode's initial configuration (object and goal
  positions), the same on every instance and in every process. MetaWorld itself ignores
  ``reset(seed=...)``: its MT1 wrapper picks one of 50 configurations drawn when the env was
  built, from the env's own generator, so the k-th reset of any instance replays the k-th pick.
  Here the task wrapper's sampling is switched off and each reset draws MetaWorld's random
  reset vector (``_random_reset_space``, as ``metaworld._make_tasks`` does) from a generator
  seeded with ``s``. ``info["initial_config"]`` holds the resulting positions.

Needs the ``metaworld`` extra (metaworld 3.1.1 pins mujoco 3.3.0).
"""

from __future__ import annotations

import re
from functools import lru_cache
from typing import Any

import numpy as np
import torch

from ..camera import Camera
from ..exceptions import GeoPropError
from ..kinematics import RobotModel
from .render import fast_renderer

SAWYER_JOINTS = [f"right_j{i}" for i in range(7)]
HAND_BODY = "hand"
#: The tasks the project tests; every MetaWorld v3 task name works.
PAPER_TASKS = ("sweep-into", "basketball", "pick-place", "hand-insert", "button-press", "drawer-close")
FLIP_180 = np.diag([-1.0, -1.0, 1.0, 1.0])


@lru_cache(maxsize=1)
def metaworld_task_names() -> list[str]:
    """All MetaWorld v3 task names (without the '-v3' suffix)."""
    try:
        import metaworld
    except ImportError as err:
        raise GeoPropError("MetaWorld is not installed: pip install 'geoprop-fk[metaworld]'") from err
    names = (
        metaworld.ALL_V3_ENVIRONMENTS
        if hasattr(metaworld, "ALL_V3_ENVIRONMENTS")
        else metaworld.envs.ALL_V3_ENVIRONMENTS
    )
    return sorted(n[: -len("-v3")] for n in names)


def expert_policy(task: str) -> Any:
    """The scripted MetaWorld policy for ``task`` (e.g. SawyerPickPlaceV3Policy)."""
    import metaworld.policies as policies

    camel = "".join(part.capitalize() for part in re.split(r"[-_]", task))
    name = f"Sawyer{camel}V3Policy"
    if not hasattr(policies, name):
        raise GeoPropError(f"MetaWorld has no scripted policy {name} for task {task!r}")
    return getattr(policies, name)()


class MetaWorldEnv:
    """One MetaWorld task with upright, calibrated camera images.

    Args:
        task: MetaWorld task name (``pick-place``; a ``-v3`` suffix is accepted).
        image_size: (W, H) of the returned images.
        camera_name: MetaWorld camera (default ``corner``, as in the paper).
        seed: seed of the configurations drawn by ``reset()`` without a seed (``reset(seed=s)``
            ignores it: episode ``s`` is the same on every instance).
        render_images: False skips rendering.
    """

    def __init__(
        self,
        task: str,
        image_size: tuple[int, int] = (96, 96),
        camera_name: str = "corner",
        seed: int = 0,
        render_images: bool = True,
        max_steps: int = 500,
    ) -> None:
        import gymnasium as gym
        import metaworld  # noqa: F401 - registers the Meta-World environments

        task = task[: -len("-v3")] if task.endswith("-v3") else task
        known = metaworld_task_names()
        if task not in known:
            raise GeoPropError(f"unknown MetaWorld task {task!r}; known tasks: {known}")
        self.task = task
        self.env = gym.make("Meta-World/MT1", env_name=f"{task}-v3", seed=seed, disable_env_checker=True)
        self.unwrapped = self.env.unwrapped
        # One of MT1's tasks sets the observability (goal in the observation, which the scripted
        # experts read) once; the configurations then come from our seeds, not from its list.
        self.env.get_wrapper_attr("toggle_sample_tasks_on_reset")(False)
        self.unwrapped.set_task(self.env.get_wrapper_attr("tasks")[0])
        self._unseeded = np.random.default_rng(seed)  # configurations of reset() without a seed
        self.model, self.data = self.unwrapped.model, self.unwrapped.data
        cams = [self.model.camera(i).name for i in range(self.model.ncam)]
        if camera_name not in cams:
            raise GeoPropError(f"MetaWorld has no camera {camera_name!r}; cameras: {cams}")
        self.camera_name = camera_name
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.render_images = render_images
        self.max_steps = max_steps
        self.robot = RobotModel.from_mjcf(
            self.model, [HAND_BODY], joint_names=SAWYER_JOINTS, name="sawyer", dtype=torch.float64
        )
        self.qpos_adr = [int(self.model.joint(n).qposadr[0]) for n in SAWYER_JOINTS]  # the arm joints in qpos
        self._hand_body = int(self.model.body(HAND_BODY).id)
        self._renderer = None
        self._steps = 0
        self._camera: Camera | None = None
        self._last_obs: np.ndarray | None = None
        self.action_space = self.env.action_space

    # ------------------------------------------------------------------ camera and images
    def camera(self) -> Camera:
        """Calibration of the upright image (the camera is fixed: computed once)."""
        if self._camera is None:
            raw = Camera.from_mujoco(self.model, self.data, self.camera_name, *self.image_size)
            self._camera = raw.with_extrinsics(FLIP_180 @ raw.T_cam_world.numpy())
        return self._camera

    @property
    def cameras(self) -> dict[str, Camera]:
        return {self.camera_name: self.camera()}

    def move_camera(self, T_cam_world: np.ndarray | torch.Tensor) -> Camera:
        """Move the rendered camera to ``T_cam_world`` (4, 4) of the upright image (OpenCV
        convention, as :meth:`camera` reports it); returns its new calibration."""
        import mujoco

        from .scene import mujoco_camera_quat

        T_upright = torch.as_tensor(T_cam_world).detach().double().numpy()
        if T_upright.shape != (4, 4):
            raise GeoPropError(f"T_cam_world must be (4, 4), got {T_upright.shape}")
        T = FLIP_180 @ T_upright  # the raw (upside-down) camera's; the flip is its own inverse
        cam_id = self.model.camera(self.camera_name).id
        if self.model.cam_bodyid[cam_id] != 0:
            raise GeoPropError(
                f"camera {self.camera_name!r} is attached to a body, not to the world: it cannot be moved"
            )
        self.model.cam_pos[cam_id] = -T[:3, :3].T @ T[:3, 3]
        self.model.cam_quat[cam_id] = mujoco_camera_quat(T)
        mujoco.mj_forward(self.model, self.data)
        self._camera = None
        return self.camera()

    def render_camera(self, size: tuple[int, int] | None = None) -> np.ndarray:
        W, H = size or self.image_size
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (W, H):
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = fast_renderer(self.model, H, W)
        self._renderer.update_scene(self.data, camera=self.camera_name)
        return np.ascontiguousarray(self._renderer.render()[::-1, ::-1])

    def render(self) -> np.ndarray:
        return self.render_camera()

    # ------------------------------------------------------------------ API
    def _obs(self, state: np.ndarray) -> dict[str, Any]:
        return {
            "images": {self.camera_name: self.render_camera()} if self.render_images else {},
            "qpos": self.data.qpos[self.qpos_adr].copy(),
            "gripper": np.array([float(state[3])]),
            "ee_pos": np.asarray(state[None, 0:3], dtype=np.float64),
            "tcp_pos": np.asarray(self.unwrapped.tcp_center, dtype=np.float64)[None].copy(),  # (1, 3)
            "ee_quat_wxyz": self.data.xquat[None, self._hand_body].copy(),  # (1, 4): the hand's orientation
            "state": np.asarray(state, dtype=np.float64),
        }

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        return {**info, "success": bool(info.get("success", 0.0) > 0.5), "cameras": self.cameras, "step": self._steps}

    def _seed_configuration(self, seed: int) -> None:
        """Make the next reset draw its random reset vector from a generator seeded with ``seed``."""
        from gymnasium.utils import seeding

        env = self.unwrapped
        env._freeze_rand_vec = False  # draw a new vector at reset (set_task froze it)
        env.seeded_rand_vec = True  # ... from env.np_random rather than NumPy's global generator
        env.np_random, _ = seeding.np_random(int(seed))

    def initial_config(self, state: np.ndarray) -> dict[str, list[float]]:
        """Positions that define an episode (world frame, metres): the first object, a second one
        where the task has it, and the goal, read from MetaWorld's observation (obs[4:7],
        obs[11:14], obs[36:39])."""
        config = {"object": state[4:7], "goal": state[36:39]}
        if np.any(state[11:14] != 0.0):
            config["object2"] = state[11:14]
        return {k: [float(x) for x in v] for k, v in config.items()}

    def reset(self, seed: int | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        if seed is None:
            seed = int(self._unseeded.integers(2**31))
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise GeoPropError(f"seed must be a non-negative integer or None, got {seed!r}")
        self._seed_configuration(int(seed))
        state, info = self.env.reset()
        self._steps = 0
        self._last_obs = state
        return self._obs(state), self._info({**info, "success": 0.0, "initial_config": self.initial_config(state)})

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        state, reward, _, truncated, info = self.env.step(np.asarray(action, dtype=np.float32))
        self._steps += 1
        self._last_obs = state
        out = self._info(info)
        return self._obs(state), float(reward), out["success"], bool(truncated or self._steps >= self.max_steps), out

    @property
    def last_state(self) -> np.ndarray:
        assert self._last_obs is not None
        return self._last_obs

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.env.close()
