#!/usr/bin/env python
"""Markerless online extrinsics in the rendered tabletop: the keypoint detector of
``geoprop-fk calibrate train-keypoints`` (:class:`~geoprop_fk.calibration.keypoints.KeypointDetector`)
on the Panda's front camera at the detector's image size (the policy's, 64 px by default; no
marker on the robot, the scene's own colours and lights), FK of its links, and
:class:`~geoprop_fk.calibration.tracking.KeypointTracker`, while the scripted press_button
expert works episode after episode.

The same tables as ``online_calibration_marker.py`` (accuracy after 10 / 30 / 100 frames in both
drift modes, faults, cost per control step), with a held-out check first: the detector's pixel
error on this benchmark's own frames (the expert's motion, unrandomised looks, the nominal
camera and the 5 cm / 5 deg moved ones), which the training renders never contained.

    MUJOCO_GL=egl .venv/bin/python benchmarks/online_calibration_keypoints.py --keypoints outputs/keypoints/panda [--paths 3]

A MetaWorld detector (``train-keypoints --scene metaworld``) gets the accuracy table on its task,
MetaWorld's expert moving the Sawyer (the policies' Cartesian control; FK of the Sawyer's joints).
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
from online_calibration_marker import (  # noqa: E402
    ACCURACY_HEADER,
    CHECKPOINTS,
    TASK,
    ExpertStream,
    Sighting,
    accuracy_rows,
    run_tables,
)

from geoprop_fk.calibration.keypoints import KeypointDetector, keypoint_errors_px  # noqa: E402
from geoprop_fk.calibration.online import extrinsics_error  # noqa: E402
from geoprop_fk.calibration.tracking import KeypointTracker  # noqa: E402
from geoprop_fk.camera import Camera  # noqa: E402
from geoprop_fk.evaluation import DriftSetting  # noqa: E402
from geoprop_fk.sim.metaworld_env import MetaWorldEnv, expert_policy  # noqa: E402
from geoprop_fk.sim.tabletop import TabletopEnv  # noqa: E402


def keypoint_sighting(env: TabletopEnv, detector: KeypointDetector, **options: float) -> Sighting:
    """The detector's links in the front camera rendered at its image size (no multisampling,
    as it was trained); ``options``: :class:`OnlineCalibrator` settings."""
    return Sighting(
        f"keypoints {list(detector.names)} (held-out render error {detector.pixel_error_px:.2f} px median)",
        len(detector.names),
        detector.image_size,
        0,
        detector.detect,
        lambda start: KeypointTracker(env.robot, detector, start, **options),
    )


def pixel_error_table(env: TabletopEnv, detector: KeypointDetector, frames: int = 150) -> None:
    """The detector's errors on the benchmark's own frames, per link, at the nominal camera and
    moved by 5 cm / 5 deg."""
    links = env.robot.link_model(list(detector.names)).to(torch.float64)
    own = env.camera("front")
    rows = []
    for label, camera in (
        ("nominal camera", own),
        ("moved 5 cm, 5 deg", DriftSetting.random(0.05, 5.0, 1, seed=0).cameras(own)[0]),
    ):
        env.move_camera("front", camera.T_cam_world)
        stream = ExpertStream(env, 7)
        found, truth, seen = [], [], []
        for _ in range(frames):
            q = stream.next()
            uv, conf = detector.detect_batch(env.render_camera("front", detector.image_size)[None])
            true_uv, depth, _ = camera.resized(*detector.image_size).project(links(torch.as_tensor(q)).position.numpy())
            W, H = detector.image_size
            inside = (
                (depth > 0)
                & (true_uv[:, 0] >= 0)
                & (true_uv[:, 0] <= W - 1)
                & (true_uv[:, 1] >= 0)
                & (true_uv[:, 1] <= H - 1)
            )
            found.append(uv[0])
            truth.append(true_uv)
            seen.append(inside)
        found_a, truth_a, seen_a = np.array(found), np.array(truth), np.array(seen)
        for k, name in enumerate(detector.names):
            e = keypoint_errors_px(found_a[:, k], truth_a[:, k], seen_a[:, k])
            rows.append(
                [
                    label,
                    name,
                    f"{100 * seen_a[:, k].mean():.0f}%",
                    f"{e['median']:.2f}",
                    f"{e['p90']:.2f}",
                    f"{100 * e['missed']:.0f}%",
                ]
            )
    env.move_camera("front", own.T_cam_world)
    print_table(["frames", "link", "in view", "median px", "p90 px", "missed"], rows)


class MetaWorldStream:
    """MetaWorld's scripted expert, episode after episode (env seeds 60000 + 1000 seed upwards:
    neither the study's demonstrations nor its evaluation episodes)."""

    def __init__(self, env: MetaWorldEnv, seed: int) -> None:
        self.env, self.seed, self.expert = env, 60_000 + 1000 * seed, expert_policy(env.task)
        self._new_episode()

    def _new_episode(self) -> None:
        self.env.reset(seed=self.seed)
        self.seed, self.steps = self.seed + 1, 0

    def next(self) -> np.ndarray:
        obs, _, terminated, truncated, _ = self.env.step(self.expert.get_action(self.env.last_state))
        self.steps += 1
        if terminated or truncated or self.steps >= 150:  # short episodes: more distinct poses
            self._new_episode()
        return obs["qpos"]


