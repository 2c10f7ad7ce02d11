"""Tabletop tasks with small objects: objects, randomised placement and success tests.

- ``press_button``: press a 3 cm button (a spring-loaded cap on a slide joint) at a random
  place; success when the cap is pushed down 8 mm.
- ``push_puck``: push a 4 cm puck onto a 6 cm target disc; success when the puck's centre is
  within 2.5 cm of the target's.
- ``pick_place``: pick a 3 cm cube and put it into a bowl; success when the cube rests inside
  the bowl's rim.

Fixed objects (button, target, bowl) are placed by moving their bodies in the compiled model;
free objects by setting their free joint. All positions are in the world (= robot base) frame,
table top at z = 0. Objects are placed in the task's ``workspace`` (x range, y range), the Panda's
:data:`WORKSPACE_X` / :data:`WORKSPACE_Y` unless the environment sets the robot's own
(:func:`geoprop_fk.sim.scene.tabletop_layout`).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .scene import WORLD_CONAFFINITY, WORLD_CONTYPE

WORKSPACE_X = (0.42, 0.62)
WORKSPACE_Y = (-0.18, 0.18)
Workspace = tuple[tuple[float, float], tuple[float, float]]  # ((x_lo, x_hi), (y_lo, y_hi))


def _geom(
    body: mujoco.MjsBody,
    name: str,
    kind: int,
    size: list[float],
    rgba: list[float],
    pos: list[float] | None = None,
    collide: bool = True,
) -> mujoco.MjsGeom:
    g = body.add_geom(name=name, type=kind, size=size, rgba=rgba, pos=[0.0, 0.0, 0.0] if pos is None else pos)
    g.contype, g.conaffinity = (WORLD_CONTYPE, WORLD_CONAFFINITY) if collide else (0, 0)
    return g


def _free_body(spec: mujoco.MjSpec, name: str, height: float) -> mujoco.MjsBody:
    """A body with a free joint ``<name>_free`` resting at ``height`` on the table."""
    body = spec.worldbody.add_body(name=name, pos=[0.5, 0.0, height])
    body.add_freejoint().name = f"{name}_free"
    return body


def _set_free_pose(
    model: mujoco.MjModel, data: mujoco.MjData, name: str, xy: np.ndarray, z: float, yaw: float = 0.0
) -> None:
    adr = model.joint(f"{name}_free").qposadr[0]
    data.qpos[adr : adr + 7] = [xy[0], xy[1], z, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]


def _sample_pair(
    rng: np.random.Generator,
    workspace: Workspace,
    margins: tuple[float, float],
    distance: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Two positions in the workspace ``distance[0]..distance[1]`` apart (best effort)."""
    for _ in range(100):
        a, b = _sample_xy(rng, workspace, margins[0]), _sample_xy(rng, workspace, margins[1])
        if distance[0] <= np.linalg.norm(a - b) <= distance[1]:
            break
    return a, b


def _sample_xy(rng: np.random.Generator, workspace: Workspace, margin: float = 0.0) -> np.ndarray:
    (x_lo, x_hi), (y_lo, y_hi) = workspace
    return np.array([rng.uniform(x_lo + margin, x_hi - margin), rng.uniform(y_lo + margin, y_hi - margin)])


