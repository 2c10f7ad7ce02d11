"""Scripted experts for the tabletop tasks: waypoint state machines + IK through our own FK.

Each expert reads privileged object positions from the simulator, chooses an EE waypoint, moves
the EE towards it by at most ``max_step_m`` per control step with the gripper pointing down, and
solves damped-least-squares IK (:func:`geoprop_fk.sim.ik.solve_ik`) for the joint targets. The
tool-down orientation and the hover height above objects are the robot's
(:class:`geoprop_fk.sim.scene.TabletopLayout`).
"""

from __future__ import annotations

import numpy as np

from .ik import solve_ik
from .tabletop import TabletopEnv

DOWN = np.diag([1.0, -1.0, -1.0])  # TCP z axis pointing at the table


class Expert:
    """Base expert: ``act(env) -> joint targets``."""

    max_step_m = 0.02

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.phase, self.timer = 0, 0

    def move(self, env: TabletopEnv, target: np.ndarray, open_: bool = True) -> np.ndarray:
        q = env.qpos
        ee = env.data.xpos[env._ee_body[0]]
        delta = np.asarray(target) - ee
        dist = np.linalg.norm(delta)
        waypoint = ee + delta * min(1.0, self.max_step_m / max(dist, 1e-9))
        down = DOWN if env.layout.down_yaw_deg == 0.0 else env.layout.tool_down()
        q_t = solve_ik(env.robot, q, waypoint, down)
        g = env.robot.grippers[0]
        if g is not None:
            q_t[env.robot.joint_names.index(g.joint)] = g.open if open_ else g.closed
        return q_t

    def ee(self, env: TabletopEnv) -> np.ndarray:
        return env.data.xpos[env._ee_body[0]].copy()

    def near(self, env: TabletopEnv, target: np.ndarray, tol: float = 0.01) -> bool:
        return bool(np.linalg.norm(self.ee(env) - target) < tol)

    def act(self, env: TabletopEnv) -> np.ndarray:
        raise NotImplementedError


class PressButtonExpert(Expert):
    def act(self, env: TabletopEnv) -> np.ndarray:
        button = env.task.object_positions(env.model, env.data)["button"]
        above = button + [0, 0, env.layout.hover_height]
        if self.phase == 0:
            if self.near(env, above, 0.015):
                self.phase = 1
            return self.move(env, above, open_=env.layout.press_open)
        return self.move(env, button + [0, 0, -0.01], open_=env.layout.press_open)


class PushPuckExpert(Expert):
    max_step_m = 0.015

    def act(self, env: TabletopEnv) -> np.ndarray:
        obj = env.task.object_positions(env.model, env.data)
        puck, target = obj["puck"], obj["target"]
        direction = target[:2] - puck[:2]
        dist = np.linalg.norm(direction)
        direction = direction / max(dist, 1e-9)
        behind = np.r_[puck[:2] - 0.05 * direction, env.layout.push_height]
        if self.phase == 0:  # above the start of the push
            goal = behind + [0, 0, env.layout.hover_height]
            if self.near(env, goal, 0.015):
                self.phase = 1
            return self.move(env, goal, open_=False)
        if self.phase == 1:  # down behind the puck
            if self.near(env, behind, 0.01):
                self.phase = 2
            return self.move(env, behind, open_=False)
        # Push through the puck towards the target; re-approach if it slid off the line.
        ee = self.ee(env)
        to_puck = puck[:2] - ee[:2]
        lateral = to_puck - direction * (to_puck @ direction)
        if np.linalg.norm(lateral) > 0.02 or to_puck @ direction < 0:
            self.phase = 0
        push_goal = np.r_[target[:2] - 0.02 * direction, env.layout.push_height]
        return self.move(env, push_goal + np.r_[lateral * 0.5, 0], open_=False)


class PickPlaceExpert(Expert):
    def act(self, env: TabletopEnv) -> np.ndarray:
        obj = env.task.object_positions(env.model, env.data)
        cube, bowl = obj["cube"], obj["bowl"]
        self.timer += 1
        if self.phase == 0:  # above the cube, open
            goal = cube + [0, 0, env.layout.hover_height]
            if self.near(env, goal, 0.012):
                self.phase, self.timer = 1, 0
            return self.move(env, goal, open_=True)
        if self.phase == 1:  # descend
            goal = np.r_[cube[:2], 0.012]
            if self.near(env, goal, 0.006):
                self.phase, self.timer = 2, 0
            return self.move(env, goal, open_=True)
        if self.phase == 2:  # close
            if self.timer > 6:
                self.phase, self.timer = 3, 0
            return self.move(env, np.r_[cube[:2], 0.012], open_=False)
        if self.phase == 3:  # lift and carry
            goal = np.r_[bowl[:2], 0.12]
            if self.near(env, goal, 0.015):
                self.phase, self.timer = 4, 0
            lift = self.ee(env)[2] < 0.1 and np.linalg.norm(self.ee(env)[:2] - cube[:2]) < 0.02
            return self.move(env, np.r_[cube[:2], 0.13] if lift else goal, open_=False)
        if self.phase == 4:  # lower into the bowl and release
            goal = np.r_[bowl[:2], 0.06]
            if self.near(env, goal, 0.01) or self.timer > 20:
                self.phase, self.timer = 5, 0
            return self.move(env, goal, open_=False)
        return self.move(env, np.r_[bowl[:2], 0.12], open_=True)


EXPERTS = {"press_button": PressButtonExpert, "push_puck": PushPuckExpert, "pick_place": PickPlaceExpert}


def make_expert(task: str) -> Expert:
    return EXPERTS[task]()


def run_expert_episode(env: TabletopEnv, seed: int, expert: Expert | None = None) -> tuple[bool, int]:
    """Roll out the task's expert from ``reset(seed)``; returns (success, steps)."""
    expert = expert or make_expert(env.task.name)
    expert.reset()
    env.reset(seed=seed)
    for step in range(env.max_steps):
        _, _, terminated, truncated, info = env.step(expert.act(env))
        if terminated:
            return True, step + 1
        if truncated:
            break
    return False, env.max_steps
