#!/usr/bin/env python
"""Online extrinsics from the ArUco marker on the gripper, in the rendered tabletop: the marker
detector (:class:`~geoprop_fk.markers.MarkerDetector`) on the Panda's front camera rendered at the
detection size (480x480 for the policy's 96x96), FK of the joint states, and
:class:`~geoprop_fk.calibration.tracking.MarkerTracker`, while the scripted press_button expert
works episode after episode (the robot's own motion; the camera is not reset between episodes).

Prints, for drifts of 1, 2 and 5 cm and as many degrees (a random direction per path):
- the calibration error after 10 / 30 / 100 frames in both modes: ``calibration`` (the images
  stay, the calibration handed to the tracker is drifted) and ``camera`` (the rendered camera
  moves, the tracker starts from the true calibration of the old pose);
- faults on a 5 cm / 5 deg camera move: half the frames without a detection, 20% of the frames
  with an outlier detection (corners moved by 20-60 px at 480 px, as far in image widths at
  other sizes), the marker unseen for 30 frames, a bump
  at frame 40 (frames to the alarm, and until the error is under 5 mm and 0.3 deg), and a robot
  that holds still (no update, and why);
- the cost of one control step's detection and update at 1 thread, against the policy's own step.

    MUJOCO_GL=egl .venv/bin/python benchmarks/online_calibration_marker.py [--paths 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import interleaved_median_seconds, print_table  # noqa: E402

from geoprop_fk.calibration.online import extrinsics_error  # noqa: E402
from geoprop_fk.calibration.tracking import MarkerTracker, PointTracker, detection_size_for  # noqa: E402
from geoprop_fk.camera import Camera  # noqa: E402
from geoprop_fk.evaluation import DriftSetting  # noqa: E402
from geoprop_fk.markers import Detection, MarkerDetector  # noqa: E402
from geoprop_fk.sim.experts import make_expert  # noqa: E402
from geoprop_fk.sim.tabletop import TabletopEnv  # noqa: E402

TASK = "press_button"
POLICY_DIR = Path("outputs/online_policy/press_button/geoprop-s1/train/policy")  # for the policy's own cost
CHECKPOINTS = (10, 30, 100)
DRIFTS_CM_DEG = (1.0, 2.0, 5.0)


class ExpertStream:
    """The scripted expert's episodes one after another: one control step per :meth:`next`."""

    def __init__(self, env: TabletopEnv, seed: int) -> None:
        self.env, self.seed, self.expert = env, seed * 1000 + 50_000, make_expert(TASK)
        self._new_episode()

    def _new_episode(self) -> None:
        self.expert.reset()
        self.env.reset(seed=self.seed)
        self.seed += 1

    def next(self, hold: bool = False) -> np.ndarray:
        """Step (or hold still) and return the joint state."""
        if not hold:
            _, _, terminated, truncated, _ = self.env.step(self.expert.act(self.env))
            if terminated or truncated:
                self._new_episode()
        return self.env.qpos


@dataclass
class Sighting:
    """What the tracker sees and how: the detection (render + detector) and the tracker."""

    label: str
    points: int  # points per frame
    size: tuple[int, int]  # detection image (W, H)
    samples: int  # multisampling of the detection render
    detector: Callable[[np.ndarray], Detection]
    tracker: Callable[[Camera], PointTracker]

    def render(self, env: TabletopEnv) -> np.ndarray:
        return env.render_camera("front", self.size, samples=self.samples)

    def detect(self, env: TabletopEnv) -> Detection:
        return self.detector(self.render(env))


def marker_sighting(env: TabletopEnv) -> Sighting:
    """The ArUco marker's corners in the front camera rendered at 480 px with 4x multisampling."""
    size = detection_size_for(env.camera("front"))
    detector = MarkerDetector(env.marker)  # type: ignore[arg-type]
    return Sighting(
        f"marker {env.marker}",
        4,
        size,
        4,
        detector.detect,
        lambda start: MarkerTracker(env.robot, env.marker, start, size),  # type: ignore[arg-type]
    )


