#!/usr/bin/env python
"""Eye-in-hand calibration accuracy on rendered 640x480 sessions with known ground truth.

    .venv/bin/python benchmarks/calibration_eye_in_hand.py [--captures 5] [--noise-draws 2]

The path a user takes, per capture seed: intrinsics from an intrinsics session of a camera with
the wrist camera's intrinsics (20 rendered board views; ``calibrate intrinsics``), then
``calibrate handeye --eye-in-hand`` (the board on the table, the Panda's wrist camera of
robots/panda.yaml, 20 views of an independent session) with THOSE intrinsics, never the true
ones. On the same detections, side by side: OpenCV's calibrateHandEye alone (Park, Tsai,
Daniilidis), our refinement on the board corners' reprojection (started from Park, the
default), and the joint refinement of intrinsics and mount over both sessions
(``--intrinsics-images``). The error is the camera's pose in the EE link's frame (the mount)
against the truth: position mm / rotation deg. Target (issue): <= 0.5 mm and <= 0.05 deg
median. Then the same with 0.5 px Gaussian corner noise and 0.001 rad joint noise.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import print_table  # noqa: E402

from geoprop_fk.calibration import (  # noqa: E402
    CheckerBoard,
    calibrate_intrinsics,
    detect_corners,
    hand_eye_from_detections,
    read_image,  # noqa: E402
)
from geoprop_fk.calibration.extrinsics import rotation_angle_deg  # noqa: E402
from geoprop_fk.kinematics import RobotModel  # noqa: E402
from geoprop_fk.sim.calib_views import CALIB_CAMERA, render_capture  # noqa: E402
from geoprop_fk.sim.scene import CameraSpec, tabletop_layout  # noqa: E402

BOARD = CheckerBoard(9, 6, 0.025)
TARGET_MM, TARGET_DEG = 0.5, 0.05
VARIANTS = (
    "OpenCV Park",
    "OpenCV Tsai",
    "OpenCV Daniilidis",
    "ours (refined)",
    "ours, joint with the intrinsics session",
)


def mount_error(camera: object, T_true: np.ndarray) -> tuple[float, float]:
    T = camera.mount.T_link_cam  # type: ignore[attr-defined]
    return 1000 * float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])), rotation_angle_deg(T[:3, :3].T @ T_true[:3, :3])


def run_variants(session: object, robot: RobotModel, q: np.ndarray, corners: list, ids: list) -> dict:
    """The mounted camera of each variant on the same detections (``session``: the intrinsics
    session's IntrinsicsResult)."""
    out = {}
    for method, name in (("park", VARIANTS[0]), ("tsai", VARIANTS[1]), ("daniilidis", VARIANTS[2])):
        result = hand_eye_from_detections(
            session.camera, robot, q, corners, ids, BOARD, method=method, eye_in_hand=True
        )
        out[name] = result.opencv_camera
        if method == "park":
            out[VARIANTS[3]] = result.camera
    joint = hand_eye_from_detections(
        session.camera, robot, q, corners, ids, BOARD, eye_in_hand=True, intrinsics_session=session
    )
    out[VARIANTS[4]] = joint.camera
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--captures", type=int, default=5, help="independent capture seeds")
    parser.add_argument("--noise-draws", type=int, default=2, help="noise draws per capture")
    parser.add_argument("--views", type=int, default=20, help="eye-in-hand views")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    robot = RobotModel.from_spec("panda", dtype=torch.float64)
    wrist = tabletop_layout("panda").wrist_camera
    intrinsics_spec = CameraSpec(CALIB_CAMERA.eye, CALIB_CAMERA.target, wrist.fovy_deg)  # the wrist's intrinsics
    rows, noisy_rows = [], []
    clean = {v: [] for v in VARIANTS}
    noisy = {v: [] for v in VARIANTS}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.captures):
            cap = render_capture(Path(tmp) / f"intr{seed}", "intrinsics", 20, seed=seed, camera_spec=intrinsics_spec)
            session = calibrate_intrinsics(cap.folder, BOARD)
            eih = render_capture(Path(tmp) / f"eih{seed}", "eye-in-hand", args.views, seed=100 + seed)
            T_true = np.array(json.loads((eih.folder / "truth.json").read_text())["T_link_cam"])
            found = [detect_corners(read_image(p), BOARD) for p in eih.images]
            keep = [i for i, f in enumerate(found) if f is not None]
            corners0, ids = [found[i][0] for i in keep], [found[i][1] for i in keep]
            q0 = eih.q[keep]
            errors = {v: mount_error(c, T_true) for v, c in run_variants(session, robot, q0, corners0, ids).items()}
            for v in VARIANTS:
                clean[v].append(errors[v])
            fx_err = 100 * (session.camera.fx / eih.camera.fx - 1)
            rows.append(
                [str(seed), f"{len(keep)}/{len(eih.images)}", f"{fx_err:+.3f}%"]
                + [f"{errors[v][0]:.3f} / {errors[v][1]:.4f}" for v in VARIANTS]
            )
            rng = np.random.default_rng(seed)
            for k in range(args.noise_draws):
                corners = [c + rng.normal(0, 0.5, c.shape) for c in corners0]
                q = q0 + rng.normal(0, 0.001, q0.shape)
                errors = {v: mount_error(c, T_true) for v, c in run_variants(session, robot, q, corners, ids).items()}
                for v in VARIANTS:
                    noisy[v].append(errors[v])
                noisy_rows.append([str(seed), str(k)] + [f"{errors[v][0]:.3f} / {errors[v][1]:.4f}" for v in VARIANTS])
            print(f"capture {seed} done", file=sys.stderr, flush=True)
    header = [f"{v} mm / deg" for v in VARIANTS]
    print(
        f"Wrist camera's pose on panda_hand_tcp vs ground truth, noise-free renders, {args.views} eye-in-hand views, "
        "intrinsics from the capture's own intrinsics session"
    )
    print_table(["capture", "views with the board", "fx error", *header], rows)
    print(f"\nSame, with 0.5 px corner noise and 0.001 rad joint noise ({args.noise_draws} draws per capture)")
    print_table(["capture", "draw", *header], noisy_rows)
    for label, results in (("noise-free", clean), ("with noise", noisy)):
        summary = []
        for v in VARIANTS:
            mm, deg = np.array(results[v]).T
            summary.append([v, f"{np.median(mm):.3f}", f"{mm.max():.3f}", f"{np.median(deg):.4f}", f"{deg.max():.4f}"])
        print(f"\nSummary, {label}")
        print_table(["variant", "median mm", "max mm", "median deg", "max deg"], summary)
    for v in VARIANTS[3:]:
        mm, deg = np.array(clean[v]).T
        met = np.median(mm) <= TARGET_MM and np.median(deg) <= TARGET_DEG
        print(f"\n{v}, noise-free: target (median <= {TARGET_MM} mm, {TARGET_DEG} deg) {'met' if met else 'NOT met'}")


if __name__ == "__main__":
    main()
