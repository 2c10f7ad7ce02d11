"""LeRobot datasets in and out: zarr -> LeRobotDataset -> the same training windows, SO-101 in
LeRobot's units, training from a LeRobotDataset, and refusals (unmappable names, no metadata)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.camera import Camera
from geoprop_fk.data import DatasetError, DemoWindowDataset, EpisodeStore, StateMappingError, write_lerobot_dataset
from geoprop_fk.data.lerobot_format import METADATA_FILE, LeRobotEpisodeSource, open_episode_source
from geoprop_fk.kinematics import load_spec
from geoprop_fk.training import TrainConfig, train
from tests.test_training import tiny_policy_config

SIZE = 48
#: Video-codec tolerance: mean absolute error in uint8 levels between the zarr frames and the
#: decoded LeRobot frames (libsvtav1, crf 30, yuv420p at 48 px measured ~2.1-2.5 levels).
IMAGE_MEAN_ABS_TOL = 4.0


@pytest.fixture(scope="module", autouse=True)
def hub_offline(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    home = tmp_path_factory.mktemp("hf")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HF_HUB_OFFLINE", "1")
        mp.setenv("HF_DATASETS_OFFLINE", "1")
        mp.setenv("HF_HOME", str(home / "hf"))
        mp.setenv("HF_LEROBOT_HOME", str(home / "lerobot"))
        yield


@pytest.fixture(scope="module")
def zarr_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from geoprop_fk.sim.collect import collect_demos

    out = tmp_path_factory.mktemp("zarr") / "press.zarr"
    return collect_demos("tabletop", "press_button", 2, out, image_size=(SIZE, SIZE), progress=False).path


@pytest.fixture(scope="module")
def lerobot_demos(zarr_demos: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_lerobot_dataset(zarr_demos, tmp_path_factory.mktemp("lerobot") / "press")


def test_training_windows_equal_the_zarr_windows(zarr_demos: Path, lerobot_demos: Path) -> None:
    kwargs = {"obs_horizon": 2, "action_horizon": 8, "state_frames": 5}
    ours, theirs = DemoWindowDataset(zarr_demos, **kwargs), DemoWindowDataset(lerobot_demos, **kwargs)
    assert isinstance(theirs.store, LeRobotEpisodeSource)
    assert len(ours) == len(theirs) and ours.obs_keys == theirs.obs_keys
    assert [s for s in ours.store.episode_slices()] == theirs.store.episode_slices()
    image_errors = []
    for i in range(len(ours)):
        a, b = ours[i], theirs[i]
        assert a.keys() == b.keys()
        for key in a:
            if a[key].dtype == torch.uint8:
                assert a[key].shape == b[key].shape == (2, SIZE, SIZE, 3)
                image_errors.append((a[key].float() - b[key].float()).abs().mean())
            elif a[key].dtype == torch.bool:
                assert torch.equal(a[key], b[key])
            else:  # float32 in the LeRobotDataset: exact to float32 rounding
                torch.testing.assert_close(b[key], a[key], rtol=1e-6, atol=1e-6)
    mean_error = float(torch.stack(image_errors).mean())
    assert 0.0 < mean_error < IMAGE_MEAN_ABS_TOL  # lossy, but close
    for key in ours.stats:
        np.testing.assert_allclose(theirs.stats[key]["mean"], ours.stats[key]["mean"], atol=1e-6)


def test_metadata_carries_cameras_and_robot_spec(zarr_demos: Path, lerobot_demos: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    store = EpisodeStore(zarr_demos)
    meta = json.loads((lerobot_demos / METADATA_FILE).read_text())
    assert meta["attrs"]["cameras"] == store.attrs["cameras"]
    for name, cam in meta["attrs"]["cameras"].items():
        camera = Camera.from_dict(cam)
        np.testing.assert_allclose(camera.K, Camera.from_dict(store.attrs["cameras"][name]).K)
    spec = load_spec("panda")
    assert meta["robot_spec"]["yaml"] == Path(spec.source).read_text()
    assert meta["robot_spec"]["ee_links"] == [arm.ee_link for arm in spec.arms]
    ds = LeRobotDataset("local/press", root=lerobot_demos)  # LeRobot's own reader sees a normal dataset
    assert ds.meta.total_episodes == store.n_episodes and ds.meta.total_frames == store.n_steps
    assert ds.meta.video_keys == ["observation.images.front", "observation.images.side"]
    assert ds.meta.features["observation.state"]["names"] == list(spec.joint_names)
    assert {"observation.ee_pos", "observation.gripper", "observation.ee_quat_wxyz"} <= set(ds.meta.features)
    assert ds.meta.tasks.index.tolist() == ["press_button"]
    assert sorted(p.name for p in lerobot_demos.iterdir()) == ["data", "meta", "videos"]  # no PNG leftovers


def test_so101_collect_cli_writes_lerobot_units(tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from geoprop_fk.cli import main

    out = tmp_path / "so101_press"
    # seed 2: the so101 press_button expert's first success (seeds 0, 1 fail at 48 px)
    argv = ["collect", "--robot", "so101", "--task", "press_button", "--n", "1", "--seed", "2", "--size", str(SIZE)]
    assert main([*argv, "--out", str(out), "--format", "lerobot", "--quiet"]) == 0
    assert not list(tmp_path.glob(".*"))  # the temporary zarr store is gone
    ds = LeRobotDataset("local/so101_press", root=out)
    names = ds.meta.features["observation.state"]["names"]
    assert names == [f"{j}.pos" for j in load_spec("so101").joint_names]
    state = np.stack(ds.hf_dataset.with_format("numpy")["observation.state"]).astype(np.float64)
    source = open_episode_source(out)
    q = source.array("qpos")  # radians again
    np.testing.assert_allclose(state[:, :5], np.rad2deg(q[:, :5]), rtol=1e-5, atol=1e-4)
    lo, hi = load_spec("so101").lerobot[-1].range
    np.testing.assert_allclose(state[:, 5], (q[:, 5] - lo) / (hi - lo) * 100.0, rtol=1e-5, atol=1e-4)
    assert source.attrs["robot"] == "so101" and sorted(source.attrs["cameras"]) == ["front", "side"]
    assert main([*argv, "--out", str(out), "--format", "lerobot", "--append"]) != 0  # zarr-only option


@pytest.mark.slow  # 12-30 s on the shared 2-core machine (policy build + 2 steps + save)
def test_training_steps_from_a_lerobot_dataset(lerobot_demos: Path, tmp_path: Path) -> None:
    cfg = TrainConfig(
        dataset=str(lerobot_demos),
        out=str(tmp_path / "run"),
        policy=tiny_policy_config(),
        steps=2,
        batch_size=4,
        log_every=1,
        val_every=2,
        checkpoint_every=10,
        val_episodes=0,
        progress=False,
        precision="fp32",
    )
    result = train(cfg)
    assert result.finished and result.steps == 2 and np.isfinite(result.train_loss)
    assert result.policy is not None and result.policy.config.robot == "panda"  # from meta/geoprop.json


@pytest.fixture()
def real_like(lerobot_demos: Path, tmp_path: Path) -> Path:
    """The written dataset without our metadata, as a LeRobotDataset recorded elsewhere would be."""
    out = tmp_path / "real_like"
    shutil.copytree(lerobot_demos, out)
    (out / METADATA_FILE).unlink()
    return out


def test_dataset_without_metadata_needs_robot_and_camera(real_like: Path, zarr_demos: Path) -> None:
    with pytest.raises(DatasetError, match=r"robot spec.*camera calibration of \['front', 'side'\]"):
        open_episode_source(real_like)
    camera = Camera.from_dict(EpisodeStore(zarr_demos).attrs["cameras"]["front"])
    source = open_episode_source(real_like, robot="panda", cameras={"front": camera})
    np.testing.assert_allclose(source.array("qpos"), EpisodeStore(zarr_demos).array("qpos"), atol=1e-6)
    assert source.attrs["cameras"] == {"front": camera.to_dict()}


def test_unmappable_state_names_are_refused(real_like: Path, zarr_demos: Path) -> None:
    camera = Camera.from_dict(EpisodeStore(zarr_demos).attrs["cameras"]["front"])
    with pytest.raises(StateMappingError) as err:
        open_episode_source(real_like, robot="so101", cameras={"front": camera})
    message = str(err.value)
    assert "panda_joint1" in message  # the dataset's names
    assert "shoulder_pan.pos" in message and "'shoulder_pan'" in message  # the spec's side


def test_metaworld_store_round_trip(tmp_path: Path) -> None:
    """EE-delta actions are written as they are; the 39-value observation vector becomes LeRobot's
    observation.environment_state, apart from the joint state."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from geoprop_fk.sim.collect import collect_demos

    store = EpisodeStore(
        collect_demos(
            "metaworld", "button-press", 1, tmp_path / "mw.zarr", image_size=(SIZE, SIZE), progress=False
        ).path
    )
    out = write_lerobot_dataset(store, tmp_path / "mw")
    features = LeRobotDataset("local/mw", root=out).meta.features
    assert features["action"]["names"] == [f"action_{i}" for i in range(4)]
    assert features["observation.environment_state"]["shape"] == (39,)
    source = open_episode_source(out)
    assert source.keys == store.keys
    for key in ("action", "qpos", "state", "ee_pos"):
        np.testing.assert_allclose(source.array(key), store.array(key), rtol=1e-6, atol=1e-6)


