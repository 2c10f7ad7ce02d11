"""A video (MP4/GIF through imageio) or PNG strip of one evaluation episode, drawn as the
policy sees it: the image resized and centre-cropped like the policy's input, the projected EE
(red dot) and its grounding cell (orange box) from the camera the policy used (a drifted camera
draws where the policy looks, not where the EE is)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import Camera, FeatureGrid
from ..exceptions import GeoPropError

VIDEO_SUFFIXES = (".mp4", ".gif", ".png")
STRIP_FRAMES = 8


def check_video_path(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise GeoPropError(
            f"video path must end in one of {VIDEO_SUFFIXES} (PNG: a strip of frames), got {str(path)!r}"
        )
    return path


def policy_view(image_rgb: np.ndarray, raw_camera: Camera, policy: Any) -> tuple[np.ndarray, Camera]:
    """A raw env frame (H, W, 3) as the policy's input (resize, centre crop) and its camera."""
    import cv2

    from ..camera.camera import center_crop_offset
    from ..policy.preprocess import policy_camera

    cfg = policy.config
    img = np.asarray(image_rgb)
    if cfg.image_size is not None and (img.shape[1], img.shape[0]) != tuple(cfg.image_size):
        img = cv2.resize(img, tuple(cfg.image_size), interpolation=cv2.INTER_AREA)
    if cfg.crop_size is not None:
        x0, y0 = center_crop_offset((img.shape[1], img.shape[0]), cfg.crop_size)
        img = img[y0 : y0 + cfg.crop_size[1], x0 : x0 + cfg.crop_size[0]]
    return np.ascontiguousarray(img), policy_camera(raw_camera, cfg.image_size, cfg.crop_size)


def write_episode_video(
    path: str | Path,
    frames: list[tuple[np.ndarray, np.ndarray]],
    raw_camera: Camera | Sequence[Camera],
    policy: Any,
    fps: int = 20,
    scale: int = 4,
) -> Path:
    """Write ``.mp4``/``.gif`` (every frame) or ``.png`` (a strip of 8 frames, evenly spaced) of
    (raw image (H, W, 3), EE positions (A, 3)) per step, drawn at ``scale`` with ``raw_camera``
    (one for all frames, or one per frame: a calibration tracked online)."""
    from ..viz import overlay_for_camera, save_png

    path = check_video_path(path)
    grid: FeatureGrid | None = getattr(policy.encoder, "target_grid", None)
    per_frame = [raw_camera] * len(frames) if isinstance(raw_camera, Camera) else list(raw_camera)
    if len(per_frame) != len(frames):
        raise GeoPropError(f"write_episode_video: {len(per_frame)} cameras for {len(frames)} frames")
    images = []
    for (image, ee_world), raw in zip(frames, per_frame, strict=True):
        view, camera = policy_view(image, raw, policy)
        images.append(
            overlay_for_camera(view, camera, ee_world, grid or FeatureGrid.resnet(16, *view.shape[1::-1]), scale)
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".png":
        idx = np.unique(np.linspace(0, len(images) - 1, min(STRIP_FRAMES, len(images))).round().astype(int))
        return save_png(path, np.concatenate([images[i] for i in idx], axis=1))
    import imageio.v2 as imageio

    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, images, duration=1000.0 / fps, loop=0)
    else:  # macro_block_size=1: any frame size (no silent resize)
        imageio.mimsave(path, images, fps=fps, codec="libx264", macro_block_size=1)
    return path
