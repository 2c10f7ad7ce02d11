"""Policies on several cameras (front + the eye-in-hand wrist camera): collection records the wrist
camera with its mount, training and save/load carry every camera, and configs written before the
multi-camera fields load as one-camera policies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.camera import Camera, CameraRig
from geoprop_fk.data import DemoWindowDataset, EpisodeStore
from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.policy import DiffusionPolicy, PolicyConfig, stack_windows
from geoprop_fk.sim.scene import tabletop_layout
from geoprop_fk.training import build_policy, train
from tests.test_training import SIZE, tiny_policy_config, train_config


@pytest.fixture(scope="module")
def wrist_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from geoprop_fk.sim.collect import collect_demos

    out = tmp_path_factory.mktemp("demos") / "press_wrist.zarr"
    return collect_demos(
        "tabletop", "press_button", 2, out, image_size=(SIZE, SIZE), progress=False, wrist_camera=True
    ).path


def test_collection_records_the_wrist_camera_with_its_mount(wrist_dataset: Path) -> None:
    store = EpisodeStore(wrist_dataset)
    cams = store.attrs["cameras"]
    assert {"front", "side", "wrist"} <= set(cams)
    wrist = Camera.from_dict(cams["wrist"])
    spec = tabletop_layout("panda").wrist_camera
    assert wrist.mount is not None and wrist.mount.link == spec.link
    np.testing.assert_allclose(wrist.mount.T_link_cam, spec.T_link_cam, atol=1e-9)
    assert not wrist.has_extrinsics  # its pose follows FK, frame by frame
    images = store.array("img_wrist")
    assert images.shape[1:] == (SIZE, SIZE, 3) and images.dtype == np.uint8
    assert len(images) == len(store.array("img_front"))
    # the hand moves through the first episode: the wrist view changes far more than the front view
    front = store.array("img_front")
    change = {
        name: np.abs(a[0].astype(int) - a[30].astype(int)).mean() for name, a in [("wrist", images), ("front", front)]
    }
    assert change["wrist"] > 3 * change["front"], change


@pytest.mark.parametrize("encoder", ["geoprop", "vanilla"])
def test_a_front_and_wrist_policy_trains_saves_and_acts_the_same_after_loading(
    encoder: str, wrist_dataset: Path, tmp_path: Path
) -> None:
    cfg = train_config(
        wrist_dataset,
        tmp_path / "run",
        steps=3,
        checkpoint_every=3,
        val_every=3,
        policy=tiny_policy_config(encoder=encoder, camera=None, cameras=("front", "wrist")),
    )
    result = train(cfg)
    assert result.finished
    loaded = DiffusionPolicy.from_pretrained(result.policy_dir)
    assert loaded.config.cameras == ("front", "wrist") and loaded.image_keys == ["img_front", "img_wrist"]
    assert list(loaded.encoder.cameras) == ["front", "wrist"] and loaded.encoder.cameras["wrist"].mount is not None
    assert (Path(result.policy_dir) / "cameras.json").is_file()
    assert loaded.encoder.tokens_per_frame() == 2 * loaded.encoder.camera_tokens_per_frame()
    fresh, train_ds, _ = build_policy(cfg)
    fresh.load_state_dict(loaded.state_dict())
    fresh.eval()
    batch = stack_windows([train_ds[0], train_ds[len(train_ds) // 2]])
    noise = torch.randn(
        2, cfg.policy.action_horizon, fresh.config.action_dim, generator=torch.Generator().manual_seed(0)
    )
    torch.testing.assert_close(loaded.predict_action(batch, noise=noise), fresh.predict_action(batch, noise=noise))
    # the wrist images reach the policy: other wrist images, other actions
    other = {**batch, "img_wrist": torch.flip(torch.as_tensor(batch["img_wrist"]), dims=[-2])}
    assert not torch.allclose(loaded.condition(other, train=False), loaded.condition(batch, train=False))
    with pytest.raises(GeoPropError, match="the batch has no images 'img_wrist'"):
        loaded.predict_action({k: v for k, v in batch.items() if k != "img_wrist"}, noise=noise)


def test_a_policy_is_given_the_calibrations_of_exactly_its_cameras(wrist_dataset: Path) -> None:
    store = EpisodeStore(wrist_dataset)
    front = Camera.from_dict(store.attrs["cameras"]["front"])
    cfg = tiny_policy_config(camera=None, cameras=("front", "wrist"), action_dim=8, robot="panda")
    with pytest.raises(
        GeoPropError, match=r"sees cameras \['front', 'wrist'\] but was given calibrations of \['front'\]"
    ):
        DiffusionPolicy(cfg, CameraRig([front]))
    with pytest.raises(GeoPropError, match="camera='side' must be the first of cameras"):
        tiny_policy_config(camera="side", cameras=("front", "wrist"))
    with pytest.raises(GeoPropError, match="cameras must name distinct cameras"):
        tiny_policy_config(camera=None, cameras=("front", "front"))
    ds = DemoWindowDataset(store, obs_horizon=2, action_horizon=8, obs_keys=["img_wrist", "qpos"], state_frames=5)
    assert ds[0]["img_wrist"].shape[-3:] == (SIZE, SIZE, 3)


def test_configs_written_before_the_camera_fields_load_as_one_camera_policies() -> None:
    old = PolicyConfig(camera="front", action_dim=8).to_dict()
    for key in ("cameras", "separate_backbones"):
        old.pop(key)
    cfg = PolicyConfig.from_dict(json.loads(json.dumps(old)))
    assert cfg.cameras is None and cfg.separate_backbones is False and cfg.camera_names == ("front",)
    old.pop("d_model")
    with pytest.raises(GeoPropError, match=r"policy config misses \['d_model'\]"):
        PolicyConfig.from_dict(old)


def test_evaluation_renders_every_camera_the_policy_sees(wrist_dataset: Path, tmp_path: Path) -> None:
    from geoprop_fk.evaluation import evaluate_policy

    cfg = train_config(
        wrist_dataset,
        tmp_path / "run",
        steps=2,
        checkpoint_every=2,
        val_every=2,
        policy=tiny_policy_config(camera=None, cameras=("front", "wrist")),
    )
    result = evaluate_policy(train(cfg).policy_dir, "tabletop", "press_button", n_episodes=2, n_envs=1, max_steps=10)
    assert len(result.episodes) == 2 and all(e.steps == 10 for e in result.episodes)