def test_missing_lerobot_names_the_install_line(
    monkeypatch: pytest.MonkeyPatch, zarr_demos: Path, tmp_path: Path
) -> None:
    import sys

    from geoprop_fk.exceptions import GeoPropError

    monkeypatch.setitem(sys.modules, "lerobot.datasets.lerobot_dataset", None)  # import fails
    with pytest.raises(GeoPropError, match=r"pip install -e '\.\[lerobot\]'"):
        write_lerobot_dataset(zarr_demos, tmp_path / "never")
    assert not (tmp_path / "never").exists()


def test_train_config_cameras_open_a_dataset_without_metadata(
    real_like: Path, zarr_demos: Path, tmp_path: Path
) -> None:
    """``TrainConfig.cameras`` + ``policy.robot`` tell the loop what a real LeRobotDataset holds."""
    from geoprop_fk.training import build_policy

    camera_file = tmp_path / "front.json"
    Camera.from_dict(EpisodeStore(zarr_demos).attrs["cameras"]["front"]).save(camera_file)
    cfg = TrainConfig(
        dataset=str(real_like), out=str(tmp_path / "run"), policy=tiny_policy_config(robot="panda"), steps=1
    )
    with pytest.raises(DatasetError, match="camera calibration"):
        build_policy(cfg)
    policy, train_ds, _ = build_policy(TrainConfig(**{**cfg.__dict__, "cameras": {"front": str(camera_file)}}))
    assert policy.camera.to_dict() == Camera.from_file(camera_file).to_dict()
    assert len(train_ds) > 0


def test_inspect_reads_a_lerobot_dataset(
    lerobot_demos: Path, zarr_demos: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from geoprop_fk.cli import main

    assert main(["inspect", str(lerobot_demos)]) == 0
    out = capsys.readouterr().out
    assert "(LeRobotDataset)" in out and "robot panda" in out and "2 episodes" in out
    assert "img_front: video" in out and "qpos: shape (" in out
    # the same joint-limit count as the zarr store it was written from (qpos only: actions are not states)
    robot = EpisodeStore(zarr_demos).robot_model()
    outside = int(robot.outside_limits(EpisodeStore(zarr_demos).array("qpos")).sum())
    assert f"joint values outside the limits: {outside} of" in out
