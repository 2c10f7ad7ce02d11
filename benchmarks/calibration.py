"""Calibration accuracy on rendered 640x480 captures with known ground truth.

    .venv/bin/python benchmarks/calibration.py [--captures 5] [--noise-draws 3] [--first-capture 0] [--fovy 50]

The path a user takes, end to end, per capture seed: intrinsics from an intrinsics session of
the same camera (20 rendered board views), then hand-eye (board on the Panda's gripper, 30
views of an independent session) with THOSE intrinsics - never the true ones. On the same
detections, side by side: OpenCV's calibrateHandEye (Park) alone; our LM refinement of the
extrinsics (the default of ``calibrate handeye --intrinsics FILE``); the same with fx, fy, cx,
cy freed on the hand-eye views (``--refine-intrinsics``); and the joint refinement of
intrinsics and extrinsics over both sessions (``--intrinsics-images DIR``). Targets for the
refined camera pose on noise-free renders: <= 0.5 mm and <= 0.03 deg, beating OpenCV alone.
Then the same with Gaussian corner noise of 0.5 px on the hand-eye views plus joint noise of
0.001 rad (targets 5 mm / 0.3 deg). ``--first-capture`` and ``--fovy`` give sessions other than
the default five (capture seeds 5-9, a 55 deg camera, ...) to check that a figure holds on
sessions nothing was tuned on.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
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
    read_image,
)
from geoprop_fk.calibration.extrinsics import rotation_angle_deg  # noqa: E402
from geoprop_fk.kinematics import RobotModel  # noqa: E402
from geoprop_fk.sim.calib_views import CALIB_CAMERA, render_capture  # noqa: E402
from geoprop_fk.sim.scene import CameraSpec  # noqa: E402

BOARD = CheckerBoard(9, 6, 0.025)
TARGET_MM, TARGET_DEG = 0.5, 0.03
NOISY_MM, NOISY_DEG = 5.0, 0.3
VARIANTS = ("OpenCV alone", "LM extrinsics", "LM + fx fy cx cy", "joint LM (both sessions)")


def pose_error(camera: object, truth: object) -> tuple[float, float]:
    mm = 1000 * float(np.linalg.norm(camera.position_world.numpy() - truth.position_world.numpy()))
    R, Rt = camera.T_cam_world.numpy()[:3, :3], truth.T_cam_world.numpy()[:3, :3]
    return mm, rotation_angle_deg(R.T @ Rt)


def run_variants(session: object, robot: RobotModel, q: np.ndarray, corners: list, ids: list) -> dict:
    """Camera of each variant on the same detections, and the joint refinement's result."""
    base = hand_eye_from_detections(session.camera, robot, q, corners, ids, BOARD)
    free = hand_eye_from_detections(session.camera, robot, q, corners, ids, BOARD, refine_intrinsics=True)
    t0 = time.perf_counter()
    joint = hand_eye_from_detections(session.camera, robot, q, corners, ids, BOARD, intrinsics_session=session)
    seconds = time.perf_counter() - t0
    cams = dict(zip(VARIANTS, (base.opencv_camera, base.camera, free.camera, joint.camera), strict=True))
    return {"cameras": cams, "joint": joint, "seconds": seconds}


