"""FK + projection per sample, side by side with cv2.projectPoints on the same points, plus the
camera model's agreement with MuJoCo's renderer.

    .venv/bin/python benchmarks/projection.py

Columns: geoprop FK + Camera.project (torch, float32, plumb_bob distortion), Camera.project
alone, and cv2.projectPoints (float64) on the FK's EE points; us per sample (median).
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import median_seconds, print_table, repeats_for  # noqa: E402

from geoprop_fk.camera import Camera  # noqa: E402
from geoprop_fk.kinematics import RobotModel  # noqa: E402

CALIB = Path(__file__).resolve().parent.parent / "calib" / "panda_front.json"


def main() -> None:
    torch.set_num_threads(2)
    robot = RobotModel.from_spec("panda")
    base = Camera.from_file(CALIB)
    camera = Camera(base.K, base.T_cam_world, base.width, base.height, dist=[0.05, -0.1, 0.001, -0.002, 0.03])
    T = camera.T_cam_world.numpy()
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    tvec, K, dist = T[:3, 3].copy(), camera.K.numpy(), camera.dist.numpy()
    rows = []
    for batch in (1, 64, 4096):
        q = robot.sample_configurations(batch, torch.Generator().manual_seed(batch))
        pts = robot(q).position[:, 0]
        pts_np = pts.double().numpy()
        reps, inner = repeats_for(batch)
        t_full = median_seconds(lambda: camera.project(robot(q).position), reps, inner=inner)
        t_proj = median_seconds(lambda: camera.project(pts), reps, inner=inner)
        t_cv = median_seconds(lambda: cv2.projectPoints(pts_np, rvec, tvec, K, dist), reps, inner=inner)
        uv, _, _ = camera.project(pts.double())
        uv_cv, _ = cv2.projectPoints(pts_np, rvec, tvec, K, dist)
        agree = np.abs(uv.numpy() - uv_cv[:, 0]).max()
        rows.append(
            [
                str(batch),
                f"{t_full / batch * 1e6:.2f}",
                f"{t_proj / batch * 1e6:.2f}",
                f"{t_cv / batch * 1e6:.2f}",
                f"{t_proj / t_cv:.2f}",
                f"{agree:.1e}",
            ]
        )
    print("Panda EE: FK + projection, float32 torch vs cv2.projectPoints (float64), us/sample (median)")
    print_table(
        ["batch", "FK + project", "project", "cv2.projectPoints", "project/cv2", "max |uv - cv2| px (f64)"], rows
    )

    from geoprop_fk.sim.marker_check import panda_marker_check

    print("\nCamera.from_mujoco vs segmentation centroids (Panda TCP sphere + 20 random markers)")
    res = []
    for w, h in ((224, 224), (640, 480)):
        check = panda_marker_check(w, h)
        res.append(
            [
                f"{w}x{h}",
                str(len(check.errors_px)),
                f"{check.median_px:.3f}",
                f"{check.max_px:.3f}",
                f"{check.ee_error_px:.3f}",
            ]
        )
    print_table(["image", "markers seen", "median px", "max px", "EE marker px"], res)


if __name__ == "__main__":
    main()
