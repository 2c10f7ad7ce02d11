"""Board corner detection with sub-pixel refinement."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..boards import Board, CharucoSpec, CheckerBoard
from ..exceptions import CalibrationError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def read_image(path: str | Path) -> np.ndarray:
    """Read an image as grayscale uint8; a clear error for unreadable files."""
    import cv2

    path = Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise CalibrationError(f"cannot read image file {path} (missing, not an image, or corrupt)")
    return img


def list_images(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"image folder not found: {folder}")
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def detect_corners(gray: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray] | None:
    """Detect board corners: (corners (N, 2) float64 px, ids (N,) indices into
    ``board.object_points()``), or None when the board is not found."""
    import cv2

    if isinstance(board, CheckerBoard):
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        found, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=flags)
        if not found:
            return None
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
        return corners.reshape(-1, 2).astype(np.float64), np.arange(board.n_corners)
    if isinstance(board, CharucoSpec):
        detector = cv2.aruco.CharucoDetector(board.opencv_board())
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < 6:
            return None
        return corners.reshape(-1, 2).astype(np.float64), ids.reshape(-1).astype(np.int64)
    raise CalibrationError(f"unsupported board {board!r}")


def detect_in_files(
    paths: list[Path], board: Board, progress: bool = True
) -> dict[Path, tuple[np.ndarray, np.ndarray]]:
    """Detect in every file; files without a board are skipped with a warning naming them."""
    from tqdm import tqdm

    found = {}
    for path in tqdm(paths, desc="detect corners", unit="img", disable=not progress or len(paths) < 10, leave=False):
        result = detect_corners(read_image(path), board)
        if result is None:
            warnings.warn(f"no {type(board).__name__} found in {path}; skipping it", stacklevel=2)
            continue
        found[path] = result
    return found
