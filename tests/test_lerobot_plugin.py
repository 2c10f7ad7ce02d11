"""The LeRobot policy plugin ``lerobot_policy_geoprop`` (policy type ``geoprop_diffusion``): LeRobot's
plugin discovery, training through ``lerobot-train``, save/load, name mapping, and rollouts of its
checkpoints in our tabletop through ``evaluate_policy`` / ``geoprop-fk evaluate``.

The dataset is simulator demos (2 tabletop episodes at 48 px) written as a LeRobotDataset by
geoprop-fk's own writer; the hub is off and LeRobot's caches live under the test's temp dir.
Needs lerobot and the plugin installed (``pip install -e '.[lerobot]' -e ./lerobot_policy_geoprop``;
scripts/setup.sh does it).
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors

from geoprop_fk.data.lerobot_format import video_backend, write_lerobot_dataset
from geoprop_fk.data.lerobot_names import StateMappingError
from geoprop_fk.data.store import EpisodeStore
from geoprop_fk.kinematics import RobotModel
from lerobot_policy_geoprop import GeopropDiffusionConfig, GeopropDiffusionPolicy

TASK, ROBOT, CAMERA, SIZE = "press_button", "panda", "front", (48, 48)
REPO_ID = "local/geoprop_plugin_test"
#: A policy small enough for a few CPU steps: LeRobot's UNet at 32-64, 44 px crops of 48 px images.
TINY = {
    "robot": ROBOT,
    "camera": CAMERA,
    "down_dims": (32, 64),
    "horizon": 8,
    "n_action_steps": 4,
    "num_inference_steps": 2,
    "noise_scheduler_type": "DDIM",  # deterministic given the initial noise (DDPM draws noise every step)
    "crop_shape": (44, 44),
    "d_model": 32,
    "diffusion_step_embed_dim": 32,
    "device": "cpu",
    "push_to_hub": False,
}
TINY_CLI = [
    f"--policy.robot={ROBOT}",
    f"--policy.camera={CAMERA}",
    "--policy.down_dims=[32, 64]",
    "--policy.horizon=8",
    "--policy.n_action_steps=4",
    "--policy.num_inference_steps=2",
    "--policy.noise_scheduler_type=DDIM",
    "--policy.crop_shape=[44, 44]",
    "--policy.d_model=32",
    "--policy.diffusion_step_embed_dim=32",
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
]


@pytest.fixture(scope="module")
def lerobot_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Offline hub; LeRobot's and Hugging Face's caches under a temp dir (for this process and children)."""
    home = tmp_path_factory.mktemp("hf")
    env = {
        "HF_HUB_OFFLINE": "1",
        "HF_DATASETS_OFFLINE": "1",
        "HF_LEROBOT_HOME": str(home / "lerobot"),
        "HF_HOME": str(home / "hf"),
    }
    with pytest.MonkeyPatch.context() as mp:
        for key, value in env.items():
            mp.setenv(key, value)
        yield {**os.environ, **env}


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory, lerobot_env: dict[str, str]) -> dict[str, Path]:
    """2 tabletop demos (zarr) and the same demos as a LeRobotDataset (geoprop-fk's writer)."""
    from geoprop_fk.sim.collect import collect_demos

    root = tmp_path_factory.mktemp("demos")
    collect_demos("tabletop", TASK, 2, root / "demos.zarr", image_size=SIZE, robot=ROBOT, progress=False)
    write_lerobot_dataset(root / "demos.zarr", root / "lerobot", repo_id=REPO_ID)
    return {"zarr": root / "demos.zarr", "lerobot": root / "lerobot"}


def tiny_config(**overrides: Any) -> GeopropDiffusionConfig:
    return GeopropDiffusionConfig(**{**TINY, **overrides})


def dataset_for(config: GeopropDiffusionConfig, root: Path) -> LeRobotDataset:
    meta = LeRobotDatasetMetadata(REPO_ID, root=root)
    delta = resolve_delta_timestamps(config, meta)
    return LeRobotDataset(REPO_ID, root=root, delta_timestamps=delta, video_backend=video_backend())


def first_batch(dataset: LeRobotDataset, n: int = 4) -> dict[str, Any]:
    rows = [dataset[i] for i in np.linspace(0, len(dataset) - 1, n).astype(int)]
    return torch.utils.data.default_collate(rows)


