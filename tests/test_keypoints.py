"""Markerless online calibration: link FK for keypoints, the randomised labelled renders, the
heatmap network's decoding and loss, the detector's save/load round trip, the keypoint tracker
on exact pixels, and the CLI (train-keypoints, evaluate and track with keypoints) on tiny inputs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from geoprop_fk.calibration.keypoints import (
    KeypointDetector,
    KeypointTraining,
    default_keypoint_links,
    keypoint_errors_px,
    train_keypoints,
)
from geoprop_fk.calibration.online import extrinsics_error
from geoprop_fk.calibration.tracking import KeypointTracker
from geoprop_fk.camera import Camera
from geoprop_fk.evaluation import DriftSetting
from geoprop_fk.exceptions import CalibrationError, RobotSpecError
from geoprop_fk.kinematics import RobotModel
from geoprop_fk.nn.keypoint_net import STRIDE, WINDOW, KeypointNet, decode_heatmaps, heatmap_loss, soft_argmax_px
from geoprop_fk.sim.keypoint_renders import KeypointRenderer, RenderRandomisation

TASK = "press_button"
LINKS = ["panda_hand_tcp", "panda_hand", "panda_link6", "panda_link3", "panda_link0"]


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return RobotModel.from_spec("panda", dtype=torch.float64)


@pytest.fixture(scope="module")
def tiny_detector(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A detector trained for a few seconds on 48 px renders (plumbing, not accuracy)."""
    out = tmp_path_factory.mktemp("keypoints") / "panda"
    settings = KeypointTraining(train_images=48, val_images=8, epochs=1, batch_size=16, width=8)
    train_keypoints("panda", out, links=LINKS, image_size=(48, 48), settings=settings, progress=False)
    return out


def test_link_model_places_the_links_where_mujoco_does(panda: RobotModel) -> None:
    """FK of the keypoint links equals MuJoCo's body positions in the tabletop scene."""
    from geoprop_fk.sim.tabletop import TabletopEnv

    env = TabletopEnv("panda", TASK, render_images=False)
    env.reset(seed=0)
    links = panda.link_model(LINKS[1:])  # bodies of the scene (the TCP is a frame, not a body)
    for q in panda.sample_configurations(4, torch.Generator().manual_seed(0)).numpy():
        env.data.qpos[env.info.joint_qpos_adr] = q
        mujoco.mj_kinematics(env.model, env.data)
        mj = np.array([env.data.xpos[env.model.body(name).id] for name in LINKS[1:]])
        assert np.abs(links(torch.as_tensor(q)).position.numpy() - mj).max() < 1e-9
    env.close()
    assert links.joint_names == panda.joint_names and links.arm_names == LINKS[1:]
    with pytest.raises(RobotSpecError, match="unknown end-effector link"):
        panda.link_model(["no_such_link"])
    with pytest.raises(RobotSpecError, match="at least one link"):
        panda.link_model([])


def test_default_keypoints_are_the_ee_and_links_apart(panda: RobotModel) -> None:
    links = default_keypoint_links(panda)
    assert links[0] == "panda_hand_tcp" and 3 <= len(links) <= 5
    origins = panda.link_model(links)(panda.home()).position.numpy()
    gaps = np.linalg.norm(origins[:, None] - origins[None], axis=-1) + np.eye(len(links))
    assert gaps.min() >= 0.08


def test_renders_are_labelled_by_fk_and_the_rendered_camera() -> None:
    """Each render's labels are FK of its joint state projected with the camera that rendered it;
    the same seed gives the same render; the camera stays within the randomisation's bounds."""
    renderer = KeypointRenderer("panda", LINKS, image_size=(48, 48))
    again = renderer.render(3)
    batch = renderer.renders(range(6))  # ... and puts the scene back afterwards
    nominal = renderer.nominal
    links = renderer.scene.robot.link_model(LINKS)
    for i in range(6):
        camera = nominal.with_extrinsics(batch.T_cam_world[i])
        uv, depth, _ = camera.project(links(torch.as_tensor(batch.q[i])).position.numpy())
        inside = (depth > 0) & (uv >= 0).all(1) & (uv <= 47).all(1)
        assert np.allclose(batch.uv_px[i][inside], uv[inside], atol=1e-4)
        assert np.array_equal(batch.in_view[i], inside)
        mm, deg = extrinsics_error(batch.T_cam_world[i], nominal.T_cam_world.double().numpy())
        assert mm <= 100.0 + 1e-6 and deg <= 8.0 + 1e-6
    assert np.array_equal(again[0], batch.images[3]) and np.allclose(again[1], batch.uv_px[3])
    assert len({im.tobytes() for im in batch.images}) == 6
    # the scene is back at its own camera and colours afterwards
    assert renderer.scene.camera().allclose(nominal, atol=1e-9)
    assert np.array_equal(renderer.scene.model.geom_rgba, renderer._nominal_rgba)
    renderer.close()


