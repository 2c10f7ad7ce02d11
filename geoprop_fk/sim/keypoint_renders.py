"""Randomised renders of a robot (the tabletop's, or MetaWorld's Sawyer) with the true pixel of
each of its keypoints: the training data of the markerless keypoint detector
(:mod:`geoprop_fk.calibration.keypoints`).

A keypoint is a link's frame origin (:meth:`RobotModel.link_model`); its label is FK at the
rendered joint state projected with the rendered camera's exact calibration (the renderer and
:meth:`Camera.project` agree to well under a pixel; tests/test_keypoints.py checks it). Each
render draws, from its own seed:

- the joint state: half from the scripted expert's own episodes (the states a policy visits),
  jittered, half spread widely inside the joint limits around the ready pose; states that put a
  keypoint under the table are drawn again;
- the camera: the named camera moved by a uniformly random drift up to ``camera_shift_m`` and
  ``camera_turn_deg`` (so the detector does not learn one viewpoint: it must work after a bump);
- the task's objects (a reset of the task with that seed), the lights' brightness and direction,
  and, in a ``colour_fraction`` of the renders, every robot, table and floor colour;
- up to ``distractors`` boxes of random size and colour on or above the table (tabletop; a
  MetaWorld scene has its task's objects only).

Keypoints out of the image are marked ``in_view = False``; ones hidden behind something are still
labelled where they project (the detector learns to place an occluded link from its neighbours).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from ..camera import Camera
from ..camera.drift import sample_drifts
from ..exceptions import GeoPropError
from .experts import make_expert
from .scene import DISTRACTOR_PARKED
from .tabletop import TabletopEnv


@dataclass(frozen=True)
class RenderRandomisation:
    """How far the renders vary (see the module docstring)."""

    camera_shift_m: float = 0.10
    camera_turn_deg: float = 8.0
    colour_fraction: float = 0.5
    light_range: tuple[float, float] = (0.5, 1.4)  # x the scene's brightness
    distractors: int = 4
    expert_fraction: float = 0.5
    joint_spread_rad: float = 0.8


@dataclass(frozen=True)
class KeypointRenders:
    """A batch of labelled renders.

    Attributes:
        images: (N, H, W, 3) uint8 RGB.
        uv_px: (N, K, 2) float32 true pixels of the keypoints (OpenCV convention: (0, 0) is the
            centre of the top-left pixel).
        in_view: (N, K) bool, the keypoint projects inside the image, in front of the camera.
        q: (N, J) float64 joint states.
        T_cam_world: (N, 4, 4) float64 the rendered camera's extrinsics.
    """

    images: np.ndarray
    uv_px: np.ndarray
    in_view: np.ndarray
    q: np.ndarray
    T_cam_world: np.ndarray


class _TabletopScene:
    """The tabletop of ``robot`` (with distractor boxes) as the renderer drives it."""

    def __init__(self, robot: str, task: str, camera: str, image_size: tuple[int, int], distractors: int) -> None:
        self.env = TabletopEnv(robot, task, image_size=image_size, render_images=False, distractors=distractors)
        if camera not in self.env.cameras:
            raise GeoPropError(f"the {robot} tabletop has no camera {camera!r}; cameras: {sorted(self.env.cameras)}")
        self.robot_name, self.task, self.camera_name = robot, task, camera
        self.robot, self.model, self.data = self.env.robot, self.env.model, self.env.data
        self.qpos_adr = list(self.env.info.joint_qpos_adr)
        self.mimics = [
            (self.model.joint(name).qposadr[0], self.robot.joint_names.index(master), mult, offset)
            for name, (master, mult, offset) in self.robot.tree.mimics.items()
            if master in self.robot.joint_names
        ]
        self.distractors = [self.model.geom(f"distractor_{i}").id for i in range(distractors)]
        self.home = self.robot.home().double().numpy()

    def camera(self) -> Camera:
        return self.env.camera(self.camera_name)

    def reset(self, seed: int) -> None:
        self.env.reset(seed=seed)

    def move_camera(self, T_cam_world: np.ndarray | torch.Tensor) -> Camera:
        return self.env.move_camera(self.camera_name, T_cam_world)

    def render(self) -> np.ndarray:
        return self.env.render_camera(self.camera_name)

    def expert_states(self, episodes: int, seed: int) -> np.ndarray:
        env = TabletopEnv(self.robot_name, self.task, render_images=False)
        expert, states = make_expert(self.task), []
        try:
            for e in range(episodes):
                env.reset(seed=seed + e)
                expert.reset()
                done = False
                while not done:
                    _, _, terminated, truncated, _ = env.step(expert.act(env))
                    states.append(env.qpos)
                    done = terminated or truncated
        finally:
            env.close()
        return np.asarray(states)

    def close(self) -> None:
        self.env.close()


class _MetaWorldScene:
    """A MetaWorld task's scene (the Sawyer) as the renderer drives it; no distractors (its
    compiled model has no spare geoms), the task's own objects instead."""

    def __init__(self, task: str, camera: str, image_size: tuple[int, int]) -> None:
        from .metaworld_env import MetaWorldEnv

        self.env = MetaWorldEnv(task, image_size=image_size, camera_name=camera, render_images=False)
        self.robot_name, self.task, self.camera_name = "sawyer", task, camera
        self.robot, self.model, self.data = self.env.robot, self.env.model, self.env.data
        self.qpos_adr = self.env.qpos_adr
        self.mimics: list[tuple[int, int, float, float]] = []
        self.distractors: list[int] = []
        self.home = self.env.reset(seed=0)[0]["qpos"]  # the arm's pose at reset

    def camera(self) -> Camera:
        return self.env.camera()

    def reset(self, seed: int) -> None:
        self.env.reset(seed=seed)

    def move_camera(self, T_cam_world: np.ndarray | torch.Tensor) -> Camera:
        return self.env.move_camera(T_cam_world)

    def render(self) -> np.ndarray:
        return self.env.render_camera()

    def expert_states(self, episodes: int, seed: int) -> np.ndarray:
        from .metaworld_env import expert_policy

        expert, states = expert_policy(self.task), []
        for e in range(episodes):
            self.env.reset(seed=seed + e)
            for _ in range(150):
                obs, _, terminated, truncated, _ = self.env.step(expert.get_action(self.env.last_state))
                states.append(obs["qpos"])
                if terminated or truncated:
                    break
        return np.asarray(states)

    def close(self) -> None:
        self.env.close()


