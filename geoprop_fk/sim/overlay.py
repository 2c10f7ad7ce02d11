"""One rendered frame with the projected end effector and its grounding cell drawn (``geoprop-fk demo`` / ``overlay``)."""

from __future__ import annotations

from pathlib import Path

import torch

from ..camera import FeatureGrid
from ..viz import overlay_for_camera, save_png
from .collect import expert_actor, make_env


def write_overlay(
    kind: str, task: str, out: Path, size: int, seed: int, robot: str = "panda", steps: int = 0, scale: int = 2
) -> Path:
    """Render a frame, project the EE and draw the grounded cell (stride-16 grid)."""
    env = make_env(kind, task, (size, size), robot)
    try:
        obs, info = env.reset(seed=seed)
        if steps:
            act, reset = expert_actor(kind, env)
            reset()
            for _ in range(steps):
                obs, _, _, _, info = env.step(act())
        name, camera = next(iter(info["cameras"].items()))
        image = obs["images"][name]
        grid = FeatureGrid.resnet(16, size, size)
        uv, _, visible = camera.project(obs["ee_pos"])
        print(
            f"{kind}/{task}: camera {name!r}, EE pixel(s) {uv.round(2).tolist()}, visible {visible.tolist()}, cell {grid.aligned_cell(torch.as_tensor(uv)).tolist()}"
        )
        return save_png(out, overlay_for_camera(image, camera, obs["ee_pos"], grid, scale))
    finally:
        env.close()
