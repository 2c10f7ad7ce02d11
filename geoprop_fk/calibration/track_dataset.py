"""``geoprop-fk calibrate track``: the estimated camera trajectory of a recorded dataset.

A zarr store or a LeRobotDataset whose frames show the ArUco marker on the gripper (or, markerless,
the robot, with a keypoint detector from ``calibrate train-keypoints``): every frame's joint state
(FK) and the marker's detected corners (the detected links) go through a
:class:`~geoprop_fk.calibration.tracking.MarkerTracker` (``KeypointTracker``) started from the
dataset's recorded calibration, frame after frame over the whole recording (the camera does not move back between
episodes). The result holds, per frame, the calibration in use, how far it has moved from the
recorded one (camera centre in mm, rotation in degrees), whether the marker was seen, whether the
calibration changed and whether the drift alarm was up; :meth:`CameraTrack.save` writes it as
JSON and :meth:`CameraTrack.plot` draws it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ..atomic_files import write_json_atomically
from ..camera import Camera
from ..exceptions import CalibrationError
from ..markers import ArucoMarker
from .keypoints import KeypointDetector
from .online import extrinsics_error
from .tracking import detector_for, tracker_for


@dataclass
class CameraTrack:
    """The calibration in use at every frame of a dataset.

    Attributes:
        camera: the recorded calibration (the start).
        T_cam_world: (N, 4, 4) the calibration in use after each frame.
        moved_mm, moved_deg: (N,) its distance from the recorded calibration.
        seen: (N,) the marker (a keypoint) was detected; updated: (N,) the calibration changed;
            alarm: (N,).
        episode: (N,) the frame's episode index; reasons: the last frame's update reason.
        detected: what was detected: ``marker`` or ``keypoints``.
    """

    camera: Camera
    T_cam_world: np.ndarray
    moved_mm: np.ndarray
    moved_deg: np.ndarray
    seen: np.ndarray
    updated: np.ndarray
    alarm: np.ndarray
    episode: np.ndarray
    last_reason: str
    detected: str = "marker"

    @property
    def final_camera(self) -> Camera:
        return self.camera.with_extrinsics(self.T_cam_world[-1])

    def summary(self) -> str:
        n = len(self.seen)
        return (
            f"{n} frames, {self.detected} seen in {int(self.seen.sum())}, {int(self.updated.sum())} updates; the calibration "
            f"moved {self.moved_mm[-1]:.1f} mm and {self.moved_deg[-1]:.2f} deg from the recorded one "
            f"(alarm {'up' if self.alarm[-1] else 'down'} at the end)"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "camera": self.camera.to_dict(),
            "final_camera": self.final_camera.to_dict(),
            "summary": self.summary(),
            "last_reason": self.last_reason,
            "frames": [
                {
                    "episode": int(e),
                    "seen": bool(s),
                    "updated": bool(u),
                    "alarm": bool(a),
                    "moved_mm": float(mm),
                    "moved_deg": float(deg),
                    "T_cam_world": T.tolist(),
                }
                for e, s, u, a, mm, deg, T in zip(
                    self.episode, self.seen, self.updated, self.alarm, self.moved_mm, self.moved_deg, self.T_cam_world,
                    strict=True,
                )
            ],
        }  # fmt: skip

    def save(self, path: str | Path) -> Path:
        """Write the track as JSON (atomically)."""
        return write_json_atomically(path, self.to_dict())

    def plot(self, path: str | Path) -> Path:
        """A PNG: the calibration's distance from the recorded one (mm, deg) per frame, frames
        without a detection marked, the alarm shaded, episode starts as dotted lines."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        frames = np.arange(len(self.seen))
        fig, ax = plt.subplots(figsize=(9, 3.6))
        ax.plot(frames, self.moved_mm, color="tab:blue", label="camera centre moved (mm)")
        ax2 = ax.twinx()
        ax2.plot(frames, self.moved_deg, color="tab:orange", label="rotation (deg)")
        ax.scatter(
            frames[~self.seen],
            np.zeros((~self.seen).sum()),
            marker="|",
            color="grey",
            label=f"{self.detected} not seen",
        )
        for start in np.flatnonzero(np.diff(self.episode, prepend=-1)):
            ax.axvline(start, color="lightgrey", linestyle=":", linewidth=0.8)
        ax.fill_between(frames, 0, 1, where=self.alarm, transform=ax.get_xaxis_transform(), color="red", alpha=0.12)
        ax.set_xlabel("frame")
        ax.set_ylabel("mm")
        ax2.set_ylabel("deg")
        ax.set_title(f"calibration of camera {self.camera.name!r} from the {self.detected} (red: drift alarm up)")
        lines = ax.get_legend_handles_labels()
        lines2 = ax2.get_legend_handles_labels()
        ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="upper left", fontsize=8)
        fig.tight_layout()
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110)
        plt.close(fig)
        return out


