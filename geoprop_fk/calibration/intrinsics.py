"""Intrinsic calibration from board views (OpenCV calibrateCameraExtended) with a report."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..boards import Board, CheckerBoard
from ..camera import Camera
from ..camera.transforms import make_T
from ..exceptions import CalibrationError
from .detect import detect_corners_with_notes, detect_in_files, list_images, read_image

Detections = dict[str, tuple[np.ndarray, np.ndarray]]  # view name -> (corners (N, 2), ids (N,))
COVERAGE_GRID = (8, 6)


@dataclass
class IntrinsicsResult:
    """Calibrated intrinsics (an intrinsics-only camera: no extrinsics yet) and diagnostics."""

    camera: Camera
    rms_px: float
    per_view_px: dict[str, float]
    std: dict[str, float]  # 1-sigma of fx, fy, cx, cy (px)
    coverage: float  # fraction of an 8 x 6 grid over the image holding a detected corner
    used: list[str]
    rejected: list[str]
    skipped: list[str] = field(default_factory=list)
    extrinsics: dict[str, np.ndarray] = field(default_factory=dict)  # view -> T_cam_board
    detections: Detections = field(default_factory=dict)  # view -> (corners, ids), used views only

    def report(self) -> str:
        c = self.camera
        worst = sorted(self.per_view_px.items(), key=lambda kv: -kv[1])[:3]
        lines = [
            f"views used {len(self.used)}, rejected {len(self.rejected)} {self.rejected}, no board {len(self.skipped)} {self.skipped}",
            f"RMS reprojection error {self.rms_px:.3f} px; worst views {[(k, round(v, 3)) for k, v in worst]}",
            f"fx = {c.fx:.2f} +- {self.std['fx']:.2f}, fy = {c.fy:.2f} +- {self.std['fy']:.2f} px",
            f"cx = {c.cx:.2f} +- {self.std['cx']:.2f}, cy = {c.cy:.2f} +- {self.std['cy']:.2f} px",
            f"distortion {np.round(c.dist.numpy(), 5).tolist() if c.dist is not None else 'none'}",
            f"image coverage by corners {100 * self.coverage:.0f}% of an {COVERAGE_GRID[0]}x{COVERAGE_GRID[1]} grid",
        ]
        return "\n".join(lines)


def coverage(points: list[np.ndarray], width: int, height: int) -> float:
    gx, gy = COVERAGE_GRID
    hit = np.zeros((gy, gx), dtype=bool)
    for p in points:
        cols = np.clip((p[:, 0] / width * gx).astype(int), 0, gx - 1)
        rows = np.clip((p[:, 1] / height * gy).astype(int), 0, gy - 1)
        hit[rows, cols] = True
    return float(hit.mean())


def _wrong_board_hint(gray: np.ndarray, board: Board) -> str:
    """A hint when a checkerboard of another size is in the image (squares vs inner corners)."""
    if not isinstance(board, CheckerBoard):
        return ""
    for cols, rows in [(board.cols - 1, board.rows - 1), (board.cols + 1, board.rows + 1)]:
        if (
            cols >= 2
            and rows >= 2
            and cols != rows
            and detect_corners_with_notes(gray, CheckerBoard(cols, rows, board.square_m), "")[0]
            is not None  # a probe: no warnings
        ):
            return f"; the images show a {cols}x{rows} inner-corner board, not {board.cols}x{board.rows} (count inner corners, not squares)"
    return ""


def calibrate_intrinsics_from_detections(
    detections: Detections,
    board: Board,
    image_size: tuple[int, int],
    min_views: int = 5,
    reject_px: float = 1.0,
    rational: bool = False,
    name: str = "camera",
    skipped: Sequence[str] = (),
    tangential: bool = False,
) -> IntrinsicsResult:
    """Calibrate from detected corners; views whose error exceeds ``max(reject_px, 3 x median)``
    are rejected and the calibration is repeated without them."""
    import cv2

    if len(detections) < min_views:
        raise CalibrationError(f"found the board in {len(detections)} views; calibration needs at least {min_views}")
    obj_all = board.object_points()
    names = list(detections)
    # Radial k1, k2 by default. k3 and the tangential p1, p2 trade a little bias for much
    # variance on ordinary lenses: on the validation renders, fitting p1, p2 moved the principal
    # point by up to 1.0 px, fixing them kept it within 0.4 px (BENCHMARKS.md).
    flags = cv2.CALIB_RATIONAL_MODEL if rational else cv2.CALIB_FIX_K3
    if not tangential:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    width, height = image_size

    def run(keys: list[str]) -> tuple:
        obj = [obj_all[detections[k][1]].astype(np.float32) for k in keys]
        img = [detections[k][0].astype(np.float32) for k in keys]
        return cv2.calibrateCameraExtended(obj, img, (width, height), None, None, flags=flags)

    rms, K, dist, rvecs, tvecs, std_int, _, per_view = run(names)
    per_view = per_view.reshape(-1)
    limit = max(reject_px, 3.0 * float(np.median(per_view)))
    rejected = [k for k, e in zip(names, per_view, strict=True) if e > limit]
    used = [k for k in names if k not in rejected]
    if rejected:
        if len(used) < min_views:
            raise CalibrationError(
                f"only {len(used)} views have a reprojection error below {limit:.2f} px; need at least {min_views}"
            )
        rms, K, dist, rvecs, tvecs, std_int, _, per_view = run(used)
        per_view = per_view.reshape(-1)
    std = std_int.reshape(-1)
    extrinsics = {k: make_T(cv2.Rodrigues(rv)[0], tv.reshape(-1)) for k, rv, tv in zip(used, rvecs, tvecs, strict=True)}
    camera = Camera(K, None, width, height, dist=dist.reshape(-1), name=name)
    return IntrinsicsResult(
        camera=camera,
        rms_px=float(rms),
        per_view_px={k: float(e) for k, e in zip(used, per_view, strict=True)},
        std={"fx": float(std[0]), "fy": float(std[1]), "cx": float(std[2]), "cy": float(std[3])},
        coverage=coverage([detections[k][0] for k in used], width, height),
        used=used,
        rejected=rejected,
        skipped=list(skipped),
        extrinsics=extrinsics,
        detections={k: detections[k] for k in used},
    )


def calibrate_intrinsics(
    images: str | Path | Sequence[str | Path],
    board: Board,
    min_views: int = 5,
    reject_px: float = 1.0,
    rational: bool = False,
    name: str = "camera",
    tangential: bool = False,
) -> IntrinsicsResult:
    """Intrinsics from a folder (or list) of board images.

    Raises:
        CalibrationError: unreadable images, mixed image sizes, too few views with the board (with
            a hint when the board spec does not match the images).
    """
    paths = list_images(images) if isinstance(images, (str, Path)) else [Path(p) for p in images]
    if not paths:
        raise CalibrationError(f"no images found in {images}")
    sizes = {read_image(p).shape[::-1] for p in paths}
    if len(sizes) != 1:
        raise CalibrationError(f"all images must have one size, found {sorted(sizes)}")
    found = detect_in_files(paths, board)
    skipped = [p.name for p in paths if p not in found]
    if len(found) < min_views:
        hint = _wrong_board_hint(read_image(paths[0]), board) if len(found) < len(paths) / 2 else ""
        raise CalibrationError(
            f"found the board in {len(found)} of {len(paths)} images; calibration needs at least {min_views}{hint}"
        )
    detections = {p.name: v for p, v in found.items()}
    return calibrate_intrinsics_from_detections(
        detections, board, next(iter(sizes)), min_views, reject_px, rational, name, skipped, tangential
    )
