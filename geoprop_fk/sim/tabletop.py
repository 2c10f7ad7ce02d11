"""``TabletopEnv``: a Gymnasium environment of a robot (joint-position control) and a small-object
task on a table, rendered headlessly by MuJoCo.

Observation (dict): ``images`` {camera: uint8 (H, W, 3)}, ``qpos`` (J,) in the robot spec's
joint order, ``gripper`` (A,) normalised opening (1 = open), ``ee_pos`` (A, 3), ``ee_quat_wxyz``
(A, 4). Action: joint targets (J,) in the same order (gripper joints in their own units).
``info``: ``success``, ``cameras`` {name: Camera calibrated for the returned images}, and the
objects' positions. Control at 20 Hz (25 physics steps of 2 ms). Objects are placed in the
robot's workspace (``layout``, from the spec's ``tabletop`` section; the Panda's by default).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import torch

from ..camera import Camera
from ..exceptions import GeoPropError
from .render import make_renderer
from .scene import (
    CameraSpec,
    TabletopLayout,
    add_home_keyframe,
    build_scene,
    mujoco_camera_quat,
    scene_info,
    tabletop_layout,
)
from .tasks import Task, make_task


class TabletopEnv(gym.Env):
    """Tabletop manipulation with ``robot`` (spec name) and ``task`` (see :mod:`.tasks`).

    Args:
        robot: robot spec name (panda by default; so101 and ur5 load and render too).
        task: ``press_button``, ``push_puck`` or ``pick_place``.
        image_size: (W, H) of the observation images.
        cameras: camera specs by name (default: the robot's layout's ``front`` and ``side``,
            :data:`~geoprop_fk.sim.scene.DEFAULT_CAMERAS` unless its spec has its own).
        render_images: False skips rendering (fast expert rollouts; ``images`` is empty).
        action_limit_margin: :meth:`step` refuses joint targets further than this outside the
            joint limits (rad or m) with a JointInputError that counts them.
        marker: put the layout's ArUco marker (the spec's ``tabletop.marker``) on the gripper.
        distractors: visual-only boxes parked out of view (:func:`~geoprop_fk.sim.scene.add_distractors`),
            for randomised renders.
        wrist_camera: add the layout's eye-in-hand camera (the spec's ``tabletop.wrist_camera``)
            as camera ``wrist``; rendered every step like the others, its calibration
            (:meth:`camera`) follows the hand and carries its mount.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        robot: str = "panda",
        task: str = "press_button",
        image_size: tuple[int, int] = (96, 96),
        cameras: dict[str, CameraSpec] | None = None,
        render_images: bool = True,
        control_substeps: int = 25,
        max_steps: int | None = None,
        action_limit_margin: float = 0.1,
        marker: bool = False,
        distractors: int = 0,
        wrist_camera: bool = False,
    ) -> None:
        super().__init__()
        self.task: Task = make_task(task)
        self.layout: TabletopLayout = tabletop_layout(robot)
        if marker and self.layout.marker is None:
            raise GeoPropError(
                f"robot {robot!r} has no marker: add tabletop.marker to its spec (robots/panda.yaml has one)"
            )
        self.marker = self.layout.marker if marker else None
        cameras = dict(cameras or self.layout.camera_specs)
        if wrist_camera:
            if self.layout.wrist_camera is None:
                raise GeoPropError(
                    f"robot {robot!r} has no wrist camera: add tabletop.wrist_camera to its spec "
                    "(robots/panda.yaml has one)"
                )
            if "wrist" in cameras:
                raise GeoPropError(f"wrist_camera=True adds camera 'wrist', but cameras has one: {sorted(cameras)}")
            cameras["wrist"] = self.layout.wrist_camera
        self._mounts = {n: spec for n, spec in cameras.items() if spec.link is not None}
        spec, self.robot = build_scene(robot, cameras, marker=self.marker, distractors=distractors)
        self.task.workspace = (self.layout.workspace_x, self.layout.workspace_y)
        self.task.build(spec)
        compiled = spec.compile()
        add_home_keyframe(spec, compiled, self.robot)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        mujoco.mj_forward(self.model, self.data)  # camera poses are valid from here on
        self.info = scene_info(self.model, self.robot, list(cameras))
        self.image_size = (int(image_size[0]), int(image_size[1]))
        # Cameras fixed in the world are calibrated once, not at every step; mounted ones on request.
        self._cameras = {n: Camera.from_mujoco(self.model, self.data, n, *self.image_size) for n in cameras}
        self.render_images = render_images
        self.control_substeps = control_substeps
        self.action_limit_margin = action_limit_margin
        self.max_steps = max_steps or self.task.max_steps
        self._renderers: dict[tuple[int, int, int], Any] = {}
        self._rng = np.random.default_rng()
        self._steps = 0
        self._ee_body = [self.model.body(link).id for link in self.robot.ee_links]
        limits = self.robot.joint_limits.double().numpy()
        self.action_space = gym.spaces.Box(limits[:, 0].astype(np.float32), limits[:, 1].astype(np.float32))
        W, H = self.image_size
        A, J = self.robot.num_arms, self.robot.num_joints
        self.observation_space = gym.spaces.Dict(
            {
                "images": gym.spaces.Dict({n: gym.spaces.Box(0, 255, (H, W, 3), np.uint8) for n in cameras}),
                "qpos": gym.spaces.Box(-np.inf, np.inf, (J,), np.float64),
                "gripper": gym.spaces.Box(0.0, 1.0, (A,), np.float64),
                "ee_pos": gym.spaces.Box(-np.inf, np.inf, (A, 3), np.float64),
                "ee_quat_wxyz": gym.spaces.Box(-1.0, 1.0, (A, 4), np.float64),
            }
        )

    # ------------------------------------------------------------------ cameras
    def camera(self, name: str | None = None) -> Camera:
        """Calibration of camera ``name`` for images of ``image_size`` (a mounted camera's: at the
        current state, with its mount)."""
        name = name or self.info.camera_names[0]
        mount = self._mounts.get(name)
        if mount is None:
            return self._cameras[name]
        return Camera.from_mujoco(self.model, self.data, name, *self.image_size).mounted(mount.link, mount.T_link_cam)

    @property
    def cameras(self) -> dict[str, Camera]:
        return {n: self.camera(n) for n in self._cameras}

    def move_camera(self, name: str, T_cam_world: np.ndarray | torch.Tensor) -> Camera:
        """Move the rendered camera ``name`` to ``T_cam_world`` (4, 4), OpenCV convention (someone
        knocked it); returns its new calibration, which :meth:`camera` reports from now on."""
        if name not in self._cameras:
            raise GeoPropError(f"the scene has no camera {name!r}; cameras: {sorted(self._cameras)}")
        if name in self._mounts:
            raise GeoPropError(f"camera {name!r} is mounted on {self._mounts[name].link!r}: it moves with the robot")
        T = torch.as_tensor(T_cam_world).detach().double().numpy()
        if T.shape != (4, 4):
            raise GeoPropError(f"T_cam_world must be (4, 4), got {T.shape}")
        cam_id = self.model.camera(name).id
        self.model.cam_pos[cam_id] = -T[:3, :3].T @ T[:3, 3]  # the camera's parent is the world body
        self.model.cam_quat[cam_id] = mujoco_camera_quat(T)
        mujoco.mj_forward(self.model, self.data)  # cam_xpos, cam_xmat (mj_step would do it too)
        self._cameras[name] = Camera.from_mujoco(self.model, self.data, name, *self.image_size)
        return self._cameras[name]

    def render_camera(
        self, name: str | None = None, size: tuple[int, int] | None = None, samples: int = 0
    ) -> np.ndarray:
        """uint8 (H, W, 3) image from camera ``name`` (``samples``: multisampling, e.g. 4 for
        the sharp edges a marker detector needs; the observations use none)."""
        W, H = size or self.image_size
        key = (W, H, samples)
        renderer = self._renderers.get(key)
        if renderer is None:
            if len(self._renderers) >= 2:  # the observation size and a detection size at most
                for r in self._renderers.values():
                    r.close()
                self._renderers.clear()
            renderer = self._renderers[key] = make_renderer(self.model, H, W, samples=samples)
        renderer.update_scene(self.data, camera=name or self.info.camera_names[0])
        return renderer.render().copy()

    def render(self) -> np.ndarray:
        return self.render_camera()

    # ------------------------------------------------------------------ state
    @property
    def qpos(self) -> np.ndarray:
        return self.data.qpos[self.info.joint_qpos_adr].copy()

    def _obs(self) -> dict[str, Any]:
        q = self.qpos
        qt = torch.as_tensor(q)
        images = {n: self.render_camera(n) for n in self.info.camera_names} if self.render_images else {}
        return {
            "images": images,
            "qpos": q,
            "gripper": self.robot.gripper_opening(qt).numpy(),
            "ee_pos": self.data.xpos[self._ee_body].copy(),
            "ee_quat_wxyz": self.data.xquat[self._ee_body].copy(),
        }

    def _info(self) -> dict[str, Any]:
        return {
            "success": self.task.success(self.model, self.data),
            "cameras": self.cameras,
            "objects": self.task.object_positions(self.model, self.data),
            "step": self._steps,
        }

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        self.task.reset(self.model, self.data, self._rng)
        mujoco.mj_forward(self.model, self.data)
        for _ in range(10):  # let objects settle on the table
            mujoco.mj_step(self.model, self.data)
        self._steps = 0
        info = self._info()
        info["initial_config"] = {k: [float(x) for x in v] for k, v in sorted(info["objects"].items())}
        return self._obs(), info

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.robot.num_joints,):
            raise GeoPropError(
                f"action must be joint targets of shape ({self.robot.num_joints},) in the order {self.robot.joint_names}, got {action.shape}"
            )
        if not np.isfinite(action).all():
            raise GeoPropError(f"action has non-finite values: {action}")
        # Far outside the limits is a unit or ordering mistake (degrees, 100 rad), not a target.
        self.robot.check_limits(action, margin=self.action_limit_margin, what="TabletopEnv.step action (joint targets)")
        self.data.ctrl[self.info.actuator_ids] = action
        mujoco.mj_step(self.model, self.data, nstep=self.control_substeps)
        # mj_step leaves the body poses (xpos, xquat) at the state before its last integration:
        # recompute them, so the observation's ee_pos and the success test see the new qpos, and
        # the cameras' (mj_kinematics leaves them), so a mounted camera's calibration does too
        mujoco.mj_kinematics(self.model, self.data)
        if self._mounts:
            mujoco.mj_comPos(self.model, self.data)
            mujoco.mj_camlight(self.model, self.data)
        self._steps += 1
        info = self._info()
        terminated = info["success"]
        truncated = self._steps >= self.max_steps
        return self._obs(), float(info["success"]), terminated, truncated, info

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