@pytest.fixture(scope="module")
def made(demos: dict[str, Path]) -> dict[str, Any]:
    """A fresh policy from LeRobot's make_policy, its processors and a preprocessed batch of 4."""
    config = tiny_config()
    meta = LeRobotDatasetMetadata(REPO_ID, root=demos["lerobot"])
    torch.manual_seed(0)
    policy = make_policy(config, ds_meta=meta)
    pre, post = make_pre_post_processors(config, dataset_stats=meta.stats)
    dataset = dataset_for(config, demos["lerobot"])
    return {"policy": policy, "pre": pre, "post": post, "batch": pre(first_batch(dataset)), "dataset": dataset}


# ---------------------------------------------------------------- registration and configuration
def test_lerobot_finds_the_plugin_through_its_own_discovery(tmp_path: Path, lerobot_env: dict[str, str]) -> None:
    """A fresh interpreter (outside the repo) knows geoprop_diffusion only after LeRobot's
    register_third_party_plugins, and LeRobot's factory resolves its policy and processors by name."""
    code = (
        "from lerobot.configs.policies import PreTrainedConfig as C\n"
        "before = 'geoprop_diffusion' in C.get_known_choices()\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "from lerobot.policies.factory import get_policy_class, _make_processors_from_policy_config\n"
        "cls = get_policy_class('geoprop_diffusion')\n"
        "print(before, cls.__module__ + '.' + cls.__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=lerobot_env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-2:] == [
        "False",
        "lerobot_policy_geoprop.modeling_geoprop_diffusion.GeopropDiffusionPolicy",
    ]


@pytest.mark.parametrize(
    ("encoder", "extra"),
    [("geoprop", {}), ("geoprop", {"history": 6, "history_stride": 2}), ("geoprop_film", {}), ("vanilla", {})],
)
def test_state_window_covers_the_look_ahead(encoder: str, extra: dict[str, int]) -> None:
    config = tiny_config(encoder=encoder, n_obs_steps=2, **extra)
    expected = 2 + ((extra.get("history", 4) - 1) * extra.get("history_stride", 1) if encoder == "geoprop" else 0)
    assert config.state_frames == expected
    assert config.observation_delta_indices == list(range(1 - expected, 1))
    assert config.action_delta_indices == list(range(-1, -1 + config.horizon))  # LeRobot's, from To


def test_plugin_processors_are_lerobots_diffusion_pipelines_with_state_and_images_unscaled(
    made: dict[str, Any],
) -> None:
    from lerobot.configs.types import NormalizationMode
    from lerobot.policies.factory import _make_processors_from_policy_config

    from lerobot_policy_geoprop import make_geoprop_diffusion_pre_post_processors

    config, stats = made["policy"].config, made["dataset"].meta.stats
    ours = make_geoprop_diffusion_pre_post_processors(config, dataset_stats=stats)
    by_name = _make_processors_from_policy_config(config, dataset_stats=stats)  # the plugin naming rule
    for a, b in zip(ours, by_name, strict=True):  # pre- and post-processor
        assert [type(step) for step in a.steps] == [type(step) for step in b.steps]
    assert [type(step) for step in ours[0].steps] == [type(step) for step in made["pre"].steps]  # LeRobot's factory
    assert config.normalization_mapping["STATE"] is NormalizationMode.IDENTITY
    raw = first_batch(made["dataset"])
    out = ours[0](raw)
    assert torch.equal(out["observation.state"], raw["observation.state"])  # dataset units, for the name map
    assert torch.equal(out["observation.images.front"], raw["observation.images.front"])  # [0, 1]
    low, high = (torch.as_tensor(stats["action"][k], dtype=torch.float32) for k in ("min", "max"))
    moving = high - low > 1e-6  # LeRobot maps a constant dimension to -1
    expected = 2 * (raw["action"] - low) / torch.where(moving, high - low, 1.0) - 1
    assert torch.allclose(out["action"][..., moving], expected[..., moving], atol=1e-5)
    assert (out["action"][..., ~moving] == -1).all()