def test_metaworld_renders_move_its_camera_and_label_the_sawyer() -> None:
    """MetaWorld: the camera moves (its calibration after the move is MuJoCo's of the moved
    camera), the labels are FK of the Sawyer's links through the moved camera, and the
    MJCF-built robot gives its links' FK (link_model from the compiled model)."""
    from geoprop_fk.sim.metaworld_env import MetaWorldEnv

    links = ["hand", "right_l4", "right_l1"]
    renderer = KeypointRenderer("sweep-into", links, "corner", (48, 48), scene="metaworld")
    batch = renderer.renders(range(3))
    env = renderer.scene.env
    for i in range(3):
        camera = env.move_camera(batch.T_cam_world[i])
        assert np.allclose(camera.T_cam_world.double().numpy(), batch.T_cam_world[i], atol=1e-9)
        env.data.qpos[renderer.scene.qpos_adr] = batch.q[i]
        mujoco.mj_kinematics(env.model, env.data)
        mj = np.array([env.data.xpos[env.model.body(n).id] for n in links])
        uv, _, _ = camera.project(mj)
        seen = batch.in_view[i]
        assert np.allclose(batch.uv_px[i][seen], uv[seen], atol=1e-4)
    renderer.close()
    fresh = MetaWorldEnv("sweep-into", image_size=(48, 48), render_images=False)
    assert fresh.camera().allclose(renderer.nominal, atol=1e-9)
    fresh.close()


def test_decode_finds_a_sub_pixel_peak_and_a_flat_map_has_low_confidence() -> None:
    h = w = 24
    truth = torch.tensor([[[17.3, 9.8], [30.6, 41.2]]], dtype=torch.float64)  # (1, 2, 2) image px
    centres = torch.arange(w, dtype=torch.float64) * STRIDE + (STRIDE - 1) / 2
    du = (centres.view(1, 1, 1, w) - truth[..., 0, None, None]) / STRIDE
    dv = (centres.view(1, 1, h, 1) - truth[..., 1, None, None]) / STRIDE
    logits = -(du**2 + dv**2) / 2.0  # a Gaussian of one cell, as the training targets
    uv, conf = decode_heatmaps(logits)
    assert torch.allclose(uv, truth, atol=0.01) and (conf > 0.99).all()
    assert torch.allclose(soft_argmax_px(logits), truth, atol=0.01)
    flat = torch.zeros(1, 1, h, w)
    flat[..., 12, 12] = 1e-6  # the arg-max mid-map: the whole window inside
    assert decode_heatmaps(flat)[1].item() == pytest.approx(WINDOW**2 / (h * w), rel=1e-4)


def test_the_loss_is_lowest_at_the_truth_and_ignores_off_image_labels() -> None:
    torch.manual_seed(0)
    logits = torch.randn(2, 3, 16, 16, requires_grad=True)
    uv = torch.tensor([[[5.0, 7.0], [np.inf, 3.0], [20.0, 11.0]]] * 2)
    seen = torch.tensor([[True, False, True]] * 2)
    loss = heatmap_loss(logits, uv, seen)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(logits.grad).all()
    opt = torch.optim.Adam([logits], lr=0.1)
    for _ in range(200):
        opt.zero_grad()
        heatmap_loss(logits, uv, seen).backward()
        opt.step()
    found, conf = decode_heatmaps(logits.detach())
    assert torch.allclose(found[:, [0, 2]], uv[:, [0, 2]], atol=0.3)
    assert (conf[:, 1] < 0.2).all() and (conf[:, [0, 2]] > 0.5).all()  # the off-image point stays flat