def track(
    env: TabletopEnv,
    sighting: Sighting,
    start: Camera,
    truth_at: Callable[[int], Camera],
    frames: int,
    seed: int,
    fault: Callable[[int, Detection, np.random.Generator], Detection | None] | None = None,
    hold: Callable[[int], bool] | None = None,
) -> list[tuple[float, float, bool, bool, str]]:
    """Per frame: (error mm, error deg, alarm, updated, reason) of the tracked calibration."""
    rng = np.random.default_rng(seed)
    own = env.camera("front")
    tracker = sighting.tracker(start)
    stream = ExpertStream(env, seed)
    out = []
    moved_to = None
    try:
        for frame in range(frames):
            truth = truth_at(frame)
            if moved_to is None or not truth.allclose(moved_to, atol=1e-12):
                env.move_camera("front", truth.T_cam_world)
                moved_to = truth
            q = stream.next(hold=hold(frame) if hold else False)
            found = sighting.detect(env)
            if fault is not None:
                found = fault(frame, found, rng)
            if found is None:
                update = tracker.observe(q, np.full((sighting.points, 2), np.nan), np.zeros(sighting.points))
            else:
                update = tracker.observe(q, found.uv_px, found.confidence)
            mm, deg = extrinsics_error(tracker.calibrator.T_cam_world, truth.T_cam_world.double().numpy())
            out.append((mm, deg, update.alarm, update.updated, update.reason))
    finally:
        env.move_camera("front", own.T_cam_world)
    return out


def cell(errors: list[tuple[float, float]]) -> str:
    mm, deg = np.array([e[0] for e in errors]), np.array([e[1] for e in errors])
    return f"{np.median(mm):.2f} / {mm.max():.2f} mm, {np.median(deg):.3f} / {deg.max():.3f} deg"


def accuracy_rows(own: Camera, paths: int, run: Callable[[Camera, Camera, int], list]) -> list[list[str]]:
    """The accuracy table's rows: ``run(start, truth, seed)`` gives the per-frame (mm, deg, ...)
    of a tracker started at ``start`` on images from ``truth``; ``calibration`` mode starts drifted
    on the old camera's images, ``camera`` mode starts on the old calibration with the camera moved."""
    rows = []
    for d in DRIFTS_CM_DEG:
        for mode in ("calibration", "camera"):
            runs = []
            for seed in range(paths):
                moved = DriftSetting.random(d / 100.0, d, 1, seed=seed).cameras(own)[0]
                runs.append(run(moved, own, seed) if mode == "calibration" else run(own, moved, seed))
            cells = [cell([(r[k - 1][0], r[k - 1][1]) for r in runs]) for k in CHECKPOINTS]
            rows.append([f"{d:g} cm, {d:g} deg", mode, *cells])
    return rows


ACCURACY_HEADER = ["drift", "mode", *(f"after {k} frames (median / worst)" for k in CHECKPOINTS)]


def accuracy_table(env: TabletopEnv, sighting: Sighting, own: Camera, paths: int) -> None:
    def run(start: Camera, truth: Camera, seed: int) -> list:
        return track(env, sighting, start, lambda _f: truth, max(CHECKPOINTS), seed)

    print_table(ACCURACY_HEADER, accuracy_rows(own, paths, run))


def fault_table(env: TabletopEnv, sighting: Sighting, own: Camera, paths: int) -> None:
    n = 150

    def missing_half(_f: int, found: Detection, rng: np.random.Generator) -> Detection | None:
        return None if rng.random() < 0.5 else found

    def outliers(_f: int, found: Detection, rng: np.random.Generator) -> Detection:
        if rng.random() >= 0.2 or not found.confidence.any():
            return found
        scale = sighting.size[0] / 480  # 20-60 px of a 480 px image
        shift = scale * rng.uniform(20.0, 60.0) * np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a)])
        return Detection(found.names, found.uv_px + shift, found.confidence)

    def occluded(frame: int, found: Detection, _rng: np.random.Generator) -> Detection | None:
        return None if 20 <= frame < 50 else found

    rows = []
    for name, fault in (
        ("half the frames unseen", missing_half),
        ("20% outlier frames", outliers),
        ("unseen frames 20-49", occluded),
    ):
        runs = []
        for seed in range(paths):
            moved = DriftSetting.random(0.05, 5.0, 1, seed=seed).cameras(own)[0]
            runs.append(track(env, sighting, own, lambda _f, m=moved: m, n, seed, fault=fault))
        worst_vs_start = max(max(e[0] for e in r) - r[0][0] for r in runs)
        cells = [cell([(r[k - 1][0], r[k - 1][1]) for r in runs]) for k in (30, 100, n)]
        rows.append([name, *cells, f"{worst_vs_start:+.2f} mm"])
    print_table(["fault (5 cm, 5 deg move)", "after 30", "after 100", f"after {n}", "worst rise over the start"], rows)

    bump_rows = []
    for seed in range(paths):
        moved = DriftSetting.random(0.03, 3.0, 1, seed=seed).cameras(own)[0]
        run = track(env, sighting, own, lambda f, m=moved: own if f < 40 else m, n, seed)
        alarm = next((f for f in range(40, n) if run[f][2]), None)
        good = next((f for f in range(40, n) if all(r[0] < 5.0 and r[1] < 0.3 for r in run[f:])), None)
        before = max(r[0] for r in run[:40])
        bump_rows.append(
            [
                f"path {seed}",
                f"{before:.2f} mm",
                "-" if alarm is None else str(alarm - 40),
                "-" if good is None else str(good - 40),
                cell([run[-1][:2]]),
            ]
        )
    print_table(
        [
            "bump of 3 cm, 3 deg at frame 40",
            "error before (max)",
            "frames to alarm",
            "frames to < 5 mm, 0.3 deg for good",
            f"at frame {n}",
        ],
        bump_rows,
    )

    still = track(
        env,
        sighting,
        own,
        lambda _f: DriftSetting.random(0.05, 5.0, 1, seed=0).cameras(own)[0],
        60,
        0,
        hold=lambda f: True,
    )
    updated = sum(r[3] for r in still)
    print(
        f"robot holding still for 60 frames, camera moved 5 cm / 5 deg: {updated} updates; error {still[-1][0]:.1f} mm "
        f"{still[-1][1]:.2f} deg (start {still[0][0]:.1f} mm); reason: {still[-1][4]}"
    )