def test_config_refuses_unknown_encoders_and_pretrained_weights() -> None:
    with pytest.raises(ValueError, match="unknown encoder 'resnet'; choose one of"):
        tiny_config(encoder="resnet")
    with pytest.raises(ValueError, match="pretrained_backbone_weights='IMAGENET1K_V1'"):
        tiny_config(pretrained_backbone_weights="IMAGENET1K_V1")


# ---------------------------------------------------------------- the policy
def test_policy_takes_names_calibration_and_proprio_range_from_the_dataset(made: dict[str, Any], demos) -> None:
    from geoprop_fk.camera import Camera

    policy = made["policy"]
    store = EpisodeStore(demos["zarr"])
    assert policy.config.state_names == list(store.attrs["joint_names"])  # panda: names = joint names
    recorded = Camera.from_dict(store.attrs["cameras"][CAMERA])  # from the dataset's meta/geoprop.json
    assert torch.allclose(policy.camera.K, recorded.K) and torch.allclose(
        policy.camera.T_cam_world, recorded.T_cam_world
    )
    # the proprio range is that of every recorded frame's EE pose and gripper, here read from what
    # MuJoCo recorded (its xpos / xquat, w >= 0 as the proprio vector's), not from our FK
    quat = store.array("ee_quat_wxyz").reshape(-1, 4)
    quat = quat * np.where(quat[:, :1] < 0, -1.0, 1.0)
    flat = np.concatenate([store.array("ee_pos").reshape(-1, 3), quat, store.array("gripper").reshape(-1, 1)], 1)
    centre = (flat.min(0) + flat.max(0)) / 2
    half = np.maximum((flat.max(0) - flat.min(0)) / 2, 0.01)
    np.testing.assert_allclose(policy.encoder.proprio_centre.flatten().numpy(), centre, atol=1e-4)
    np.testing.assert_allclose(policy.encoder.proprio_half_range.flatten().numpy(), half, atol=1e-4)


def test_the_model_sets_up_all_that_lerobots_constructor_would(made: dict[str, Any]) -> None:
    """GeopropDiffusionModel skips DiffusionModel.__init__ (it would build LeRobot's RGB encoder):
    every attribute and submodule that constructor sets, but that encoder, is set, with LeRobot's
    values for the shared ones."""
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionModel

    ours = made["policy"].diffusion
    theirs = DiffusionModel(copy.deepcopy(ours.config))
    expected = (set(vars(theirs)) | set(theirs._modules)) - {"rgb_encoder"}
    assert expected - (set(vars(ours)) | set(ours._modules)) == set()
    assert ours.num_inference_steps == theirs.num_inference_steps
    assert ours.noise_scheduler.config == theirs.noise_scheduler.config
    assert type(ours.unet) is type(theirs.unet)


def test_loss_goes_down_on_a_fixed_batch(made: dict[str, Any]) -> None:
    policy = made["policy"]
    fresh = copy.deepcopy(policy).train()
    optim = torch.optim.Adam(fresh.get_optim_params(), lr=1e-3)
    losses = []
    for _ in range(10):
        torch.manual_seed(0)  # the same noise, timesteps and crops every step: only the weights change
        loss, _ = fresh.forward(made["batch"])
        optim.zero_grad()
        loss.backward()
        optim.step()
        losses.append(loss.item())
    assert np.isfinite(losses).all()
    assert losses[-1] < 0.75 * losses[0] and all(a > b for a, b in zip(losses[:-1], losses[1:], strict=True)), losses


def test_relative_actions_are_offsets_from_the_newest_state(made: dict[str, Any]) -> None:
    """Joint-target datasets train on offsets from s_t (None resolves to on: the action names are
    the state names); the offsets span about [-1, 1] and invert exactly to the actions."""
    policy, batch = made["policy"], made["batch"]
    assert policy.config.relative_actions is True
    state_t = batch["observation.state"][:, -1]
    targets = policy.relative.to_offsets(batch["action"], state_t)
    assert targets.abs().max() <= 1 + 1e-5  # the scale is the largest offset in the dataset
    moving = policy.relative.action_max > policy.relative.action_min
    assert targets[..., moving].abs().max() > 0.2  # scaled up from a few percent of the joint range
    assert (targets[..., moving] - batch["action"][..., moving]).abs().max() > 0.1  # not the absolute targets
    back = policy.relative.from_offsets(targets, state_t)
    assert torch.allclose(back, batch["action"], atol=1e-5)  # recorded actions lie within the joint limits
    far = policy.relative.from_offsets(torch.full_like(targets, 1e4), state_t)
    assert torch.allclose(far, policy.relative.limit_high.expand_as(far))  # clamped to the joint limits


