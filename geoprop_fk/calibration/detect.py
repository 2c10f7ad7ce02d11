"""Board corner detection with sub-pixel refinement."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from ..boards import Board, CharucoSpec, CheckerBoard
from ..exceptions import CalibrationError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: cornerSubPix's half window, as a fraction of the smallest spacing between neighbouring corners
#: in the view, and its bounds in px. A window that reaches the far edges of the squares around a
#: corner pulls it off; up to that, a larger window averages more pixels. On rendered views with
#: known corners (BENCHMARKS.md, "Corner detection") the error fell as the half window grew to
#: about 0.6 spacings and jumped past that (8-10 px spacing: 0.098 px RMS for 5 px, 0.176 for 6,
#: 1.145 for 7; 12-15 px: 0.085 for 7 against 0.098 for 5); 0.55, rounded down, keeps clear of
#: the jump.
SUBPIX_WINDOW_FRACTION = 0.55
SUBPIX_HALF_WINDOW_PX = (2, 7)
#: A checkerboard corner further than this fraction of the local corner spacing from where its
#: grid neighbours put it is a misdetection and is dropped.
MISPLACED_FRACTION = 0.25


def read_image(path: str | Path) -> np.ndarray:
    """Read an image as grayscale uint8; a clear error for unreadable files."""
    import cv2

    path = Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise CalibrationError(f"cannot read image file {path} (missing, not an image, or corrupt)")
    return img


def natural_key(path: Path) -> list[int | str]:
    """Sort key of a file name with its numbers compared as numbers (``img_2`` before ``img_10``)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def list_images(folder: str | Path) -> list[Path]:
    """The image files of ``folder`` (by suffix, :data:`IMAGE_SUFFIXES`) in natural name order
    (numbers compared as numbers: the order hand-eye pairs them with the joint rows). Hidden
    files (``.name``, e.g. macOS's ``._view_000.png`` copies) are left out."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"image folder not found: {folder}")
    images = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")]
    return sorted(images, key=natural_key)


def smallest_corner_spacing_px(
    corners: np.ndarray, pattern_size: tuple[int, int], exclude: np.ndarray | None = None
) -> float | None:
    """The smallest distance (px) between grid neighbours among ``corners`` ((cols * rows, 2),
    row by row); pairs with a corner in ``exclude`` (indices) are not measured. None when no pair
    is left."""
    cols, rows = pattern_size
    grid = np.asarray(corners, dtype=np.float64).reshape(rows, cols, 2)
    ok = np.ones(rows * cols, dtype=bool)
    if exclude is not None and len(exclude):
        ok[np.asarray(exclude, dtype=np.int64)] = False
    ok = ok.reshape(rows, cols)
    measured = np.concatenate(
        [
            np.linalg.norm(np.diff(grid, axis=0), axis=2)[ok[1:] & ok[:-1]],
            np.linalg.norm(np.diff(grid, axis=1), axis=2)[ok[:, 1:] & ok[:, :-1]],
        ]
    )
    return float(measured.min()) if len(measured) else None


def subpix_half_window(corners: np.ndarray, pattern_size: tuple[int, int], exclude: np.ndarray | None = None) -> int:
    """cornerSubPix's half window (px) for a view: ``SUBPIX_WINDOW_FRACTION`` of the smallest
    distance between grid neighbours among ``corners`` ((cols * rows, 2) px, row by row), within
    ``SUBPIX_HALF_WINDOW_PX``. Pairs with a corner in ``exclude`` (indices) are not measured, so
    one misplaced corner does not shrink the window of the whole view."""
    low, high = SUBPIX_HALF_WINDOW_PX
    spacing = smallest_corner_spacing_px(corners, pattern_size, exclude)
    if spacing is None:
        return low
    return int(np.clip(np.floor(SUBPIX_WINDOW_FRACTION * spacing), low, high))


def misplaced_corners(corners: np.ndarray, pattern_size: tuple[int, int], limit: int | None = None) -> np.ndarray:
    """Indices of the checkerboard corners that their grid neighbours place elsewhere.

    Each corner is predicted by the homography from grid coordinates to pixels fitted to the
    corners up to two rows and columns away (itself excluded); one that lies more than
    ``MISPLACED_FRACTION`` of the local corner spacing from its prediction is misplaced. The worst
    such corner is removed and the others are checked again without it, until none is left, so a
    misdetection does not condemn its neighbours. Local fits keep lens distortion out of the test.

    Args:
        corners: (cols * rows, 2) px, row by row as ``cv2.findChessboardCorners`` gives them.
        pattern_size: (cols, rows) inner corners.
        limit: stop once more than this many are found (the caller refuses the view then).
    Returns:
        (K,) int64 indices, sorted.
    """
    import cv2

    cols, rows = pattern_size
    grid = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), -1).reshape(-1, 2).astype(np.float64)
    pts = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    kept = np.ones(len(pts), dtype=bool)
    while True:
        worst, worst_ratio = -1, MISPLACED_FRACTION
        for k in np.flatnonzero(kept):
            near = kept & (np.abs(grid - grid[k]).max(1) <= 2)
            near[k] = False
            if near.sum() < 6:
                continue
            H, _ = cv2.findHomography(grid[near], pts[near], 0)
            if H is None:
                continue
            predicted = cv2.perspectiveTransform(grid[k][None, None], H)[0, 0]
            steps = cv2.perspectiveTransform(np.array([[grid[k] + (1, 0), grid[k] + (0, 1)]]), H)[0] - predicted
            ratio = np.linalg.norm(pts[k] - predicted) / max(float(np.linalg.norm(steps, axis=1).min()), 1e-6)
            if ratio > worst_ratio:
                worst, worst_ratio = k, ratio
        if worst < 0:
            return np.flatnonzero(~kept).astype(np.int64)
        kept[worst] = False
        if limit is not None and int((~kept).sum()) > limit:
            return np.flatnonzero(~kept).astype(np.int64)


def detect_corners(gray: np.ndarray, board: Board, source: str = "the image") -> tuple[np.ndarray, np.ndarray] | None:
    """Detect board corners: (corners (N, 2) float64 px, ids (N,) indices into
    ``board.object_points()``), or None when the board is not found.

    Checkerboard corners that their grid neighbours place elsewhere (:func:`misplaced_corners`)
    are dropped with a warning naming ``source``; a view with more than a quarter of its corners
    misplaced is not used (None, with a warning)."""
    found, notes = detect_corners_with_notes(gray, board, source)
    for note in notes:
        warnings.warn(note, stacklevel=2)
    return found


def detect_corners_with_notes(
    gray: np.ndarray, board: Board, source: str
) -> tuple[tuple[np.ndarray, np.ndarray] | None, list[str]]:
    """:func:`detect_corners`, with its warnings returned instead of issued: (detections or None,
    the warnings' texts)."""
    import cv2

    if isinstance(board, CheckerBoard):
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        found, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=flags)
        if not found:
            return None, []
        limit = board.n_corners // 4
        raw = corners.reshape(-1, 2).astype(np.float64)
        half = subpix_half_window(raw, board.pattern_size, misplaced_corners(raw, board.pattern_size, limit))
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        corners = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), criteria)
        corners = corners.reshape(-1, 2).astype(np.float64)
        bad = misplaced_corners(corners, board.pattern_size, limit)
        if len(bad) > limit:
            return None, [
                f"{source}: more than {limit} of {board.n_corners} checkerboard corners disagree with their "
                "neighbours (a misdetected board); not using this view"
            ]
        notes = []
        if len(bad):
            notes.append(
                f"{source}: dropped {len(bad)} checkerboard corner(s) {bad.tolist()} (row-major indices) that their "
                f"grid neighbours place more than {MISPLACED_FRACTION:g} of a square away (misdetections)"
            )
        ids = np.setdiff1d(np.arange(board.n_corners), bad)
        return (corners[ids], ids), notes
    if isinstance(board, CharucoSpec):
        detector = cv2.aruco.CharucoDetector(board.opencv_board())
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < 6:
            return None, []
        return (corners.reshape(-1, 2).astype(np.float64), ids.reshape(-1).astype(np.int64)), []
    raise CalibrationError(f"unsupported board {board!r}")


def detect_in_files(
    paths: list[Path], board: Board, progress: bool = True
) -> dict[Path, tuple[np.ndarray, np.ndarray]]:
    """Detect in every file; files without a board, or whose board :func:`detect_corners` refuses,
    are skipped with a warning naming them."""
    from tqdm import tqdm

    found = {}
    for path in tqdm(paths, desc="detect corners", unit="img", disable=not progress or len(paths) < 10, leave=False):
        result, notes = detect_corners_with_notes(read_image(path), board, str(path))
        for note in notes:
            warnings.warn(note, stacklevel=2)
        if result is None:
            if not notes:
                warnings.warn(f"no {board.describe()} found in {path}; skipping it", stacklevel=2)
            continue
        found[path] = result
    return found
