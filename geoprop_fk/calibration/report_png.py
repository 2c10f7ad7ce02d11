"""A PNG for the user to look at: detected corners (green circles) and reprojected ones (red +)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..viz import save_png


def draw_corners(
    gray_or_rgb: np.ndarray, detected: np.ndarray, reprojected: np.ndarray | None = None, label: str = ""
) -> np.ndarray:
    """RGB image with detected (green) and reprojected (red) corners and an optional label."""
    import cv2

    img = gray_or_rgb if gray_or_rgb.ndim == 3 else cv2.cvtColor(gray_or_rgb, cv2.COLOR_GRAY2RGB)
    img = np.ascontiguousarray(img.copy())
    for u, v in np.asarray(detected).reshape(-1, 2):
        cv2.circle(img, (int(round(u)), int(round(v))), 4, (0, 200, 0), 1, cv2.LINE_AA)
    if reprojected is not None:
        for u, v in np.asarray(reprojected).reshape(-1, 2):
            p = (int(round(u)), int(round(v)))
            cv2.drawMarker(img, p, (230, 0, 0), cv2.MARKER_CROSS, 6, 1)
    if label:
        cv2.putText(img, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 0), 1, cv2.LINE_AA)
    return img


def save_corner_png(
    path: str | Path, image: np.ndarray, detected: np.ndarray, reprojected: np.ndarray | None = None, label: str = ""
) -> Path:
    return save_png(path, draw_corners(image, detected, reprojected, label))