def cost_table(env: TabletopEnv, sighting: Sighting, own: Camera, policy_dir: Path = POLICY_DIR) -> None:
    from geoprop_fk.policy import DiffusionPolicy
    from geoprop_fk.policy.control import stack_windows

    tracker = sighting.tracker(own)
    tracker.calibrator.min_motion_px = 0.0  # every frame joins: the update's worst case, a fit on a full window
    stream = ExpertStream(env, 0)
    for _ in range(100):
        q = stream.next()
        found = sighting.detect(env)
        tracker.observe(q, found.uv_px, found.confidence)
    image = sighting.render(env)
    q = env.qpos
    found = sighting.detector(image)
    W, H = sighting.size
    fns: dict[str, Callable[[], object]] = {
        f"detect ({W}x{H})": lambda: sighting.detector(image),
        f"update (fit on a window of {len(tracker.calibrator.frames)} frames)": lambda: tracker.observe(
            q, found.uv_px, found.confidence
        ),
        "render the detection image (simulator only)": lambda: sighting.render(env),
    }
    if policy_dir.is_dir():
        policy = DiffusionPolicy.from_pretrained(policy_dir).eval()
        label = f"{policy_dir} ({policy.config.encoder}, {policy.camera.size[0]} px)"
    else:  # the same network with its initial weights: the same compute per step
        from online_calibration_policy import run_config

        from geoprop_fk.experiment import untrained_twin

        policy = untrained_twin(run_config(policy_dir.parents[3])[1])[0]  # outputs/online_policy
        label = (
            f"untrained twin of {policy_dir} (not trained here; {policy.config.encoder}, {policy.camera.size[0]} px)"
        )
    small = TabletopEnv("panda", TASK, image_size=policy.camera.size, marker=env.marker is not None)
    obs, _ = small.reset(seed=0)
    small.close()
    history = policy.new_history()
    history.push(obs)
    batch = stack_windows([history.window()])
    chunk_every = policy.config.n_action_steps
    fns[f"policy: one chunk (batch 1), every {chunk_every} control steps"] = lambda: policy.predict_action(batch)
    with torch.no_grad():
        times = interleaved_median_seconds(fns, repeats=20)
    rows = []
    for k, v in times.items():
        per_step = v / chunk_every if k.startswith("policy") else v
        rows.append([k, f"{1000 * v:.2f}", f"{1000 * per_step:.2f}"])
    print(f"policy: {label}")
    print_table(["at 1 thread", "ms per call", "ms per control step"], rows)


def run_tables(
    env: TabletopEnv, sighting: Sighting, paths: int, only: str | None, policy_dir: Path = POLICY_DIR
) -> None:
    own = env.camera("front")
    print(f"camera {own.name} {own.width}x{own.height}, detection at {sighting.size}; {sighting.label}")
    if only in (None, "accuracy"):
        accuracy_table(env, sighting, own, paths)
    if only in (None, "faults"):
        fault_table(env, sighting, own, paths)
    if only in (None, "cost"):
        cost_table(env, sighting, own, policy_dir)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--paths", type=int, default=3, help="paths (drift directions and expert seeds) per setting")
    parser.add_argument("--only", choices=("accuracy", "faults", "cost"), help="one table only")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    env = TabletopEnv("panda", TASK, image_size=(96, 96), render_images=False, marker=True)
    run_tables(env, marker_sighting(env), args.paths, args.only)
    env.close()
    print(f"(measured in {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
