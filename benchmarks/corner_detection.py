#!/usr/bin/env python
"""Checkerboard corner detection against the true corners of rendered 640x480 sessions.

    MUJOCO_GL=egl .venv/bin/python benchmarks/corner_detection.py [--sessions 0:50,1:50,...]

Per session (capture seed : the fixed camera's vertical field of view in deg): the intrinsics
session of that seed (20 views) and the hand-eye session of seed 100 + seed (30 views, board on
the Panda's gripper), rendered as ``benchmarks/calibration.py`` renders them. For every view, the
true corners (the true camera's projection of the true board pose) against:

- ``cv2.cornerSubPix`` from ``cv2.findChessboardCorners``'s corners with half windows of 2-7 px,
  binned by the view's smallest spacing between neighbouring corners (px): the error (RMS over
  corners) and the per-view bias (the mean error vector's length, RMS over views);
- ``detect_corners`` (the library: the half window follows the spacing, misplaced corners are
  dropped).

Corners more than 3 px off with a 5 px half window (the earlier fixed window) are misdetections:
they are left out of the RMS columns and listed, with what ``detect_corners`` made of them
(dropped, or kept and how far off). Last, how many views ``detect_corners`` refused and how many
corners it dropped, good ones among them. The default sessions are the ones the sub-pixel
window was chosen on.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import print_table  # noqa: E402

from geoprop_fk.calibration import CheckerBoard, detect_corners, read_image  # noqa: E402
from geoprop_fk.calibration.detect import smallest_corner_spacing_px  # noqa: E402
from geoprop_fk.kinematics import RobotModel  # noqa: E402
from geoprop_fk.sim.calib_views import CALIB_CAMERA, render_capture  # noqa: E402
from geoprop_fk.sim.scene import CameraSpec  # noqa: E402

BOARD = CheckerBoard(9, 6, 0.025)
HALF_WINDOWS = (2, 3, 4, 5, 6, 7)
SPACING_BINS = ((0, 8), (8, 10), (10, 12), (12, 15), (15, 20), (20, 1000))
MISDETECTION_PX = 3.0
DEFAULT_SESSIONS = ",".join(f"{s}:50" for s in (0, 1, 2, 3, 4, 20, 21, 22, 23, 24))


def true_corners(capture: object, robot: RobotModel) -> np.ndarray:
    """(V, 54, 2) true pixels of the board corners in each view."""
    if capture.T_world_board is not None:
        poses = capture.T_world_board
    else:
        poses = robot(torch.as_tensor(capture.q)).matrix[:, 0].numpy() @ capture.T_ee_board
    obj = BOARD.object_points()
    return np.stack(
        [np.asarray(capture.camera.project(obj @ T[:3, :3].T + T[:3, 3])[0]) for T in poses]  # type: ignore[attr-defined]
    )


def main() -> None:
    import cv2

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--sessions",
        default=DEFAULT_SESSIONS,
        help=f"comma-separated SEED:FOVY sessions (default: {DEFAULT_SESSIONS})",
    )
    args = parser.parse_args()
    sessions = [(int(s), float(f)) for s, f in (item.split(":") for item in args.sessions.split(","))]
    robot = RobotModel.from_spec("panda", dtype=torch.float64)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    rows: list[tuple[float, str, float, float]] = []  # (spacing, method, sum of squared errors / n, bias)
    misdetections, views, kept_far, refused, dropped_total, dropped_good = [], 0, 0, 0, 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        for seed, fovy in sessions:
            spec = CameraSpec(CALIB_CAMERA.eye, CALIB_CAMERA.target, fovy)
            for kind, n, capture_seed in (("intrinsics", 20, seed), ("handeye", 30, 100 + seed)):
                cap = render_capture(Path(tmp) / f"{kind}{seed}_{fovy:g}", kind, n, seed=capture_seed, camera_spec=spec)
                truth = true_corners(cap, robot)
                for v, path in enumerate(cap.images):
                    gray = read_image(path)
                    found, initial = cv2.findChessboardCorners(gray, BOARD.pattern_size, flags=flags)
                    if not found:
                        continue
                    views += 1
                    uv = truth[v]
                    spacing = smallest_corner_spacing_px(uv, BOARD.pattern_size)
                    results = {
                        f"half {h}": cv2.cornerSubPix(gray, initial.copy(), (h, h), (-1, -1), criteria).reshape(-1, 2)
                        for h in HALF_WINDOWS
                    }
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        detected = detect_corners(gray, BOARD)
                    far = np.flatnonzero(np.linalg.norm(results["half 5"] - uv, axis=1) > MISDETECTION_PX)
                    raw_far = np.linalg.norm(initial.reshape(-1, 2) - uv, axis=1) > MISDETECTION_PX
                    if detected is None:
                        refused += 1
                    else:
                        dropped = np.setdiff1d(np.arange(BOARD.n_corners), detected[1])
                        dropped_total += len(dropped)
                        dropped_good += int(sum(k not in far and not raw_far[k] for k in dropped))
                    for k in far:
                        error = float(np.linalg.norm(results["half 5"][k] - uv[k]))
                        if detected is None or k not in detected[1]:
                            outcome = "dropped"
                        else:
                            kept = float(np.linalg.norm(detected[0][list(detected[1]).index(k)] - uv[k]))
                            outcome = f"kept, {kept:.2f} px off"
                        misdetections.append(
                            [
                                f"{kind} {capture_seed} (fovy {fovy:g})",
                                f"view {v}",
                                f"corner {k}",
                                f"{error:.1f}",
                                outcome,
                            ]
                        )
                    for name, corners in results.items():
                        error = np.delete(corners - uv, far, axis=0)
                        rows.append(
                            (spacing, name, float(np.mean(np.sum(error**2, 1))), float(np.linalg.norm(error.mean(0))))
                        )
                    if detected is not None:
                        error = detected[0] - uv[detected[1]]
                        kept_far += int((np.linalg.norm(error, axis=1) > MISDETECTION_PX).sum())
                        rows.append(
                            (
                                spacing,
                                "detect_corners",
                                float(np.mean(np.sum(error**2, 1))),
                                float(np.linalg.norm(error.mean(0))),
                            )
                        )
            print(f"session {seed} (fovy {fovy:g}) done", file=sys.stderr, flush=True)
    methods = [f"half {h}" for h in HALF_WINDOWS] + ["detect_corners"]
    table = []
    for low, high in SPACING_BINS:
        cells = []
        for method in methods:
            sel = [(mse, bias) for s, m, mse, bias in rows if m == method and low <= s < high]
            cells.append(
                f"{np.sqrt(np.mean([a for a, _ in sel])):.3f} / {np.sqrt(np.mean([b**2 for _, b in sel])):.3f}"
                if sel
                else "-"
            )
        count = sum(1 for s, m, _, _ in rows if m == "half 5" and low <= s < high)
        if count:
            table.append([f"{low}-{high if high < 1000 else ''} px", str(count), *cells])
    print(f"Corner error against the truth, px: RMS / per-view bias ({views} views of {len(sessions)} sessions)")
    print_table(["smallest spacing", "views", *[f"{m} RMS / bias" for m in methods]], table)
    print(f"\nMisdetections (a corner over {MISDETECTION_PX:g} px from the truth after cornerSubPix, half window 5)")
    if misdetections:
        print_table(["session", "view", "corner", "error px (half window 5)", "detect_corners"], misdetections)
    else:
        print("none")
    print(
        f"detect_corners over all {views} views: refused {refused} views; dropped {dropped_total} corners, of which "
        f"{dropped_good} were within {MISDETECTION_PX:g} px of the truth both as found and after cornerSubPix with a "
        f"5 px half window (good corners dropped); kept {kept_far} corners more than {MISDETECTION_PX:g} px off"
    )


if __name__ == "__main__":
    main()