def metaworld_table(detector: KeypointDetector, paths: int, **options: float) -> None:
    """Accuracy on MetaWorld (the detector's task and camera), both drift modes; ``options``:
    :class:`OnlineCalibrator` settings."""
    env = MetaWorldEnv(
        detector.info.task, image_size=detector.image_size, camera_name=detector.info.camera, render_images=False
    )
    env.reset(seed=0)
    own = env.camera()

    def track(start: Camera, truth: Camera, seed: int) -> list[tuple[float, float]]:
        tracker = KeypointTracker(env.robot, detector, start, **options)
        env.move_camera(truth.T_cam_world)
        stream = MetaWorldStream(env, seed)
        out = []
        for _ in range(max(CHECKPOINTS)):
            q = stream.next()
            found = detector.detect(env.render_camera())
            tracker.observe(q, found.uv_px, found.confidence)
            out.append(extrinsics_error(tracker.calibrator.T_cam_world, truth.T_cam_world.double().numpy()))
        env.move_camera(own.T_cam_world)
        return out

    rows = accuracy_rows(own, paths, track)
    print(f"MetaWorld {detector.info.task}, camera {own.name} {own.width}x{own.height}")
    print_table(ACCURACY_HEADER, rows)
    env.close()


def detector_speed_table(detector: KeypointDetector, env: TabletopEnv, repeats: int = 200) -> None:
    """The detector on its own at 1 thread: calls back to back (warm caches; the cost table above
    times it between the update and the render, as in a control step)."""
    image = env.render_camera("front", detector.image_size)
    x, _ = detector._batch(image[None])
    with torch.inference_mode():
        times = interleaved_median_seconds(
            {
                "detect (image -> pixels)": lambda: detector.detect(image),
                "network forward only": lambda: detector.net(x),
            },
            repeats,
            warmup=10,
        )
    W, H = detector.image_size
    print_table([f"{W}x{H}, 1 thread, back to back", "ms per call"], [[k, f"{1000 * v:.2f}"] for k, v in times.items()])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--keypoints", required=True, help="detector folder (geoprop-fk calibrate train-keypoints)")
    parser.add_argument("--paths", type=int, default=3, help="paths (drift directions and expert seeds) per setting")
    parser.add_argument("--only", choices=("pixels", "accuracy", "faults", "cost"), help="one table only")
    parser.add_argument(
        "--pixel-sigma", type=float, default=None, help="the tracker's pixel_sigma_px (default: its own)"
    )
    parser.add_argument("--ransac-px", type=float, default=None, help="the tracker's ransac_px (default: its own)")
    parser.add_argument(
        "--bias-px", type=float, default=None, help="the tracker's bias_sigma_px (default: its own; 0: no bias model)"
    )
    parser.add_argument(
        "--min-motion-px", type=float, default=None, help="the tracker's min_motion_px (default: its own; 0: off)"
    )
    parser.add_argument("--max-std-mm", type=float, default=None, help="the tracker's max_std_m, in mm")
    parser.add_argument("--max-std-deg", type=float, default=None, help="the tracker's max_std_deg")
    args = parser.parse_args(argv)
    options = {"pixel_sigma_px": args.pixel_sigma, "ransac_px": args.ransac_px, "bias_sigma_px": args.bias_px}
    options |= {"min_motion_px": args.min_motion_px, "max_std_deg": args.max_std_deg}
    options["max_std_m"] = args.max_std_mm / 1000 if args.max_std_mm is not None else None
    options = {k: v for k, v in options.items() if v is not None}
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    detector = KeypointDetector.load(args.keypoints)
    print(f"detector {args.keypoints}: trained {detector.info.training}")
    if detector.info.scene == "metaworld":
        metaworld_table(detector, args.paths, **options)
        print(f"(measured in {time.perf_counter() - t0:.0f} s)")
        return 0
    env = TabletopEnv(detector.info.robot, TASK, image_size=detector.image_size, render_images=False)
    if args.only in (None, "pixels"):
        pixel_error_table(env, detector)
    if args.only != "pixels":
        sighting = keypoint_sighting(env, detector, **options)
        run_tables(env, sighting, args.paths, args.only)
    if args.only in (None, "cost"):
        detector_speed_table(detector, env)
    env.close()
    print(f"(measured in {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