def cells(errors: dict[str, tuple[float, float]]) -> list[str]:
    return [f"{errors[v][0]:.2f} / {errors[v][1]:.3f}" for v in VARIANTS]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--captures", type=int, default=5, help="independent capture seeds (default: 5)")
    parser.add_argument("--noise-draws", type=int, default=3, help="noise draws per capture (default: 3)")
    parser.add_argument("--handeye-views", type=int, default=30, help="hand-eye views (default: 30)")
    parser.add_argument("--intrinsics-views", type=int, default=20, help="intrinsics views (default: 20)")
    parser.add_argument("--first-capture", type=int, default=0, help="seed of the first capture (default: 0)")
    parser.add_argument(
        "--fovy",
        type=float,
        default=CALIB_CAMERA.fovy_deg,
        help=f"camera's vertical field of view in deg (default: {CALIB_CAMERA.fovy_deg:g})",
    )
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    robot = RobotModel.from_spec("panda", dtype=torch.float64)
    spec = CameraSpec(CALIB_CAMERA.eye, CALIB_CAMERA.target, args.fovy)
    intr_rows, clean_rows, noisy_rows = [], [], []
    clean: dict[str, list[tuple[float, float]]] = {v: [] for v in VARIANTS}
    noisy: dict[str, list[tuple[float, float]]] = {v: [] for v in VARIANTS}
    beats, joint_seconds = 0, []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first_capture, args.first_capture + args.captures):
            cap = render_capture(
                Path(tmp) / f"intr{seed}", "intrinsics", args.intrinsics_views, seed=seed, camera_spec=spec
            )
            session = calibrate_intrinsics(cap.folder, BOARD)
            he = render_capture(
                Path(tmp) / f"he{seed}", "handeye", args.handeye_views, seed=100 + seed, camera_spec=spec
            )
            truth = he.camera
            found = [detect_corners(read_image(p), BOARD) for p in he.images]
            keep = [k for k, f in enumerate(found) if f is not None]  # views with the board, as the CLI keeps
            corners0, ids, q0 = [found[k][0] for k in keep], [found[k][1] for k in keep], he.q[keep]
            in_ids = [session.detections[k][1] for k in session.used]
            dropped = sum(BOARD.n_corners - len(i) for i in ids + in_ids)
            out = run_variants(session, robot, q0, corners0, ids)
            joint_seconds.append(out["seconds"])
            errors = {v: pose_error(c, truth) for v, c in out["cameras"].items()}
            for v in VARIANTS:
                clean[v].append(errors[v])
            j, cv = errors[VARIANTS[3]], errors[VARIANTS[0]]
            beats += int(j[0] < cv[0] and j[1] < cv[1])
            met = j[0] <= TARGET_MM and j[1] <= TARGET_DEG
            clean_rows.append([str(seed), *cells(errors), "yes" if met else "NO"])
            c, jc = session.camera, out["joint"].camera
            intr_rows.append(
                [
                    str(seed),
                    f"{100 * (c.fx / truth.fx - 1):+.3f}% -> {100 * (jc.fx / truth.fx - 1):+.3f}%",
                    f"{100 * (c.fy / truth.fy - 1):+.3f}% -> {100 * (jc.fy / truth.fy - 1):+.3f}%",
                    f"{c.cx - truth.cx:+.2f} -> {jc.cx - truth.cx:+.2f}",
                    f"{c.cy - truth.cy:+.2f} -> {jc.cy - truth.cy:+.2f}",
                    f"{session.rms_px:.3f}",
                    f"{out['joint'].rms_px_opencv:.3f} -> {out['joint'].rms_px_refined:.3f}",
                    f"{len(session.used)}/{args.intrinsics_views} + {len(keep)}/{len(he.images)}, {dropped}",
                ]
            )
            rng = np.random.default_rng(seed)
            for k in range(args.noise_draws):
                corners = [c + rng.normal(0, 0.5, c.shape) for c in corners0]
                q = q0 + rng.normal(0, 0.001, q0.shape)
                out = run_variants(session, robot, q, corners, ids)
                errors = {v: pose_error(c, truth) for v, c in out["cameras"].items()}
                for v in VARIANTS:
                    noisy[v].append(errors[v])
                j = errors[VARIANTS[3]]
                noisy_rows.append(
                    [str(seed), str(k), *cells(errors), "yes" if j[0] <= NOISY_MM and j[1] <= NOISY_DEG else "NO"]
                )
            print(f"capture {seed} done", file=sys.stderr, flush=True)

    print(
        f"Intrinsics from the intrinsics session ({args.intrinsics_views} views; k1 k2 estimated) vs ground truth, "
        "and after the joint refinement with the hand-eye session"
    )
    print_table(
        [
            "capture",
            "fx err",
            "fy err",
            "cx err px",
            "cy err px",
            "intrinsics RMS px",
            "hand-eye RMS px (OpenCV -> joint)",
            "views used (intrinsics + hand-eye), corners dropped",
        ],
        intr_rows,
    )
    header = ["capture", *[f"{v} mm / deg" for v in VARIANTS], f"joint <= {TARGET_MM} mm, {TARGET_DEG} deg"]
    print(
        f"\nCamera pose vs ground truth, noise-free renders, {args.handeye_views} hand-eye views, own intrinsics "
        "(position error mm / rotation error deg)"
    )
    print_table(header, clean_rows)
    if args.noise_draws:
        print(f"\nSame, with 0.5 px corner noise and 0.001 rad joint noise ({args.noise_draws} draws per capture)")
        print_table(["capture", "draw", *header[1:-1], f"joint <= {NOISY_MM} mm, {NOISY_DEG} deg"], noisy_rows)

    def summary(results: dict[str, list[tuple[float, float]]]) -> list[list[str]]:
        rows = []
        for v in VARIANTS:
            mm, deg = np.array(results[v]).T
            rows.append([v, f"{np.median(mm):.2f}", f"{mm.max():.2f}", f"{np.median(deg):.3f}", f"{deg.max():.3f}"])
        return rows

    print("\nSummary, noise-free (over captures)")
    print_table(["variant", "median mm", "max mm", "median deg", "max deg"], summary(clean))
    if args.noise_draws:
        print("\nSummary, with noise (over captures and draws)")
        print_table(["variant", "median mm", "max mm", "median deg", "max deg"], summary(noisy))
    met = sum(r[-1] == "yes" for r in clean_rows)
    print(
        f"\njoint refinement: target met in {met} of {len(clean_rows)} noise-free captures; better than OpenCV alone "
        f"(both mm and deg) in {beats} of {len(clean_rows)}; median {np.median(joint_seconds):.1f} s per joint fit"
    )


if __name__ == "__main__":
    main()
