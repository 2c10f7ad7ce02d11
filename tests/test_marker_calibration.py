"""The ArUco marker on the gripper and online calibration in the loop: the marker spec, the
simulated marker (visual only), its detected corners against FK + projection, a rendered camera
that really moves, the change point of a bump, the self-calibrating policy, and the CLI."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from geoprop_fk.calibration.online import OnlineCalibrator, extrinsics_error
from geoprop_fk.calibration.tracking import MarkerTracker, SelfCalibratingPolicy, detection_size_for
from geoprop_fk.camera import Camera
from geoprop_fk.evaluation import DriftSetting
from geoprop_fk.exceptions import CalibrationError, GeoPropError, RobotSpecError
from geoprop_fk.markers import ArucoMarker, MarkerDetector
from geoprop_fk.sim.scene import tabletop_layout
from geoprop_fk.sim.tabletop import TabletopEnv

TASK = "press_button"


def wiggle(env: TabletopEnv, steps: int, seed: int = 0) -> list[np.ndarray]:
    """Joint states (steps,) of a random walk of the arm about home (the gripper held)."""
    rng = np.random.default_rng(seed)
    target = env.qpos
    states = []
    for _ in range(steps):
        target = target + np.r_[rng.normal(0.0, 0.04, env.robot.num_joints - 1), 0.0]
        env.step(np.clip(target, env.action_space.low, env.action_space.high))
        states.append(env.qpos)
    return states


@pytest.fixture(scope="module")
def marker_env() -> TabletopEnv:
    env = TabletopEnv("panda", TASK, image_size=(96, 96), marker=True)
    env.reset(seed=3)
    yield env
    env.close()


def test_the_marker_spec_reads_the_robot_yaml_and_names_bad_values() -> None:
    marker = tabletop_layout("panda").marker
    assert marker is not None and marker.size_m == 0.05 and marker.dictionary == "DICT_4X4_50"
    assert ArucoMarker.from_dict(marker.to_dict()) == marker
    corners = marker.corners_ee()
    assert np.allclose(np.linalg.norm(corners[1] - corners[0]), 0.05)
    assert np.allclose(corners.mean(0), marker.position)
    with pytest.raises(RobotSpecError, match="size_m"):
        ArucoMarker.from_dict({"position": [0, 0, 0]}, "robots/x.yaml: tabletop.marker")
    with pytest.raises(RobotSpecError, match="quat_wxyz must be a unit quaternion"):
        ArucoMarker.from_dict({"size_m": 0.05, "quat_wxyz": [1, 1, 0, 0]})
    with pytest.raises(CalibrationError, match="unknown ArUco dictionary 'DICT_9X9'"):
        ArucoMarker(dictionary="DICT_9X9")
    with pytest.raises(CalibrationError, match="marker id 50 is not in DICT_4X4_50"):
        ArucoMarker(marker_id=50)
    assert tabletop_layout("kinova").marker is None
    with pytest.raises(GeoPropError, match="has no marker"):
        TabletopEnv("kinova", TASK, render_images=False, marker=True)


def test_the_printable_marker_is_what_the_detector_finds() -> None:
    marker = ArucoMarker(size_m=0.04, marker_id=7)
    image = marker.printable(pixels_per_cell=20)
    found = MarkerDetector(marker).detect(np.stack([image] * 3, -1))
    # the black square spans cells 1..7 of the 8-cell print: corners at pixel 19.5 and 139.5
    expected = np.array([[20, 20], [140, 20], [140, 140], [20, 140]]) - 0.5
    assert found.confidence.min() == 1.0 and np.abs(found.uv_px - expected).max() < 0.3
    other = MarkerDetector(ArucoMarker(marker_id=8)).detect(image)
    assert np.isnan(other.uv_px).all() and (other.confidence == 0).all()
    with pytest.raises(CalibrationError, match="uint8"):
        MarkerDetector(marker).detect(image.astype(np.float32))


def test_the_marker_is_visual_only() -> None:
    plain = TabletopEnv("panda", TASK, render_images=False)
    marked = TabletopEnv("panda", TASK, render_images=False, marker=True)
    assert np.array_equal(plain.model.body_mass, marked.model.body_mass)
    assert np.allclose(plain.model.body_inertia, marked.model.body_inertia)
    names = [mujoco.mj_id2name(marked.model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(marked.model.ngeom)]
    marker_geoms = [g for g, name in enumerate(names) if name.startswith("marker_")]
    assert len(marker_geoms) > 10
    assert not marked.model.geom_contype[marker_geoms].any() and not marked.model.geom_conaffinity[marker_geoms].any()
    plain.close()
    marked.close()


def test_detected_corners_match_fk_and_projection_within_half_a_pixel(marker_env: TabletopEnv) -> None:
    """Acceptance: the simulated marker's corners, detected in the camera rendered at the
    detection size, lie within 0.5 px of the FK corners projected with the env's calibration."""
    detector = MarkerDetector(marker_env.marker)
    size = detection_size_for(marker_env.camera("front"))
    camera = marker_env.camera("front").resized(*size)
    assert camera.allclose(Camera.from_mujoco(marker_env.model, marker_env.data, "front", *size), atol=1e-9)
    errors = []
    for seed in range(12):
        (q,) = wiggle(marker_env, 1, seed=seed)
        found = detector.detect(marker_env.render_camera("front", size, samples=4))
        T_world_ee = marker_env.robot(torch.as_tensor(q)).matrix[0]
        uv, _, _ = camera.project(marker_env.marker.points_world(T_world_ee))
        if found.confidence.all():
            errors.append(np.linalg.norm(found.uv_px - uv, axis=1))
    assert len(errors) >= 10, "the marker should be seen in most frames of the wiggle"
    assert np.max(errors) < 0.5, np.max(errors)