SCENES = ("tabletop", "metaworld")


class KeypointRenderer:
    """Render randomised labelled images of a robot in a scene.

    Args:
        robot: robot spec name (tabletop), or the MetaWorld task (``scene="metaworld"``: the Sawyer).
        links: the keypoint links (names in the robot's description; MetaWorld: MJCF bodies).
        camera: the camera to render from (its pose is randomised around the scene's).
        image_size: (W, H) of the images.
        task: the tabletop task whose objects and expert motion appear (tabletop).
        randomisation: the ranges.
        scene: ``tabletop`` or ``metaworld``.
    """

    def __init__(
        self,
        robot: str,
        links: list[str],
        camera: str = "front",
        image_size: tuple[int, int] = (64, 64),
        task: str = "press_button",
        randomisation: RenderRandomisation | None = None,
        scene: str = "tabletop",
    ) -> None:
        self.randomisation = randomisation or RenderRandomisation()
        r = self.randomisation
        if scene == "tabletop":
            self.scene: _TabletopScene | _MetaWorldScene = _TabletopScene(
                robot, task, camera, image_size, r.distractors
            )
        elif scene == "metaworld":
            self.scene = _MetaWorldScene(robot, camera, image_size)
        else:
            raise GeoPropError(f"scene must be one of {SCENES}, got {scene!r}")
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.links = list(links)
        self.points = self.scene.robot.link_model(self.links)
        self.nominal: Camera = self.scene.camera()
        m = self.scene.model
        self._nominal_rgba = m.geom_rgba.copy()
        self._nominal_light = (m.light_diffuse.copy(), m.light_dir.copy())
        self._expert_states: np.ndarray | None = None

    def close(self) -> None:
        self.scene.close()

    # ------------------------------------------------------------------ states
    def expert_states(self, episodes: int = 12, seed: int = 700_000) -> np.ndarray:
        """Joint states (M, J) of the scripted expert's episodes (rolled out once, no images)."""
        if self._expert_states is None:
            self._expert_states = self.scene.expert_states(episodes, seed)
        return self._expert_states

    def _draw_q(self, rng: np.random.Generator) -> np.ndarray:
        robot, r = self.scene.robot, self.randomisation
        lim = robot.joint_limits.double().numpy()
        for _ in range(100):
            if rng.random() < r.expert_fraction:
                states = self.expert_states()
                q = states[rng.integers(len(states))] + rng.normal(0.0, 0.05, size=lim.shape[0])
            else:
                q = self.scene.home + rng.uniform(-1.0, 1.0, size=lim.shape[0]) * r.joint_spread_rad
            q = np.clip(q, lim[:, 0], lim[:, 1])
            points = self.points(torch.as_tensor(q, dtype=self.points.dtype)).position.double().numpy()
            if points[:, 2].min() > -1e-9:  # no keypoint under the table top (the base sits on it)
                return q
        raise GeoPropError("could not draw a joint state with every keypoint above the table in 100 tries")

    def _set_q(self, q: np.ndarray) -> None:
        data = self.scene.data
        data.qpos[self.scene.qpos_adr] = q
        for adr, master, mult, offset in self.scene.mimics:
            data.qpos[adr] = mult * q[master] + offset
        mujoco.mj_forward(self.scene.model, data)

    # ------------------------------------------------------------------ looks
    def _randomise_looks(self, rng: np.random.Generator) -> None:
        m, r = self.scene.model, self.randomisation
        m.geom_rgba[:] = self._nominal_rgba
        if rng.random() < r.colour_fraction:
            visible = m.geom_rgba[:, 3] > 0
            m.geom_rgba[visible, :3] = rng.uniform(0.05, 0.95, size=(int(visible.sum()), 3))
        diffuse, direction = self._nominal_light
        m.light_diffuse[:] = diffuse * rng.uniform(*r.light_range, size=(len(diffuse), 1))
        tilted = direction + rng.normal(0.0, 0.25, size=direction.shape)
        m.light_dir[:] = tilted / np.linalg.norm(tilted, axis=1, keepdims=True)
        for gid in self.scene.distractors:
            if rng.random() < 0.5:
                m.geom_pos[gid] = DISTRACTOR_PARKED
                continue
            m.geom_type[gid] = rng.choice(
                [mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CYLINDER]
            )
            m.geom_size[gid] = rng.uniform(0.01, 0.06, size=3)
            m.geom_pos[gid] = [rng.uniform(0.15, 0.85), rng.uniform(-0.5, 0.5), rng.uniform(0.0, 0.5)]
            m.geom_rgba[gid] = [*rng.uniform(0.0, 1.0, size=3), 1.0]

    def _restore(self) -> None:
        """The scene's own camera, colours and lights again."""
        m = self.scene.model
        m.geom_rgba[:] = self._nominal_rgba
        m.light_diffuse[:], m.light_dir[:] = self._nominal_light
        for gid in self.scene.distractors:
            m.geom_pos[gid] = DISTRACTOR_PARKED
        self.scene.move_camera(self.nominal.T_cam_world)

    # ------------------------------------------------------------------ renders
    def render(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One labelled render from ``seed``: (image, uv_px (K, 2), in_view (K,), q, T_cam_world)."""
        rng = np.random.default_rng(seed)
        r = self.randomisation
        self.scene.reset(int(rng.integers(2**31)))
        drift = sample_drifts(1, r.camera_shift_m, r.camera_turn_deg, seed=rng, magnitudes="uniform")[0]
        camera = self.scene.move_camera(drift.apply(self.nominal).T_cam_world)
        self._randomise_looks(rng)
        q = self._draw_q(rng)
        self._set_q(q)
        image = self.scene.render()
        points = self.points(torch.as_tensor(q, dtype=self.points.dtype)).position.double().numpy()
        uv, depth, _ = camera.project(points)
        W, H = self.image_size
        in_view = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        return image, uv.astype(np.float32), in_view, q, camera.T_cam_world.double().numpy()

    def renders(self, seeds: range | list[int], progress: bool = False) -> KeypointRenders:
        """Labelled renders, one per seed (the same seed gives the same render); the scene is
        back at its own camera and looks afterwards."""
        seeds = list(seeds)
        if progress:
            from tqdm.auto import tqdm

            seeds_iter = tqdm(seeds, desc="rendering keypoint images", unit="img")
        else:
            seeds_iter = seeds
        try:
            out = [self.render(s) for s in seeds_iter]
        finally:
            self._restore()
        return KeypointRenders(*(np.stack(x) for x in zip(*out, strict=True)))  # type: ignore[arg-type]