def test_save_and_load_give_identical_actions(made: dict[str, Any], tmp_path: Path) -> None:
    policy = made["policy"].eval()
    policy.save_pretrained(tmp_path / "saved")
    assert {"config.json", "model.safetensors", "camera.json"} <= {p.name for p in (tmp_path / "saved").iterdir()}
    loaded = GeopropDiffusionPolicy.from_pretrained(tmp_path / "saved")
    assert loaded.config.state_names == policy.config.state_names
    window = {k: v for k, v in made["batch"].items() if k.startswith("observation.")}
    noise = torch.randn(
        4, policy.config.horizon, policy.config.action_feature.shape[0], generator=torch.Generator().manual_seed(1)
    )
    a, b = policy.predict_window_chunk(window, noise=noise), loaded.predict_window_chunk(window, noise=noise)
    assert torch.isfinite(a).all() and torch.equal(a, b)
    # LeRobot's control loop (queues): the same observation stream gives the same actions
    for p in (policy, loaded):
        p.reset()
    for t in range(6):
        obs = {k: v[:1, -1] for k, v in window.items() if not k.endswith(("_is_pad", "_valid"))}
        step_noise = noise[:1]
        assert torch.equal(
            policy.select_action(dict(obs), noise=step_noise), loaded.select_action(dict(obs), noise=step_noise)
        ), t


def test_a_robot_spec_file_travels_with_the_saved_policy(demos: dict[str, Path], tmp_path: Path) -> None:
    """A policy made with a spec YAML of its own saves the file beside its weights and loads it from
    there: the original gone, the loaded policy reads the saved spec and acts the same."""
    meta = LeRobotDatasetMetadata(REPO_ID, root=demos["lerobot"])
    spec = tmp_path / "my_panda.yaml"
    spec.write_text((Path(__file__).resolve().parents[1] / "robots" / "panda.yaml").read_text())
    torch.manual_seed(0)
    policy = make_policy(tiny_config(robot=str(spec)), ds_meta=meta).eval()
    policy.save_pretrained(tmp_path / "saved")
    assert (tmp_path / "saved" / "robot.yaml").read_text() == spec.read_text()
    spec.unlink()
    loaded = GeopropDiffusionPolicy.from_pretrained(tmp_path / "saved")
    assert Path(loaded.config.robot) == tmp_path / "saved" / "robot.yaml"
    dataset = dataset_for(policy.config, demos["lerobot"])
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    window = {k: v for k, v in pre(first_batch(dataset)).items() if k.startswith("observation.")}
    noise = torch.randn(4, policy.config.horizon, policy.config.action_feature.shape[0])
    assert torch.equal(
        policy.predict_window_chunk(window, noise=noise), loaded.predict_window_chunk(window, noise=noise)
    )
    # a spec given by name is the package's: nothing is copied
    named = tmp_path / "named"
    made_by_name = make_policy(tiny_config(), ds_meta=meta)
    made_by_name.save_pretrained(named)
    assert not (named / "robot.yaml").exists()