def test_a_moved_camera_renders_from_its_new_pose(marker_env: TabletopEnv) -> None:
    own = marker_env.camera("front")
    moved = DriftSetting((0.03, -0.01, 0.02), (1.0, 2.0, -1.5)).cameras(own)[0]
    try:
        got = marker_env.move_camera("front", moved.T_cam_world)
        assert got.allclose(moved, atol=1e-9) and marker_env.camera("front").allclose(moved, atol=1e-9)
        size = detection_size_for(own)
        found = MarkerDetector(marker_env.marker).detect(marker_env.render_camera("front", size, samples=4))
        T_world_ee = marker_env.robot(torch.as_tensor(marker_env.qpos)).matrix[0]
        uv_moved, _, _ = moved.resized(*size).project(marker_env.marker.points_world(T_world_ee))
        uv_own, _, _ = own.resized(*size).project(marker_env.marker.points_world(T_world_ee))
        assert np.abs(found.uv_px - uv_moved).max() < 0.5 < np.abs(found.uv_px - uv_own).max()
    finally:
        marker_env.move_camera("front", own.T_cam_world)
    with pytest.raises(GeoPropError, match="no camera 'top'"):
        marker_env.move_camera("top", own.T_cam_world)


def test_a_bump_mid_run_is_a_change_point() -> None:
    """Exact pixels from the old pose, then from the bumped one: the frames from before the bump
    leave the window, and the new pose is recovered to 1e-6."""
    nominal = Camera.from_file(Path(__file__).resolve().parents[1] / "calib" / "panda_front.json")
    bumped = DriftSetting((0.02, 0.0, -0.01), (0.0, 1.5, 1.0)).cameras(nominal)[0]
    rng = np.random.default_rng(0)
    cal = OnlineCalibrator(nominal, window=100)
    for _ in range(40):
        p = rng.uniform([0.3, -0.25, 0.05], [0.7, 0.25, 0.45], (1, 3))
        assert not cal.observe(p, nominal.project(p)[0]).updated  # on the calibration: nothing to do
    reasons = []
    for _ in range(40):
        p = rng.uniform([0.3, -0.25, 0.05], [0.7, 0.25, 0.45], (1, 3))
        reasons.append(cal.observe(p, bumped.project(p)[0]).reason)
    assert any("the camera moved: 40 frames from before the move left the window" in r for r in reasons), reasons
    mm, deg = extrinsics_error(cal.T_cam_world, bumped.T_cam_world.double().numpy())
    assert mm < 1e-3 and deg < 1e-4