def dataset_marker(source: Any, robot_spec: str | None = None) -> ArucoMarker:
    """The marker a dataset was recorded with: its ``marker`` attribute, else the robot spec's
    ``tabletop.marker`` (``robot_spec``, default the dataset's robot)."""
    if robot_spec is None and source.attrs.get("marker"):
        return ArucoMarker.from_dict(source.attrs["marker"], "the dataset's marker attribute")
    from ..sim.scene import tabletop_layout

    spec = robot_spec or source.attrs.get("robot")
    if not spec:
        raise CalibrationError("the dataset names no robot and no marker: pass the robot spec that places the marker")
    marker = tabletop_layout(spec).marker
    if marker is None:
        raise CalibrationError(f"neither the dataset nor robot spec {spec!r} has a marker (tabletop.marker)")
    return marker


def track_dataset(
    path: str | Path,
    camera: str | None = None,
    robot_spec: str | None = None,
    progress: bool = True,
    keypoints: str | Path | None = None,
    **calibrator_options: Any,
) -> CameraTrack:
    """Track the calibration of ``camera`` (default: the dataset's first) through the dataset at
    ``path`` (zarr or LeRobotDataset) from the marker on the gripper, or from the links the
    keypoint detector saved in ``keypoints`` finds."""
    from ..data.lerobot_format import open_episode_source
    from ..kinematics import RobotModel

    source = open_episode_source(path)
    cameras = source.attrs.get("cameras") or {}
    name = camera or next(iter(cameras), None)
    if name not in cameras:
        raise CalibrationError(f"the dataset has no calibration of camera {name!r}; it has {sorted(cameras)}")
    key = f"img_{name}"
    if key not in source.keys:
        raise CalibrationError(f"the dataset has no images {key!r}; keys: {sorted(source.keys)}")
    recorded = Camera.from_dict(cameras[name], f"{path}: camera {name}")
    spec = robot_spec or source.attrs.get("robot")
    if keypoints is None:
        marker = dataset_marker(source, robot_spec)
    elif not spec:
        raise CalibrationError("the dataset names no robot: pass the robot spec the keypoint detector was trained for")
    robot = RobotModel.from_spec(spec, dtype=torch.float64)
    images, q = source.array(key), source.array("qpos")
    if images.shape[1:3] != (recorded.height, recorded.width):
        raise CalibrationError(
            f"images {images.shape[1:3]} (H, W) do not match camera {name!r}'s {recorded.size} (W, H)"
        )
    points = marker if keypoints is None else KeypointDetector.load(keypoints)
    tracker = tracker_for(robot, points, recorded, recorded.size, **calibrator_options)
    detector = detector_for(points)
    episode = np.zeros(len(q), dtype=np.int64)
    for e, rows in enumerate(source.episode_slices()):
        episode[rows] = e
    T_start = recorded.T_cam_world.double().numpy()
    out: dict[str, list[Any]] = {k: [] for k in ("T", "mm", "deg", "seen", "updated", "alarm")}
    reason = ""
    for i in tqdm(range(len(q)), desc=f"track {name}", unit="frame", disable=not progress):
        found = detector.detect(np.asarray(images[i]))
        update = tracker.observe(q[i], found.uv_px, found.confidence)
        T = tracker.calibrator.T_cam_world.copy()
        mm, deg = extrinsics_error(T, T_start)
        for k, v in zip(out, (T, mm, deg, bool(found.confidence.any()), update.updated, update.alarm), strict=True):
            out[k].append(v)
        reason = update.reason
    return CameraTrack(
        recorded,
        np.asarray(out["T"]),
        np.asarray(out["mm"]),
        np.asarray(out["deg"]),
        np.asarray(out["seen"]),
        np.asarray(out["updated"]),
        np.asarray(out["alarm"]),
        episode,
        reason,
        "marker" if keypoints is None else "keypoints",
    )