@dataclass
class Task:
    """Base class: ``build`` adds objects to the spec, ``reset`` places them, ``success``."""

    name: str = "task"
    max_steps: int = 150
    workspace: Workspace = (WORKSPACE_X, WORKSPACE_Y)

    def build(self, spec: mujoco.MjSpec) -> None:
        raise NotImplementedError

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        raise NotImplementedError

    def object_positions(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """Privileged object state for the scripted expert and for logging."""
        raise NotImplementedError


class PressButton(Task):
    def __init__(self) -> None:
        super().__init__("press_button", 120)

    def build(self, spec: mujoco.MjSpec) -> None:
        base = spec.worldbody.add_body(name="button_base")
        _geom(
            base, "button_housing", mujoco.mjtGeom.mjGEOM_BOX, [0.035, 0.035, 0.01], [0.2, 0.2, 0.22, 1], [0, 0, 0.01]
        )
        cap = base.add_body(name="button_cap", pos=[0, 0, 0.02])
        slide = mujoco.mjtJoint.mjJNT_SLIDE
        joint = cap.add_joint(name="button_press", type=slide, axis=[0, 0, 1], range=[-0.012, 0.0])
        joint.limited, joint.stiffness, joint.damping = True, 40.0, 1.0
        g = _geom(cap, "button", mujoco.mjtGeom.mjGEOM_CYLINDER, [0.015, 0.008, 0], [0.85, 0.1, 0.1, 1], [0, 0, 0.008])
        g.mass = 0.02

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        model.body("button_base").pos[:2] = _sample_xy(rng, self.workspace, 0.02)

    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        return bool(data.qpos[model.joint("button_press").qposadr[0]] < -0.008)

    def object_positions(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {"button": data.geom("button").xpos.copy()}


class PushPuck(Task):
    def __init__(self) -> None:
        super().__init__("push_puck", 200)

    def build(self, spec: mujoco.MjSpec) -> None:
        puck = _free_body(spec, "puck", 0.011)
        g = _geom(puck, "puck", mujoco.mjtGeom.mjGEOM_CYLINDER, [0.02, 0.01, 0], [0.1, 0.35, 0.85, 1])
        g.mass = 0.05
        g.friction = [0.4, 0.005, 0.0001]
        target = spec.worldbody.add_body(name="target")
        _geom(
            target,
            "target",
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            [0.03, 0.001, 0],
            [0.1, 0.8, 0.2, 1],
            [0, 0, 0.001],
            collide=False,
        )

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        puck, target = _sample_pair(rng, self.workspace, (0.03, 0.03), (0.08, 0.16))
        _set_free_pose(model, data, "puck", puck, 0.0105)
        model.body("target").pos[:2] = target

    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        return bool(np.linalg.norm(data.body("puck").xpos[:2] - data.body("target").xpos[:2]) < 0.025)

    def object_positions(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {"puck": data.body("puck").xpos.copy(), "target": data.body("target").xpos.copy()}


class PickPlace(Task):
    BOWL_RADIUS = 0.055
    BOWL_WALL = 0.035

    def __init__(self) -> None:
        super().__init__("pick_place", 220)

    def build(self, spec: mujoco.MjSpec) -> None:
        cube = _free_body(spec, "cube", 0.015)
        g = _geom(cube, "cube", mujoco.mjtGeom.mjGEOM_BOX, [0.015, 0.015, 0.015], [0.9, 0.55, 0.1, 1])
        g.mass = 0.03
        g.friction = [1.5, 0.01, 0.001]
        g.condim = 4
        bowl = spec.worldbody.add_body(name="bowl")
        _geom(
            bowl,
            "bowl_bottom",
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            [self.BOWL_RADIUS, 0.003, 0],
            [0.9, 0.9, 0.92, 1],
            [0, 0, 0.003],
        )
        n = 12
        for i in range(n):
            a = 2 * np.pi * i / n
            w = _geom(
                bowl,
                f"bowl_wall{i}",
                mujoco.mjtGeom.mjGEOM_BOX,
                [0.004, self.BOWL_RADIUS * np.tan(np.pi / n) + 0.002, self.BOWL_WALL / 2],
                [0.9, 0.9, 0.92, 1],
                [self.BOWL_RADIUS * np.cos(a), self.BOWL_RADIUS * np.sin(a), self.BOWL_WALL / 2],
            )
            w.quat = [np.cos(a / 2), 0, 0, np.sin(a / 2)]

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        cube, bowl = _sample_pair(rng, self.workspace, (0.02, 0.06), (0.12, 0.25))
        _set_free_pose(model, data, "cube", cube, 0.015, rng.uniform(-0.4, 0.4))
        model.body("bowl").pos[:2] = bowl

    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        cube, bowl = data.body("cube").xpos, data.body("bowl").xpos
        return bool(np.linalg.norm(cube[:2] - bowl[:2]) < self.BOWL_RADIUS - 0.012 and cube[2] < 0.03)

    def object_positions(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {"cube": data.body("cube").xpos.copy(), "bowl": data.body("bowl").xpos.copy()}


TASKS: dict[str, type[Task]] = {"press_button": PressButton, "push_puck": PushPuck, "pick_place": PickPlace}


def make_task(name: str) -> Task:
    from ..exceptions import GeoPropError

    if name not in TASKS:
        raise GeoPropError(f"unknown tabletop task {name!r}; known tasks: {sorted(TASKS)}")
    return TASKS[name]()