def test_the_self_calibrating_policy_acts_with_the_tracked_camera(marker_env: TabletopEnv) -> None:
    """A policy given a calibration 3 cm and 2 deg off: wrapped, the camera it is handed converges
    to the one that renders the images (marker corners at 0.1-0.4 px: a few millimetres)."""
    truth = marker_env.camera("front")
    drifted = DriftSetting((0.03, 0.0, 0.0), (0.0, 2.0, 0.0)).cameras(truth)[0]

    class Wiggler:  # a stand-in policy: a random walk of the joints; records the camera it gets
        camera, image_key = drifted, "img_front"

        def __init__(self) -> None:
            self.rng, self.cameras = np.random.default_rng(2), []

        def reset(self) -> None:
            pass

        def select_action(self, obs: dict, camera: Camera | None = None) -> np.ndarray:
            self.cameras.append(camera)
            step = np.r_[self.rng.normal(0.0, 0.04, marker_env.robot.num_joints - 1), 0.0]
            return np.clip(obs["qpos"] + step, marker_env.action_space.low, marker_env.action_space.high)

    inner = Wiggler()
    size = detection_size_for(truth)
    policy = SelfCalibratingPolicy(inner, marker_env.robot, marker_env.marker, detection_size=size)
    obs, _ = marker_env.reset(seed=5)
    for _ in range(30):
        action = policy.select_action(obs, detection_image=marker_env.render_camera("front", size, samples=4))
        obs, *_ = marker_env.step(action)
    start = extrinsics_error(drifted.T_cam_world.double().numpy(), truth.T_cam_world.double().numpy())
    end = extrinsics_error(inner.cameras[-1].T_cam_world.double().numpy(), truth.T_cam_world.double().numpy())
    assert start[0] > 29.0 and end[0] < 5.0 and end[1] < 0.3, (start, end)
    assert inner.cameras[-1].size == truth.size and policy.tracker.updates >= 1
    with pytest.raises(CalibrationError, match="aspect"):
        MarkerTracker(marker_env.robot, marker_env.marker, truth, (640, 480))


