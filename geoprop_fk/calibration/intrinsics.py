"""Intrinsic calibration from board views (OpenCV calibrateCameraExtended) with a report."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..boards import Board, CheckerBoard
from ..camera import Camera
from ..camera.transforms import make_T
from ..exceptions import CalibrationError
from .detect import IMAGE_SUFFIXES, detect_corners_with_notes, detect_in_files, list_images, read_image

Detections = dict[str, tuple[np.ndarray, np.ndarray]]  # view name -> (corners (N, 2), ids (N,))
COVERAGE_GRID = (8, 6)
#: OpenCV's distortion coefficients in order (4, 5, 8, 12 or 14 of them).
DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "tx", "ty")
#: Rules of thumb of :meth:`IntrinsicsResult.checks` (OpenCV's and common calibration guides'
#: advice; the project's rendered sessions of 20 views pass all of them).
GOOD_VIEWS = 10
GOOD_COVERAGE = 0.5
GOOD_FOCAL_SIGMA = 0.005  # fraction of the focal length
GOOD_CENTRE_SIGMA_PX = 3.0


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
        dist = c.dist.numpy() if c.dist is not None else None
        names = DISTORTION_NAMES[: len(dist)] if dist is not None else ()
        lines = [
            f"views used {len(self.used)}, rejected {len(self.rejected)} {self.rejected}, no board {len(self.skipped)} {self.skipped}",
            f"RMS reprojection error {self.rms_px:.3f} px; worst views {[(k, round(v, 3)) for k, v in worst]}",
            f"fx = {c.fx:.2f} +- {self.std['fx']:.2f}, fy = {c.fy:.2f} +- {self.std['fy']:.2f} px (+- 1 sigma)",
            f"cx = {c.cx:.2f} +- {self.std['cx']:.2f}, cy = {c.cy:.2f} +- {self.std['cy']:.2f} px",
            "distortion "
            + (", ".join(f"{n} {v:.5g}" for n, v in zip(names, dist, strict=True)) if dist is not None else "none"),
            f"image coverage by corners {100 * self.coverage:.0f}% of an {COVERAGE_GRID[0]}x{COVERAGE_GRID[1]} grid",
        ]
        lines += [f"check: {note}" for note in self.checks()]
        return "\n".join(lines)

    def checks(self) -> list[str]:
        """Rules of thumb a calibration should pass; each one missed is a sentence saying why it
        matters and what to do (empty when all pass). The RMS error alone says how well the
        views fit, not how well the camera is known."""
        c, notes = self.camera, []
        if len(self.used) < GOOD_VIEWS:
            notes.append(
                f"only {len(self.used)} views: a low RMS over few views means little (the fit has as many unknowns "
                f"to bend); take {GOOD_VIEWS} or more, tilted and spread over the image"
            )
        if self.coverage < GOOD_COVERAGE:
            notes.append(
                f"the corners cover {100 * self.coverage:.0f}% of the image: distortion is then extrapolated at the "
                "edges; add views with the board near the image's edges and corners"
            )
        focal = max(self.std["fx"] / c.fx, self.std["fy"] / c.fy)
        centre = max(self.std["cx"], self.std["cy"])
        if focal > GOOD_FOCAL_SIGMA or centre > GOOD_CENTRE_SIGMA_PX:
            notes.append(
                f"the focal length (+- {100 * focal:.2f}%) or principal point (+- {centre:.1f} px) is uncertain (rules "
                f"of thumb: under {100 * GOOD_FOCAL_SIGMA:.1f}% and {GOOD_CENTRE_SIGMA_PX:g} px); add views with the "
                "board tilted 20-45 deg towards the camera, at several distances"
            )
        return notes


def coverage(points: list[np.ndarray], width: int, height: int) -> float:
    gx, gy = COVERAGE_GRID
    hit = np.zeros((gy, gx), dtype=bool)
    for p in points:
        cols = np.clip((p[:, 0] / width * gx).astype(int), 0, gx - 1)
        rows = np.clip((p[:, 1] / height * gy).astype(int), 0, gy - 1)
        hit[rows, cols] = True
    return float(hit.mean())


def wrong_board_hint(grays: Sequence[np.ndarray], board: Board) -> str:
    """A hint when a checkerboard of a neighbouring size is in one of the images (squares counted
    instead of inner corners, or one row or column off); a plain hint for a checkerboard otherwise."""
    if not isinstance(board, CheckerBoard):
        return ""
    sizes = [
        (board.cols + dc, board.rows + dr)
        for dc, dr in ((-1, -1), (1, 1), (-1, 0), (0, -1), (1, 0), (0, 1))
        if board.cols + dc >= 2 and board.rows + dr >= 2 and board.cols + dc != board.rows + dr
    ]
    for gray in grays:
        for cols, rows in sizes:
            if detect_corners_with_notes(gray, CheckerBoard(cols, rows, board.square_m), "")[0] is not None:
                return f"; the images show a {cols}x{rows} inner-corner board, not {board.cols}x{board.rows} (count inner corners, not squares)"
    return (
        "; a checkerboard is found only when all its inner corners are in view and unoccluded (a ChArUco board, "
        "--board calib/boards/<file>.yaml, works with part of it in view)"
    )


def supported_distortion(dist: np.ndarray) -> np.ndarray:
    """OpenCV's coefficients without trailing zeros beyond the first count a Camera keeps
    (5, 8 or 12): ``calibrateCameraExtended`` returns 14 for the rational model, the thin-prism
    and tilt terms zero unless asked for."""
    coeffs = np.asarray(dist, dtype=np.float64).reshape(-1)
    for n in (5, 8, 12):
        if len(coeffs) >= n and not np.any(coeffs[n:]):
            return coeffs[:n]
    return coeffs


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
    camera = Camera(K, None, width, height, dist=supported_distortion(dist), name=name)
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
    progress: bool = True,
) -> IntrinsicsResult:
    """Intrinsics from a folder (or list) of board images. Files that cannot be read are skipped
    with a warning naming them (and listed with the views without a board).

    Raises:
        CalibrationError: no images, mixed image sizes (with the files of each size), too few
            views with the board (with a hint when the board spec does not match the images).
    """
    paths = list_images(images) if isinstance(images, (str, Path)) else [Path(p) for p in images]
    if not paths:
        others = sorted(p.name for p in Path(images).iterdir())[:5] if isinstance(images, (str, Path)) else []
        raise CalibrationError(
            f"no images found in {images} (image files end in {', '.join(IMAGE_SUFFIXES)})"
            + (f"; it holds {others}" if others else "")
        )
    sizes: dict[tuple[int, int], list[str]] = {}
    unreadable = []
    for path in paths:
        try:
            height, width = read_image(path).shape[:2]
        except CalibrationError:
            unreadable.append(path)
            continue
        sizes.setdefault((width, height), []).append(path.name)
    if unreadable:
        warnings.warn(
            f"skipping {len(unreadable)} file(s) that cannot be read as images (corrupt or not images): "
            f"{[p.name for p in unreadable[:5]]}",
            stacklevel=2,
        )
        paths = [p for p in paths if p not in unreadable]
    if not paths:
        raise CalibrationError(f"none of the image files in {images} can be read")
    if len(sizes) != 1:
        listing = "; ".join(
            f"{w}x{h}: {len(names)} image(s), e.g. {names[:3]}" for (w, h), names in sorted(sizes.items())
        )
        raise CalibrationError(
            f"all images of a calibration must have one size (one camera, one resolution): {listing}"
        )
    found = detect_in_files(paths, board, progress=progress)
    skipped = [p.name for p in paths if p not in found] + [p.name for p in unreadable]
    if len(found) < min_views:
        missed = [p for p in paths if p not in found][:3]
        hint = wrong_board_hint([read_image(p) for p in missed], board) if len(found) < len(paths) / 2 else ""
        raise CalibrationError(
            f"found the board in {len(found)} of {len(paths)} images; calibration needs at least {min_views}{hint}"
        )
    detections = {p.name: v for p, v in found.items()}
    return calibrate_intrinsics_from_detections(
        detections, board, next(iter(sizes)), min_views, reject_px, rational, name, skipped, tangential
    )
