"""The ``geoprop_diffusion`` plugin on every camera of a dataset: a front + wrist LeRobotDataset
(the wrist camera declared by its mount in the dataset's metadata, or by a camera file), one
calibration per camera, save/load, ``lerobot-train`` and ``geoprop-fk evaluate``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors

from geoprop_fk.camera import Camera
from geoprop_fk.data.lerobot_format import write_lerobot_dataset
from lerobot_policy_geoprop import GeopropDiffusionPolicy
from tests.test_lerobot_plugin import (
    REPO_ID,
    ROBOT,
    SIZE,
    TASK,
    TINY_CLI,
    dataset_for,
    first_batch,
    lerobot_train,
    tiny_config,
)
from tests.test_lerobot_plugin import lerobot_env as lerobot_env  # noqa: F401 - the fixture

CAMERAS = ["front", "wrist"]


@pytest.fixture(scope="module")
def wrist_demos(tmp_path_factory: pytest.TempPathFactory, lerobot_env: dict[str, str]) -> Path:  # noqa: F811
    """2 tabletop demos with the wrist camera, as a LeRobotDataset (geoprop-fk's writer)."""
    from geoprop_fk.sim.collect import collect_demos

    root = tmp_path_factory.mktemp("wrist_demos")
    collect_demos(
        "tabletop", TASK, 2, root / "demos.zarr", image_size=SIZE, robot=ROBOT, progress=False, wrist_camera=True
    )
    write_lerobot_dataset(root / "demos.zarr", root / "lerobot", repo_id=REPO_ID)
    return root / "lerobot"


@pytest.fixture(scope="module")
def made(wrist_demos: Path) -> dict[str, Any]:
    config = tiny_config(camera=None, cameras=CAMERAS)
    meta = LeRobotDatasetMetadata(REPO_ID, root=wrist_demos)
    torch.manual_seed(0)
    policy = make_policy(config, ds_meta=meta)
    pre, post = make_pre_post_processors(config, dataset_stats=meta.stats)
    dataset = dataset_for(config, wrist_demos)
    return {"policy": policy, "pre": pre, "batch": pre(first_batch(dataset)), "meta": meta}


def test_every_camera_gets_its_own_calibration_and_tokens(made: dict[str, Any]) -> None:
    policy = made["policy"]
    assert list(policy.cameras) == CAMERAS
    assert policy.cameras["wrist"].mount is not None and policy.cameras["wrist"].mount.link == "panda_hand"
    enc = policy.encoder
    assert enc.tokens_per_frame() == 2 * enc.camera_tokens_per_frame()
    batch = policy._windows(made["batch"])
    policy.eval()
    with torch.no_grad():
        cond = policy.diffusion.global_condition(batch)
        other = {**batch, "observation.images.wrist": batch["observation.images.wrist"].flip(-1)}
        moved = policy.cameras["front"].perturbed(translation_m=(0.03, 0.0, 0.0))
        assert not torch.allclose(policy.diffusion.global_condition(other), cond)  # the wrist images count
        drifted = policy.diffusion.global_condition(batch, camera=moved)  # a Camera replaces the one of its name
    half = cond.shape[1] // (2 * policy.config.n_obs_steps)
    per = cond.view(cond.shape[0], policy.config.n_obs_steps, 2, half)
    per_drifted = drifted.view_as(per)
    torch.testing.assert_close(per_drifted[:, :, 1], per[:, :, 1], rtol=0, atol=0)  # the wrist's part unchanged
    assert not torch.allclose(per_drifted[:, :, 0], per[:, :, 0])


def test_camera_files_override_the_datasets_calibration_per_camera(wrist_demos: Path, tmp_path: Path) -> None:
    meta = LeRobotDatasetMetadata(REPO_ID, root=wrist_demos)
    stored = json.loads((wrist_demos / "meta" / "geoprop.json").read_text())["attrs"]["cameras"]
    front = Camera.from_dict(stored["front"]).perturbed(translation_m=(0.01, 0.0, 0.0))
    config = tiny_config(camera=None, cameras=CAMERAS, camera_files={"front": str(front.save(tmp_path / "f.json"))})
    policy = make_policy(config, ds_meta=meta)
    assert policy.cameras["front"].allclose(front, atol=1e-9)
    assert policy.cameras["wrist"].allclose(Camera.from_dict(stored["wrist"]), atol=1e-9)
    with pytest.raises(ValueError, match=r"camera_files names cameras \['side2'\] that the policy does not see"):
        make_policy(tiny_config(camera=None, cameras=CAMERAS, camera_files={"side2": "x.json"}), ds_meta=meta)
    with pytest.raises(ValueError, match="no 'observation.images.top' among the images"):
        make_policy(tiny_config(camera=None, cameras=["front", "top"]), ds_meta=meta)
    every = make_policy(tiny_config(camera=None, cameras=["*"]), ds_meta=meta)
    assert list(every.cameras) == ["front", "side", "wrist"]
    every.save_pretrained(tmp_path / "every")  # a ["*"] checkpoint loads with the cameras it resolved
    loaded = GeopropDiffusionPolicy.from_pretrained(tmp_path / "every")
    assert list(loaded.cameras) == ["front", "side", "wrist"] and loaded.cameras["side"].allclose(every.cameras["side"])


def test_cameras_the_policy_does_not_see_leave_its_features(made: dict[str, Any]) -> None:
    """LeRobot stacks every image feature: the dataset's side camera, which the policy does not
    read, must not be needed (or size-checked) at select_action."""
    assert sorted(made["policy"].config.image_features) == [f"observation.images.{c}" for c in sorted(CAMERAS)]


def test_save_and_load_keep_every_camera_and_the_actions(made: dict[str, Any], tmp_path: Path) -> None:
    policy = made["policy"].eval()
    policy.save_pretrained(tmp_path / "saved")
    assert {p.name for p in (tmp_path / "saved").glob("camera*.json")} == {
        "camera.json",
        "camera_front.json",
        "camera_wrist.json",
    }
    loaded = GeopropDiffusionPolicy.from_pretrained(tmp_path / "saved").eval()
    assert list(loaded.cameras) == CAMERAS and loaded.cameras["wrist"].mount is not None
    noise = torch.randn(4, policy.config.horizon, 8, generator=torch.Generator().manual_seed(0))
    batch = {k: v for k, v in made["batch"].items() if k.startswith("observation.")}
    torch.testing.assert_close(
        loaded.predict_window_chunk(batch, noise=noise), policy.predict_window_chunk(batch, noise=noise)
    )


@pytest.mark.slow  # lerobot-train in a subprocess, then 2 short rollouts
def test_lerobot_train_on_front_and_wrist_and_evaluate(
    wrist_demos: Path,
    lerobot_env: dict[str, str],  # noqa: F811
    tmp_path: Path,
) -> None:
    cli = [arg for arg in TINY_CLI if not arg.startswith("--policy.camera=")] + ["--policy.cameras=[front, wrist]"]
    checkpoint = lerobot_train(wrist_demos, tmp_path / "run", lerobot_env, cli)
    policy = GeopropDiffusionPolicy.from_pretrained(checkpoint)
    assert list(policy.cameras) == CAMERAS and policy.cameras["wrist"].mount is not None

    from geoprop_fk.cli import main

    result = tmp_path / "result.json"
    argv = ["evaluate", "--policy", str(checkpoint), "--task", TASK, "--episodes", "2", "--envs", "1"]
    assert main([*argv, "--max-steps", "6", "--quiet", "--out", str(result)]) == 0
    assert [e["steps"] for e in json.loads(result.read_text())["episodes"]] == [6, 6]
