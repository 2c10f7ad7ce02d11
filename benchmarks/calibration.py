"""Calibration accuracy on rendered 640x480 captures with known ground truth.

    .venv/bin/python benchmarks/calibration.py [--captures 3]

Per capture seed: intrinsics from 20 rendered board views; extrinsics by hand-eye (board on the
Panda's gripper, 30 views) with OpenCV's calibrateHandEye and after our LM refinement, on
noise-free detections and with Gaussian corner noise of 0.5 px plus joint noise of 0.001 rad
(three noise draws per capture). Targets: fx, fy within 0.5%, principal point within 1 px, RMS
<= 0.3 px; extrinsics within 2 mm / 0.1 deg noise-free and 5 mm / 0.3 deg with noise; the
refinement never worse than OpenCV.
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

from geoprop_fk.calibration import (
    CheckerBoard,
    calibrate_intrinsics,
    detect_corners,
    hand_eye_from_detections,
    read_image,
)  # noqa: E402
from geoprop_fk.calibration.extrinsics import rotation_angle_deg  # noqa: E402
from geoprop_fk.kinematics import RobotModel  # noqa: E402
from geoprop_fk.sim.calib_views import render_capture  # noqa: E402

BOARD = CheckerBoard(9, 6, 0.025)


def pose_error(camera: object, truth: object) -> tuple[float, float]:
    mm = 1000 * float(np.linalg.norm(camera.position_world.numpy() - truth.position_world.numpy()))
    R, Rt = camera.T_cam_world.numpy()[:3, :3], truth.T_cam_world.numpy()[:3, :3]
    return mm, rotation_angle_deg(R.T @ Rt)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--captures", type=int, default=3)
    parser.add_argument("--noise-draws", type=int, default=3)
    parser.add_argument("--handeye-views", type=int, default=30)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    robot = RobotModel.from_spec("panda", dtype=torch.float64)
    intr_rows, he_rows = [], []
    worse = 0
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.captures):
            cap = render_capture(Path(tmp) / f"intr{seed}", "intrinsics", 20, seed=seed)
            res = calibrate_intrinsics(cap.folder, BOARD)
            c, t = res.camera, cap.camera
            intr_rows.append(
                [
                    str(seed),
                    f"{100 * (c.fx / t.fx - 1):+.3f}%",
                    f"{100 * (c.fy / t.fy - 1):+.3f}%",
                    f"{c.cx - t.cx:+.2f}",
                    f"{c.cy - t.cy:+.2f}",
                    f"{res.rms_px:.3f}",
                ]
            )
            he = render_capture(Path(tmp) / f"he{seed}", "handeye", args.handeye_views, seed=100 + seed)
            clean = [detect_corners(read_image(p), BOARD) for p in he.images]
            corners0, ids = [c for c, _ in clean], [i for _, i in clean]
            rng = np.random.default_rng(seed)
            cases = [("noise-free", corners0, he.q)]
            for k in range(args.noise_draws):
                noisy = [c + rng.normal(0, 0.5, c.shape) for c in corners0]
                cases.append((f"noise draw {k}", noisy, he.q + rng.normal(0, 0.001, he.q.shape)))
            for label, corners, q in cases:
                r = hand_eye_from_detections(res.camera, robot, q, corners, ids, BOARD)
                mm_cv, deg_cv = pose_error(r.opencv_camera, he.camera)
                mm_ref, deg_ref = pose_error(r.camera, he.camera)
                worse += int(r.rms_px_refined > r.rms_px_opencv)
                he_rows.append(
                    [
                        str(seed),
                        label,
                        f"{mm_cv:.2f}",
                        f"{deg_cv:.3f}",
                        f"{mm_ref:.2f}",
                        f"{deg_ref:.3f}",
                        f"{r.rms_px_opencv:.3f} -> {r.rms_px_refined:.3f}",
                    ]
                )
    print("Intrinsics (20 views, 640x480, k1 k2 estimated) vs ground truth")
    print_table(["capture", "fx err", "fy err", "cx err px", "cy err px", "RMS px"], intr_rows)
    print(
        f"\nHand-eye extrinsics ({args.handeye_views} views) vs ground truth: camera position (mm) and rotation (deg)"
    )
    print_table(
        ["capture", "detections", "OpenCV mm", "OpenCV deg", "refined mm", "refined deg", "reprojection RMS px"],
        he_rows,
    )
    print(f"\nrefinement worse than OpenCV (reprojection RMS) in {worse} of {len(he_rows)} runs")


if __name__ == "__main__":
    main()
