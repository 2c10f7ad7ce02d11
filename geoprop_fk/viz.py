"""Overlays as in the paper's figures: the projected EE (red dot) and the feature cell GeoProp
grounds on (orange box)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .camera import Camera, FeatureGrid


def draw_grounding(
    image_rgb: np.ndarray,
    uv_px: np.ndarray,
    grid: FeatureGrid,
    scale: int = 1,
    visible: np.ndarray | None = None,
) -> np.ndarray:
    """Draw red dots at ``uv_px`` (A, 2) and orange boxes around the aligned cells of ``grid``.

    Args:
        image_rgb: uint8 (H, W, 3).
        scale: upscale factor applied first (nearest), so small policy images stay legible.

    Returns:
        uint8 RGB image (H*scale, W*scale, 3).
    """
    import cv2

    img = np.ascontiguousarray(np.repeat(np.repeat(image_rgb, scale, 0), scale, 1))
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    vis = np.ones(len(uv), dtype=bool) if visible is None else np.asarray(visible).reshape(-1)
    import torch

    cells = grid.aligned_cell(torch.as_tensor(uv)).numpy()
    for (u, v), (c, r), ok in zip(uv, cells, vis, strict=True):
        if not ok:
            continue
        cu, cv_ = grid.to_pixels(torch.tensor([float(c), float(r)])).tolist()
        half = grid.stride / 2.0
        p0 = (int(round((cu - half + 0.5) * scale)), int(round((cv_ - half + 0.5) * scale)))
        p1 = (int(round((cu + half + 0.5) * scale)) - 1, int(round((cv_ + half + 0.5) * scale)) - 1)
        cv2.rectangle(img, p0, p1, (255, 140, 0), max(1, scale // 2))
        centre = (int(round((u + 0.5) * scale - 0.5)), int(round((v + 0.5) * scale - 0.5)))
        cv2.circle(img, centre, max(2, scale), (230, 20, 20), -1)
    return img


def save_png(path: str | Path, image_rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image as PNG (creates the folder)."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return path


def overlay_for_camera(
    image_rgb: np.ndarray, camera: Camera, ee_world: np.ndarray, grid: FeatureGrid, scale: int = 1
) -> np.ndarray:
    """Project ``ee_world`` (A, 3) with ``camera`` and draw the grounding overlay."""
    uv, _, visible = camera.project(np.asarray(ee_world, dtype=np.float64).reshape(-1, 3))
    return draw_grounding(image_rgb, uv, grid, scale, visible)