def test_the_plugin_refuses_what_it_cannot_build_naming_the_value(
    made: dict[str, Any], demos: dict[str, Path], tmp_path: Path
) -> None:
    """Each refusal names the bad value and what was expected, before any tensor is built."""
    meta = LeRobotDatasetMetadata(REPO_ID, root=demos["lerobot"])
    with pytest.raises(ValueError, match="history must be >= 1, got 0"):
        tiny_config(history=0)
    with pytest.raises(ValueError, match=r"camera 'wrist': no 'observation.images.wrist' among the images"):
        make_policy(tiny_config(camera="wrist"), ds_meta=meta)
    with pytest.raises(
        ValueError, match=r"names \[.*panda_joint1.*\] differ from the policy's state_names \['a', 'b'\]"
    ):
        make_policy(tiny_config(state_names=["a", "b"]), ds_meta=meta)

    camera_file = tmp_path / "camera.json"
    made["policy"].camera.save(camera_file)
    built = made["policy"].config

    def config_with(**changes: Any) -> GeopropDiffusionConfig:
        config = copy.deepcopy(built)
        for key, value in {"camera_file": str(camera_file), **changes}.items():
            setattr(config, key, value)
        return config

    names = list(built.state_names)
    with pytest.raises(ValueError, match="relative_actions needs the action names to equal the state names"):
        GeopropDiffusionPolicy(config_with(relative_actions=True, action_names=names[::-1]))
    with pytest.raises(
        ValueError, match=r"no calibration for camera 'front' .* --policy.camera_file=path/to/front.json .* calibrate"
    ):
        GeopropDiffusionPolicy(config_with(camera_file=None))
    with pytest.raises(
        ValueError, match=r"observation.state has no feature names .* --policy.state_names=.*panda_joint1"
    ):
        GeopropDiffusionPolicy(config_with(state_names=None, relative_actions=False))
    with pytest.raises(ValueError, match=r"encoder 'vanilla' needs a robot spec: give --policy.robot=.*'so101'"):
        GeopropDiffusionPolicy(config_with(encoder="vanilla", robot=None))
    with pytest.raises(ValueError, match="camera_file must be the path of one camera file"):
        GeopropDiffusionPolicy(config_with(camera_file={"front": str(camera_file)}))
    # camera_files for the one camera works as camera_file does
    assert GeopropDiffusionPolicy(config_with(camera_file=None, camera_files={"front": str(camera_file)})).camera
    small = made["policy"].camera.resized(made["policy"].camera.width // 2, made["policy"].camera.height // 2)
    small.save(tmp_path / "small.json")  # the same camera calibrated at half the resolution: rescaled
    with pytest.warns(UserWarning, match="rescaling K"):
        rescaled = GeopropDiffusionPolicy(config_with(camera_file=str(tmp_path / "small.json"))).camera
    assert rescaled.allclose(made["policy"].camera, atol=1e-6)
    other = made["policy"].camera.resized(made["policy"].camera.width, made["policy"].camera.height // 2)
    other.save(tmp_path / "other.json")
    with pytest.raises(ValueError, match="another aspect ratio"):
        GeopropDiffusionPolicy(config_with(camera_file=str(tmp_path / "other.json")))
    # the same config with the offending value restored builds
    assert GeopropDiffusionPolicy(config_with()).camera.size == made["policy"].camera.size


def test_unmappable_state_names_are_refused_listing_both_sides(demos: dict[str, Path]) -> None:
    meta = LeRobotDatasetMetadata(REPO_ID, root=demos["lerobot"])
    with pytest.raises(StateMappingError) as err:
        make_policy(tiny_config(robot="so101"), ds_meta=meta)  # a panda dataset for the SO-101 spec
    message = str(err.value)
    assert "panda_joint1" in message and "shoulder_pan" in message


def test_select_action_marks_the_copies_before_the_first_frame_invalid(made: dict[str, Any]) -> None:
    """LeRobot's queues pad the first steps with copies; the plugin hands the encoder which are real."""
    policy = made["policy"].eval()
    seen: list[torch.Tensor] = []
    original = policy.diffusion.global_condition

    def spy(batch: dict[str, torch.Tensor], camera: Any = None) -> torch.Tensor:
        seen.append(batch["observation.state_valid"].clone())
        return original(batch, camera)

    policy.diffusion.global_condition = spy  # type: ignore[method-assign]
    try:
        policy.reset()
        window = made["batch"]
        for _ in range(policy.config.n_action_steps + 1):  # two chunks
            policy.select_action(
                {k: v[:1, -1] for k, v in window.items() if k.startswith("observation.") and not k.endswith("_is_pad")}
            )
    finally:
        del policy.diffusion.global_condition
    th = policy.config.state_frames
    assert [v[0].tolist() for v in seen] == [[False] * (th - 1) + [True], [False] * (th - 1 - 4) + [True] * 5]


# ---------------------------------------------------------------- lerobot-train and evaluation
def lerobot_train(root: Path, out: Path, env: dict[str, str], policy_cli: list[str] = TINY_CLI) -> Path:
    """3 steps of ``lerobot-train --policy.type=geoprop_diffusion`` on the LeRobotDataset at
    ``root`` -> the checkpoint's ``pretrained_model`` folder."""
    cmd = [str(Path(sys.executable).with_name("lerobot-train")), "--policy.type=geoprop_diffusion", *policy_cli]
    cmd += [f"--dataset.repo_id={REPO_ID}", f"--dataset.root={root}", f"--dataset.video_backend={video_backend()}"]
    cmd += ["--steps=3", "--batch_size=4", "--num_workers=0", "--save_freq=3", "--log_freq=1", "--eval_freq=0"]
    cmd += ["--wandb.enable=false", f"--output_dir={out}"]
    run = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "step:3 " in run.stdout + run.stderr
    return out / "checkpoints" / "000003" / "pretrained_model"


@pytest.fixture(scope="module")
def checkpoint(demos: dict[str, Path], lerobot_env: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 steps of ``lerobot-train --policy.type=geoprop_diffusion`` on the demos."""
    return lerobot_train(demos["lerobot"], tmp_path_factory.mktemp("train") / "run", lerobot_env)


@pytest.mark.slow  # lerobot-train in a subprocess (~40 s on 2 cores)
def test_lerobot_train_checkpoint_loads_and_gives_finite_actions(checkpoint: Path, made: dict[str, Any]) -> None:
    assert json.loads((checkpoint / "config.json").read_text())["type"] == "geoprop_diffusion"
    policy = GeopropDiffusionPolicy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    assert policy.config.state_names == made["policy"].config.state_names
    item = made["dataset"][10]
    obs = {k: v[-1] for k, v in item.items() if k.startswith("observation.") and not k.endswith("_is_pad")}
    policy.reset()
    action = post(policy.select_action(pre(obs)))
    assert action.shape == (1, 8) and torch.isfinite(action).all()
    # the checkpoint clamps its targets to the URDF's joint limits (read here from the robot spec), kept in
    # LeRobot's min-max action space: normalised here with the dataset's own action statistics
    urdf = RobotModel.from_spec("panda").position_limits.to(policy.relative.limit_high)
    stats = made["dataset"].meta.stats["action"]
    low, high = (torch.as_tensor(np.asarray(stats[k], dtype=np.float32)).reshape(-1) for k in ("min", "max"))
    moving = high > low
    expected = 2 * (urdf - low[:, None]) / torch.where(moving, high - low, 1.0)[:, None] - 1
    torch.testing.assert_close(policy.relative.limit_low[moving], expected[moving, 0])
    torch.testing.assert_close(policy.relative.limit_high[moving], expected[moving, 1])


@pytest.mark.slow  # rolls 2 short episodes out (env start-up dominates)
def test_geoprop_fk_evaluate_rolls_the_lerobot_checkpoint_out(checkpoint: Path, tmp_path: Path, capsys) -> None:
    from geoprop_fk.cli import main

    out = tmp_path / "result.json"
    argv = ["evaluate", "--policy", str(checkpoint), "--task", TASK, "--episodes", "2", "--envs", "1"]
    argv += ["--max-steps", "6", "--quiet", "--out", str(out)]
    assert main(argv) == 0
    assert capsys.readouterr().out.startswith(f"{TASK}: ")
    data = json.loads(out.read_text())
    assert [(e["seed"], e["steps"]) for e in data["episodes"]] == [(10_000, 6), (10_001, 6)]
    assert data["encoder"] == "geoprop"
    assert np.isfinite(np.array([e["final_ee_pos"] for e in data["episodes"]])).all()


def test_bridge_builds_the_batch_the_dataset_gives(made: dict[str, Any], demos: dict[str, Path]) -> None:
    """Our zarr window through the bridge equals LeRobot's dataset item for the same frames: the
    state exactly (radians -> dataset units), the images within the video codec's error."""
    from lerobot_policy_geoprop import LeRobotPolicyBridge

    bridge = LeRobotPolicyBridge(made["policy"], made["pre"], made["post"])
    store, th, t = EpisodeStore(demos["zarr"]), made["policy"].config.state_frames, 20
    rows = np.arange(t - th + 1, t + 1)
    window = {
        "img_front": torch.as_tensor(store.array("img_front")[rows])[None],
        "qpos": torch.as_tensor(store.array("qpos")[rows])[None],
    }
    ours = bridge.lerobot_batch(window)
    item = made["dataset"][t]
    assert torch.allclose(ours["observation.state"][0], item["observation.state"], atol=1e-6)
    image_error = (ours["observation.images.front"][0] - item["observation.images.front"]).abs().mean()
    assert image_error < 0.03, image_error
    # a drifted calibration moves GeoProp's actions; the trained calibration given explicitly does not
    bridge.eval()
    noise = torch.randn(
        1, bridge.config.action_horizon, bridge.config.action_dim, generator=torch.Generator().manual_seed(0)
    )
    window["valid"] = torch.ones(1, th, dtype=torch.bool)
    nominal = bridge.predict_action(window, noise=noise)
    assert torch.equal(bridge.predict_action(window, camera=bridge.camera, noise=noise), nominal)
    drifted = bridge.camera.perturbed(translation_m=(0.03, 0.0, 0.0))
    assert not torch.allclose(bridge.predict_action(window, camera=drifted, noise=noise), nominal)
    # and back: joint targets in radians come out of the action map unchanged
    q = torch.as_tensor(store.array("action")[rows], dtype=torch.float64)
    assert torch.allclose(torch.as_tensor(bridge.action_map.to_robot(bridge.action_map.from_robot(q))), q)


def test_so101_state_in_degrees_reaches_the_encoder_as_radians(
    tmp_path: Path, demos: dict[str, Path], lerobot_env: dict[str, str]
) -> None:
    """An SO-101 dataset (LeRobot's units: degrees, gripper 0..100) with its columns in another
    order than the spec's joints: the policy maps them by name, and the encoder sees radians."""
    from geoprop_fk.camera import Camera
    from geoprop_fk.data.lerobot_names import StateNameMap

    limits = RobotModel.from_spec("so101").position_limits.double().numpy()  # (J, 2)
    rng = np.random.default_rng(0)
    n_frames = 12
    q = limits[:, 0] + (limits[:, 1] - limits[:, 0]) * rng.uniform(0.2, 0.8, (2 * n_frames, len(limits)))
    values, names = StateNameMap.from_spec("so101").from_robot(q)
    order = [5, 2, 0, 4, 1, 3]  # the dataset's column order: not the spec's
    names = [names[i] for i in order]
    values = values[:, order].astype(np.float32)
    image = {"dtype": "image", "shape": (48, 48, 3), "names": ["height", "width", "channels"]}
    features = {
        "observation.state": {"dtype": "float32", "shape": (6,), "names": names},
        "action": {"dtype": "float32", "shape": (6,), "names": names},
        "observation.images.front": image,
    }
    root = tmp_path / "so101"
    dataset = LeRobotDataset.create(repo_id="local/so101", fps=10, features=features, root=root, use_videos=False)
    for e in range(2):
        for t in range(n_frames):
            row = values[e * n_frames + t]
            pixels = rng.integers(0, 256, (48, 48, 3), dtype=np.uint8)
            dataset.add_frame(
                {"observation.state": row, "action": row, "observation.images.front": pixels, "task": "t"}
            )
        dataset.save_episode()
    dataset.finalize()
    camera_file = Camera.from_dict(EpisodeStore(demos["zarr"]).attrs["cameras"][CAMERA]).save(tmp_path / "cam.json")
    config = tiny_config(robot="so101", camera_file=str(camera_file))
    meta = LeRobotDatasetMetadata("local/so101", root=root)
    policy = make_policy(config, ds_meta=meta).eval()
    assert policy.config.state_names == names
    mapped = policy.diffusion.joint_angles(torch.as_tensor(values))
    assert torch.allclose(mapped.double(), torch.as_tensor(q), atol=1e-5)

    loaded = LeRobotDataset("local/so101", root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    batch = policy._windows(torch.utils.data.default_collate([loaded[i] for i in (5, 17)]))
    cond = policy.diffusion.global_condition(batch)
    th, to = config.state_frames, config.n_obs_steps
    images, _ = policy.diffusion.view.preprocess(
        batch["observation.images.front"][:, -to:], policy.diffusion.nominal_camera, False
    )
    index = batch["index"][:, None] + torch.arange(1 - th, 1)  # the window's frames (inside each episode here)
    q_window = torch.as_tensor(q, dtype=torch.float32)[index]
    expected = policy.encoder(images, q=q_window, valid=batch["observation.state_valid"]).flat
    assert torch.allclose(cond, expected, atol=1e-5)
