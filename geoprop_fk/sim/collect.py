"""Collect scripted demonstrations into a dataset (``geoprop-fk collect``)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ..data import EpisodeWriter
from ..exceptions import GeoPropError

ENV_KINDS = ("tabletop", "metaworld")


@dataclass
class CollectionReport:
    path: Path
    succeeded: int
    failed: int
    steps: int
    seconds: float


def make_env(
    kind: str, task: str, image_size: tuple[int, int], robot: str = "panda", render_images: bool = True
) -> Any:
    """A TabletopEnv or MetaWorldEnv by kind."""
    if kind == "tabletop":
        from .tabletop import TabletopEnv

        return TabletopEnv(robot, task, image_size=image_size, render_images=render_images)
    if kind == "metaworld":
        from .metaworld_env import MetaWorldEnv

        return MetaWorldEnv(task, image_size=image_size, render_images=render_images)
    raise GeoPropError(f"unknown environment kind {kind!r}; choose one of {ENV_KINDS}")


def expert_actor(kind: str, env: Any) -> tuple[Any, Any]:
    """The scripted expert of an environment: (act() -> action, reset())."""
    if kind == "tabletop":
        from .experts import make_expert

        expert = make_expert(env.task.name)
        return lambda: expert.act(env), expert.reset
    from .metaworld_env import expert_policy

    policy = expert_policy(env.task)
    return lambda: policy.get_action(env.last_state), lambda: None


def record_episode(kind: str, env: Any, seed: int) -> tuple[bool, dict[str, np.ndarray]]:
    """Run the scripted expert once; returns (success, per-step arrays)."""
    act, reset = expert_actor(kind, env)
    reset()
    obs, _ = env.reset(seed=seed)
    steps: dict[str, list[np.ndarray]] = {}
    success = False
    for _ in range(env.max_steps):
        action = np.asarray(act(), dtype=np.float64)
        record = {f"img_{n}": im for n, im in obs["images"].items()}
        record.update({k: np.asarray(v) for k, v in obs.items() if k != "images"})
        record["action"] = action
        for k, v in record.items():
            steps.setdefault(k, []).append(v)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated:
            success = True
            break
        if truncated:
            break
    return success, {k: np.stack(v) for k, v in steps.items()}


def collect_demos(
    kind: str,
    task: str,
    n: int,
    out: str | Path,
    image_size: tuple[int, int] = (96, 96),
    seed: int = 0,
    robot: str = "panda",
    max_attempts: int | None = None,
    progress: bool = True,
) -> CollectionReport:
    """Collect ``n`` successful expert demonstrations (failed ones are dropped and counted,
    and a new seed is tried, up to ``max_attempts`` = 2n by default)."""
    import time

    if n < 1:
        raise GeoPropError(f"n must be >= 1, got {n}")
    env = make_env(kind, task, image_size, robot)
    max_attempts = max_attempts or 2 * n
    cameras = {name: cam.to_dict() for name, cam in env.cameras.items()}
    attrs = {
        "env": kind,
        "task": task,
        "robot": getattr(env.robot, "name", robot),
        "joint_names": list(env.robot.joint_names),
        "ee_links": list(env.robot.ee_links),
        "image_size": list(image_size),
        "cameras": cameras,
        "seed": seed,
        "control_hz": 20 if kind == "tabletop" else 80,
        "action": "joint targets (robot.joint_names order)"
        if kind == "tabletop"
        else "xyz mocap delta (x0.01 m) + gripper effort",
    }
    writer = EpisodeWriter(out, attrs)
    t0 = time.perf_counter()
    failed = steps = attempt = 0
    bar = tqdm(total=n, desc=f"collect {task}", unit="demo", disable=not progress)
    try:
        while len(writer.episodes) < n and attempt < max_attempts:
            ok, episode = record_episode(kind, env, seed + attempt)
            attempt += 1
            if ok:
                writer.add_episode(episode)
                steps += len(episode["action"])
                bar.update(1)
            else:
                failed += 1
            bar.set_postfix(failed=failed)
    finally:
        bar.close()
        env.close()
    if not writer.episodes:
        raise GeoPropError(f"the {task} expert failed all {attempt} attempts; nothing was written to {out}")
    if len(writer.episodes) < n:
        warnings.warn(f"only {len(writer.episodes)} of {n} demos succeeded in {attempt} attempts", stacklevel=2)
    writer.attrs.update(n_failed=failed, n_attempts=attempt)
    path = writer.save()
    return CollectionReport(path, len(writer.episodes), failed, steps, time.perf_counter() - t0)