def test_the_network_refuses_bad_images_and_runs_at_policy_sizes() -> None:
    net = KeypointNet(5, width=8).eval()
    assert net(torch.rand(2, 3, 64, 48)).shape == (2, 5, 32, 24)
    with pytest.raises(ValueError, match="multiples of 16"):
        net(torch.rand(1, 3, 60, 64))


def test_the_detector_saves_and_loads(tiny_detector: Path, tmp_path: Path) -> None:
    """Acceptance: the keypoint network's save/load round trip gives the same detections."""
    detector = KeypointDetector.load(tiny_detector)
    info = json.loads((tiny_detector / "keypoints.json").read_text())
    assert info["links"] == LINKS and info["image_size"] == [48, 48] and info["robot"] == "panda"
    assert set(info["val_error_px"]) == {"median", "p90", "within_1px", "missed"}
    no_expert = RenderRandomisation(expert_fraction=0.0)  # the wide draws only: no expert rollout to wait for
    images = KeypointRenderer("panda", LINKS, image_size=(48, 48), randomisation=no_expert).renders(range(4)).images
    uv, conf = detector.detect_batch(images)
    detector.save(tmp_path / "copy")
    uv2, conf2 = KeypointDetector.load(tmp_path / "copy").detect_batch(images)
    assert np.array_equal(np.isnan(uv), np.isnan(uv2)) and np.allclose(np.nan_to_num(uv), np.nan_to_num(uv2))
    assert np.array_equal(conf, conf2)
    # a larger image of the same aspect is resized down and its pixels scaled back
    big = np.repeat(np.repeat(images[0], 2, axis=0), 2, axis=1)
    found = detector.detect(big)
    assert found.uv_px.shape == (5, 2) and found.names == tuple(LINKS)
    with pytest.raises(CalibrationError, match="trained on 48x48"):
        detector.detect(np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(CalibrationError, match="not a saved keypoint detector"):
        KeypointDetector.load(tmp_path)


def test_keypoint_errors_count_misses() -> None:
    truth = np.zeros((4, 2))
    found = np.array([[0.5, 0.0], [0.0, 2.0], [np.nan, np.nan], [9.0, 9.0]])
    e = keypoint_errors_px(found, truth, np.array([True, True, True, False]))
    assert e["median"] == pytest.approx(2.0) and e["missed"] == pytest.approx(1 / 3)
    assert e["within_1px"] == pytest.approx(1 / 3)
    assert np.isnan(keypoint_errors_px(found, truth, np.zeros(4, bool))["median"])  # none in view


def test_the_keypoint_tracker_recovers_a_drift_from_exact_pixels(panda: RobotModel, tiny_detector: Path) -> None:
    """FK of the detector's links, in its order, with exact pixels: a 3 cm / 2 deg drift is recovered."""
    from geoprop_fk.sim.tabletop import TabletopEnv

    detector = KeypointDetector.load(tiny_detector)
    env = TabletopEnv("panda", TASK, image_size=(48, 48), render_images=False)
    truth = env.camera("front")
    env.close()
    drifted = DriftSetting((0.03, 0.0, 0.0), (0.0, 2.0, 0.0)).cameras(truth)[0]
    tracker = KeypointTracker(panda, detector, drifted, pixel_sigma_px=0.5)
    assert tracker.calibrator.ransac_px == 2.0  # 4 sigma: 5 px would pass whole-frame outliers at 48 px
    assert (tracker.calibrator.bias_sigma_px, tracker.calibrator.min_motion_px) == (0.5, 1.0)
    links = panda.link_model(LINKS)
    for q in panda.sample_configurations(60, torch.Generator().manual_seed(1)).numpy():
        q = 0.7 * panda.home().numpy() + 0.3 * q  # near the ready pose: in view
        uv, _, _ = truth.project(links(torch.as_tensor(q)).position.numpy())
        tracker.observe(q, uv, np.ones(len(LINKS)))
    mm, deg = extrinsics_error(tracker.camera.T_cam_world.double().numpy(), truth.T_cam_world.double().numpy())
    assert mm < 0.1 and deg < 0.01, (mm, deg)
    assert tracker.camera.size == truth.size


def test_cli_train_keypoints_and_its_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from geoprop_fk.cli import main

    out = tmp_path / "kp"
    argv = ["calibrate", "train-keypoints", "--out", str(out), "--image-size", "32", "--images", "32"]
    assert main([*argv, "--val-images", "8", "--epochs", "1", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "held-out error median" in printed and (out / "model.safetensors").is_file()
    assert KeypointDetector.load(out).names[0] == "panda_hand_tcp"
    for extra, message in (
        (["--image-size", "50"], "--image-size must be a multiple of 16"),
        (["--epochs", "0"], "--epochs must be positive"),
        (["--robot", "nobody"], "nobody"),
        (["--links", "panda_link3", "no_link"], "no_link"),
    ):
        assert (
            main(["calibrate", "train-keypoints", "--out", str(tmp_path / "x"), "--images", "8", *extra, "--quiet"])
            == 2
        )
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err


def test_cli_evaluate_with_keypoint_online_calibration(tmp_path: Path, tiny_detector: Path, capsys) -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from test_evaluation import save_tiny_policy

    from geoprop_fk.cli import main

    policy = save_tiny_policy(tmp_path, "geoprop")
    out = tmp_path / "eval.json"
    argv = ["evaluate", "--policy", str(policy), "--task", TASK, "--episodes", "1", "--envs", "1", "--max-steps", "8"]
    argv += ["--drift-mode", "camera", "--drift-translation", "0.02,0,0"]
    argv += ["--online-calibration", "keypoints", "--keypoints", str(tiny_detector), "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert "online calibration (keypoints)" in capsys.readouterr().out
    calibration = json.loads(out.read_text())["episodes"][0]["calibration"]
    assert calibration["uncorrected_error_mm"] == pytest.approx(20.0, abs=1e-6)
    assert np.isfinite(calibration["final_error_mm"])


def test_cli_track_with_keypoints(tmp_path: Path, tiny_detector: Path, capsys) -> None:
    from geoprop_fk.cli import main
    from geoprop_fk.sim.collect import collect_demos

    report = collect_demos("tabletop", TASK, 1, tmp_path / "d.zarr", image_size=(96, 96), progress=False)
    out = tmp_path / "track.json"
    argv = ["calibrate", "track", str(report.path), "--keypoints", str(tiny_detector), "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert "keypoints seen in" in capsys.readouterr().out
    assert len(json.loads(out.read_text())["frames"]) > 10


def test_a_keypoint_camera_must_keep_the_aspect(panda: RobotModel, tiny_detector: Path) -> None:
    detector = KeypointDetector.load(tiny_detector)
    camera = Camera.from_dict(
        {"K": [[50, 0, 31.5], [0, 50, 23.5], [0, 0, 1]], "width": 64, "height": 48, "T_cam_world": np.eye(4).tolist()}
    )
    with pytest.raises(CalibrationError, match="aspect"):
        KeypointTracker(panda, detector, camera)


def test_cli_train_keypoints_for_metaworld(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--scene metaworld``: the Sawyer's default links from its MJCF chain, a detector that
    says where it was trained, and a tracker whose FK (built from MetaWorld's compiled model)
    agrees with MuJoCo's bodies."""
    from geoprop_fk.cli import main
    from geoprop_fk.sim.metaworld_env import MetaWorldEnv

    out = tmp_path / "sawyer"
    argv = ["calibrate", "train-keypoints", "--scene", "metaworld", "--out", str(out), "--image-size", "32"]
    assert main([*argv, "--images", "16", "--val-images", "4", "--epochs", "1", "--quiet"]) == 0
    detector = KeypointDetector.load(out)
    assert detector.info.scene == "metaworld" and detector.info.camera == "corner" and detector.names[0] == "hand"
    env = MetaWorldEnv("sweep-into", image_size=(32, 32), render_images=False)
    obs, _ = env.reset(seed=3)
    tracker = KeypointTracker(env.robot, detector, env.camera())
    expected = np.array([env.data.xpos[env.model.body(n).id] for n in detector.names])
    assert np.abs(tracker.points_world(torch.as_tensor(obs["qpos"])) - expected).max() < 1e-9
    env.close()
    assert main([*argv, "--task", "fly-away", "--quiet"]) == 2
    assert "unknown MetaWorld task" in capsys.readouterr().err