def test_cli_evaluate_with_a_camera_bump_and_online_calibration(tmp_path: Path, capsys) -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from test_evaluation import save_tiny_policy

    from geoprop_fk.cli import main

    policy = save_tiny_policy(tmp_path, "geoprop")
    out = tmp_path / "eval.json"
    argv = ["evaluate", "--policy", str(policy), "--task", TASK, "--episodes", "1", "--envs", "1"]
    argv += ["--max-steps", "30", "--drift-mode", "camera", "--drift-translation", "0.02,0,0", "--move-step", "4"]
    argv += ["--online-calibration", "marker", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert (
        "camera moved (t=(0.02,0,0) m r=(0,0,0) deg) from step 4, online calibration (marker)"
        in capsys.readouterr().out
    )
    data = json.loads(out.read_text())
    calibration = data["episodes"][0]["calibration"]
    assert calibration["uncorrected_error_mm"] == pytest.approx(20.0, abs=1e-6)
    assert calibration["final_error_mm"] < 10.0 and calibration["updates"] >= 1
    assert data["extra"]["camera_move"]["step"] == 4 and data["extra"]["online_calibration"] == "marker"


def test_collect_with_the_marker_records_it(tmp_path: Path) -> None:
    from geoprop_fk.data import DatasetError, EpisodeStore
    from geoprop_fk.sim.collect import collect_demos

    report = collect_demos("tabletop", TASK, 1, tmp_path / "m.zarr", image_size=(32, 32), progress=False, marker=True)
    assert EpisodeStore(report.path).attrs["marker"] == tabletop_layout("panda").marker.to_dict()  # type: ignore[union-attr]
    collect_demos("tabletop", TASK, 1, tmp_path / "plain.zarr", image_size=(32, 32), progress=False)
    with pytest.raises(DatasetError, match="its marker is None"):
        collect_demos(
            "tabletop", TASK, 1, tmp_path / "plain.zarr", image_size=(32, 32), progress=False, append=True, marker=True
        )


def test_cli_track_finds_a_wrong_recorded_calibration(tmp_path: Path, capsys) -> None:
    """A dataset recorded with the marker whose stored calibration is 2 cm / 1.5 deg off the camera
    that rendered it: ``calibrate track`` moves the calibration back to the rendering camera."""
    import zarr

    from geoprop_fk.cli import main
    from geoprop_fk.sim.collect import collect_demos

    report = collect_demos("tabletop", TASK, 2, tmp_path / "d.zarr", image_size=(320, 320), progress=False, marker=True)
    group = zarr.open_group(str(report.path), mode="a")
    cameras = dict(group.attrs["cameras"])
    truth = Camera.from_dict(cameras["front"])
    cameras["front"] = DriftSetting((0.02, 0.0, 0.0), (0.0, 1.5, 0.0)).cameras(truth)[0].to_dict()
    group.attrs["cameras"] = cameras
    out, plot, camera_out = tmp_path / "track.json", tmp_path / "track.png", tmp_path / "front.json"
    argv = ["calibrate", "track", str(report.path), "--out", str(out), "--plot", str(plot)]
    assert main([*argv, "--camera-out", str(camera_out), "--quiet"]) == 0
    assert "updates; the calibration moved" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert len(data["frames"]) == report.steps and plot.stat().st_size > 10_000
    assert sum(f["seen"] for f in data["frames"]) > 0.6 * report.steps
    found = Camera.from_file(camera_out)
    mm, deg = extrinsics_error(found.T_cam_world.double().numpy(), truth.T_cam_world.double().numpy())
    assert mm < 10.0 and deg < 0.5, (mm, deg)  # from 20 mm and 1.5 deg off
    assert main(["calibrate", "track", str(tmp_path / "none.zarr"), "--out", str(out)]) == 2
    assert main([*argv[:3], "--out", str(out), "--plot", str(tmp_path / "t.pdf")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "dataset not found" in err[0] and "give a .png path" in err[1], err


def test_cli_print_marker_writes_it_to_scale(tmp_path: Path, capsys) -> None:
    import cv2

    from geoprop_fk.cli import main

    out = tmp_path / "marker.png"
    assert main(["calibrate", "print-marker", "--robot", "panda", "--out", str(out), "--dpi", "300"]) == 0
    assert "the black square is 49.8 mm (the spec says 50.0 mm" in capsys.readouterr().out
    image = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    marker = tabletop_layout("panda").marker
    found = MarkerDetector(marker).detect(image)  # type: ignore[arg-type]
    assert found.confidence.all()
    assert main(["calibrate", "print-marker", "--robot", "kinova", "--out", str(out)]) == 2
    assert "has no tabletop.marker" in capsys.readouterr().err


def test_evaluation_envs_show_the_marker_with_or_without_detection() -> None:
    """A policy trained with the marker is evaluated on images with it in every setting:
    ``marker=True`` renders it without detecting it; ``marker_detection`` adds the corners."""
    from geoprop_fk.evaluation.envs import EvaluationEnv

    args = ("tabletop", TASK, (96, 96), "front", ["img_front", "qpos"])
    plain, shown = EvaluationEnv(*args), EvaluationEnv(*args, marker=True)
    detected = EvaluationEnv(*args, marker_detection=(480, 480))
    images = [env.reset(seed=3)[0] for env in (plain, shown, detected)]
    assert not np.array_equal(images[0]["img_front"], images[1]["img_front"])
    assert np.array_equal(images[1]["img_front"], images[2]["img_front"])
    assert "detected_uv_px" not in images[1] and images[2]["detected_confidence"].all()
    for env in (plain, shown, detected):
        env.close()
    with pytest.raises(GeoPropError, match="tabletop options"):
        EvaluationEnv("metaworld", "pick-place", (64, 64), "corner", ["img_corner"], marker=True)


def test_the_video_of_a_tracked_episode_draws_each_frame_with_its_calibration(tmp_path: Path, monkeypatch) -> None:
    """With online calibration, the first episode's video is drawn per frame with the camera the
    policy acted on (the tracked one), not with the calibration it started from."""
    sys.path.insert(0, str(Path(__file__).parent))
    from test_evaluation import save_tiny_policy

    from geoprop_fk.evaluation import evaluate_policy, rollout

    drawn: dict[str, object] = {}

    def record(path, frames, raw_camera, policy, fps=20):  # noqa: ANN001, ANN202
        drawn["frames"], drawn["cameras"] = frames, raw_camera
        return path

    monkeypatch.setattr(rollout, "write_episode_video", record)
    policy = save_tiny_policy(tmp_path, "geoprop")
    move = DriftSetting((0.02, 0.0, 0.0), (0.0, 0.0, 0.0))
    evaluate_policy(
        str(policy), "tabletop", TASK, 1, n_envs=1, max_steps=25, camera_move=move,
        online_calibration="marker", video_path=tmp_path / "v.png", progress=False,
    )  # fmt: skip
    cameras = drawn["cameras"]
    assert isinstance(cameras, list) and len(cameras) == len(drawn["frames"])  # type: ignore[arg-type]
    start = cameras[0].T_cam_world.double().numpy()
    moved = [extrinsics_error(c.T_cam_world.double().numpy(), start)[0] for c in cameras]
    assert max(moved) > 10.0  # the tracked calibration followed the 2 cm move during the episode
