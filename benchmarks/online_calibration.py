"""The online extrinsics estimator alone (``geoprop_fk.calibration.online``), with an oracle
detector: the end effector's true pixel plus Gaussian noise, on EE paths over the tabletop
workspace, for the drifts the issue names (up to 5 cm and 5 deg). Prints the calibration error
after 10 / 30 / 100 frames per noise level (median and worst over the paths), and the cost of
one update at 1 thread against ``cv2.solvePnP`` on the same window.

    MUJOCO_GL=egl .venv/bin/python benchmarks/online_calibration.py [--paths 5]

What it does not measure: a real detector's errors (marker or keypoint network), the robot's
own motion patterns (the EE wanders uniformly here), or what the policy gains.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import interleaved_median_seconds, print_table  # noqa: E402

from geoprop_fk.assets import CALIB_DIR  # noqa: E402
from geoprop_fk.calibration.online import OnlineCalibrator, extrinsics_error  # noqa: E402
from geoprop_fk.camera import Camera  # noqa: E402
from geoprop_fk.evaluation import DriftSetting  # noqa: E402

CHECKPOINTS = (10, 30, 100)
DRIFTS = {
    "1 cm, 1 deg": DriftSetting(translation_m=(0.01, 0.0, 0.0), rotation_deg=(0.0, 1.0, 0.0)),
    "5 cm, 5 deg": DriftSetting(translation_m=(0.03, 0.0, 0.04), rotation_deg=(0.0, 3.0, 4.0)),
}


def pose_error(T: np.ndarray, camera: Camera) -> tuple[float, float]:
    return extrinsics_error(T, camera.T_cam_world.double().numpy())


def run_path(nominal: Camera, true: Camera, noise_px: float, seed: int) -> dict[int, tuple[float, float]]:
    """Errors (mm, deg) of the calibration in use after each checkpoint's number of frames."""
    rng = np.random.default_rng(seed)
    cal = OnlineCalibrator(nominal, window=100, pixel_sigma_px=max(noise_px, 0.1))
    out = {}
    for frame in range(1, max(CHECKPOINTS) + 1):
        p = rng.uniform([0.3, -0.25, 0.05], [0.7, 0.25, 0.45], (1, 3))
        uv = np.asarray(true.project(p)[0], dtype=np.float64) + rng.normal(0, noise_px, (1, 2))
        cal.observe(p, uv)
        if frame in CHECKPOINTS:
            out[frame] = pose_error(cal.T_cam_world, true)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--paths", type=int, default=5, help="EE paths (seeds) per setting (default: %(default)s)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    nominal = Camera.from_file(CALIB_DIR / "panda_front.json")
    print(f"camera {nominal.name} {nominal.width}x{nominal.height}; window 100 frames, one EE point per frame")
    rows = []
    for label, drift in DRIFTS.items():
        true = drift.cameras(nominal)[0]
        start_mm, start_deg = pose_error(nominal.T_cam_world.double().numpy(), true)
        for noise in (0.0, 0.5, 1.0, 2.0):
            runs = [run_path(nominal, true, noise, seed) for seed in range(args.paths)]
            cells = []
            for k in CHECKPOINTS:
                mm = [r[k][0] for r in runs]
                deg = [r[k][1] for r in runs]
                cells.append(f"{np.median(mm):.2f} / {max(mm):.2f} mm, {np.median(deg):.3f} / {max(deg):.3f} deg")
            rows.append([label, f"{start_mm:.0f} mm, {start_deg:.1f} deg", f"{noise:g}", *cells])
    head = ["drift", "start error", "noise px", *(f"after {k} frames (median / worst)" for k in CHECKPOINTS)]
    print_table(head, rows)

    # one update's cost at a full window, against OpenCV's PnP on the same points
    rng = np.random.default_rng(0)
    true = DRIFTS["5 cm, 5 deg"].cameras(nominal)[0]
    cal = OnlineCalibrator(nominal, window=100, pixel_sigma_px=0.5)
    pts = rng.uniform([0.3, -0.25, 0.05], [0.7, 0.25, 0.45], (100, 3))
    uv = np.asarray(true.project(pts)[0], dtype=np.float64) + rng.normal(0, 0.5, (100, 2))
    for p, q in zip(pts, uv, strict=True):
        cal.observe(p[None], q[None])
    import cv2

    K = nominal.K.double().numpy()
    t0 = time.perf_counter()
    times = interleaved_median_seconds(
        {
            "OnlineCalibrator.observe": lambda: cal.observe(pts[:1], uv[:1]),
            "cv2.solvePnP (100 points)": lambda: cv2.solvePnP(pts, uv, K, None),
        },
        repeats=30,
    )
    print_table(
        ["one update, window of 100 points, 1 thread", "ms", "ratio"],
        [[k, f"{1000 * v:.2f}", f"{v / times['cv2.solvePnP (100 points)']:.0f}x"] for k, v in times.items()],
    )
    print(f"(timed in {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
