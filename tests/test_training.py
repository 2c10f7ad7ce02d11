"""Diffusion Policy training: every encoder learns, save/load, resume, two processes, bad input,
and the crop augmentation against the renderer's pixels."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.data import DatasetError, EpisodeStore
from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.nn import ENCODERS
from geoprop_fk.policy import DiffusionPolicy, PolicyConfig, stack_windows
from geoprop_fk.training import TrainConfig, build_policy, train

REPO = Path(__file__).resolve().parent.parent
SIZE, CROP = 48, 40


def tiny_policy_config(**overrides: object) -> PolicyConfig:
    settings: dict[str, object] = {
        "camera": "front",
        "crop_size": (CROP, CROP),
        "backbone_width": 16,
        "d_model": 32,
        "down_dims": (32, 64),
        "diffusion_step_embed_dim": 32,
        "action_horizon": 8,
        "n_action_steps": 4,
        "num_inference_steps": 3,
    }
    return PolicyConfig(**{**settings, **overrides})


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from geoprop_fk.sim.collect import collect_demos

    out = tmp_path_factory.mktemp("demos") / "press.zarr"
    return collect_demos("tabletop", "press_button", 3, out, image_size=(SIZE, SIZE), progress=False).path


def train_config(dataset: Path, out: Path, **overrides: object) -> TrainConfig:
    settings: dict[str, object] = {
        "dataset": str(dataset),
        "out": str(out),
        "policy": tiny_policy_config(),
        "steps": 6,
        "batch_size": 8,
        "log_every": 1,
        "val_every": 3,
        "checkpoint_every": 2,
        "progress": False,
        "precision": "fp32",
    }
    return TrainConfig(**{**settings, **overrides})


def _loss_before_and_after_eight_steps(cfg: TrainConfig) -> tuple[float, float]:
    """A fixed-noise loss of ``cfg``'s fresh policy before and after 8 Adam steps on 16 windows."""
    torch.manual_seed(0)
    policy, train_ds, _ = build_policy(cfg)
    batch = torch.utils.data.default_collate(
        [train_ds[i] for i in range(0, len(train_ds), max(1, len(train_ds) // 16))]
    )
    optimiser = torch.optim.Adam(policy.parameters(), lr=1e-3)

    def fixed_loss() -> float:
        with torch.no_grad():
            return float(policy.compute_loss(batch, torch.Generator().manual_seed(123)))

    before = fixed_loss()
    for step in range(8):
        loss = policy.compute_loss(batch, torch.Generator().manual_seed(step))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return before, fixed_loss()


@pytest.mark.parametrize("encoder", sorted(ENCODERS))
def test_training_steps_lower_the_loss_for_every_encoder(encoder: str, dataset: Path, tmp_path: Path) -> None:
    before, after = _loss_before_and_after_eight_steps(
        train_config(dataset, tmp_path, policy=tiny_policy_config(encoder=encoder))
    )
    assert after < before, encoder


def test_sample_prediction_regresses_the_clean_chunk(dataset: Path, tmp_path: Path) -> None:
    """prediction_type='sample' (the main job's quick setting): the loss is the UNet's distance to
    the clean normalised chunk, training lowers it, and sampling returns the UNet's last estimate."""
    cfg = train_config(dataset, tmp_path, policy=tiny_policy_config(prediction_type="sample"))
    before, after = _loss_before_and_after_eight_steps(cfg)
    assert after < before
    policy, train_ds, _ = build_policy(cfg)
    batch = torch.utils.data.default_collate([train_ds[0], train_ds[len(train_ds) // 2]])
    target = policy.normalise_actions(batch["action"] - policy.action_reference(batch))
    policy.unet.forward = lambda *args, **kwargs: target.float()  # an oracle for the clean chunk
    assert float(policy.compute_loss(batch, torch.Generator().manual_seed(0))) < 1e-12  # float32 rounding
    policy.eval()
    with torch.no_grad():
        actions = policy.predict_action(batch, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(actions, batch["action"].to(actions), atol=1e-5, rtol=0)


def test_save_and_load_give_identical_actions(dataset: Path, tmp_path: Path) -> None:
    policy, train_ds, _ = build_policy(train_config(dataset, tmp_path))
    policy.eval()
    batch = torch.utils.data.default_collate([train_ds[i] for i in (0, 5, 17)])
    policy.save_pretrained(tmp_path / "saved")
    assert {p.name for p in (tmp_path / "saved").iterdir()} >= {
        "config.json",
        "model.safetensors",
        "camera.json",
        "robot.yaml",
    }
    loaded = DiffusionPolicy.from_pretrained(tmp_path / "saved")
    a = policy.predict_action(batch, generator=torch.Generator().manual_seed(0))
    b = loaded.predict_action(batch, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b) and a.shape == (3, 8, policy.config.action_dim)
    assert torch.equal(loaded.encoder.proprio_centre, policy.encoder.proprio_centre)
    assert torch.equal(loaded.action_half_range, policy.action_half_range)
    # the CPU inference path (matmul convolutions, DDIM coefficients kept) keeps the actions to float rounding
    # and saves the same weights
    loaded.train()
    assert loaded.optimize_for_inference() is loaded and not loaded.training
    c = loaded.predict_action(batch, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(c, a, rtol=0, atol=1e-5)
    loaded.save_pretrained(tmp_path / "resaved")
    assert (tmp_path / "resaved" / "model.safetensors").read_bytes() == (
        tmp_path / "saved" / "model.safetensors"
    ).read_bytes()
    with pytest.raises(GeoPropError, match="is not a saved policy: model.safetensors is missing"):
        (tmp_path / "saved" / "model.safetensors").unlink()
        DiffusionPolicy.from_pretrained(tmp_path / "saved")


@pytest.mark.slow
def test_compiled_control_step_gives_the_eager_actions(dataset: Path, tmp_path: Path) -> None:
    """optimize_for_inference(compile_step=True): the encoder's encode and the whole DDIM chain
    compiled (the tiny UNet, 3 DDIM steps) sample the chunks the eager policy samples, to float
    rounding."""
    policy, train_ds, _ = build_policy(train_config(dataset, tmp_path))
    policy.eval()
    batch = torch.utils.data.default_collate([train_ds[0]])
    eager = policy.predict_action(batch, generator=torch.Generator().manual_seed(0))
    policy.optimize_for_inference(compile_step=True)
    assert policy._compiled_denoise is not None and "encode" in vars(policy.encoder)  # the compiled encode
    compiled = policy.predict_action(batch, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(compiled, eager, rtol=0, atol=1e-5)
    again = policy.predict_action(batch, generator=torch.Generator().manual_seed(1))  # the cached graph
    assert not torch.equal(again, compiled) and again.shape == compiled.shape


def test_resume_equals_an_uninterrupted_run(dataset: Path, tmp_path: Path) -> None:
    full = train(train_config(dataset, tmp_path / "full"))
    assert full.finished and full.steps == 6
    part = train(train_config(dataset, tmp_path / "cut", stop_after_steps=3))
    assert not part.finished and part.steps == 3
    rest = train(train_config(dataset, tmp_path / "cut", resume=True))
    assert rest.finished and rest.steps == 6
    a = torch.load(tmp_path / "full/checkpoints/last.pt", weights_only=False)
    b = torch.load(tmp_path / "cut/checkpoints/last.pt", weights_only=False)
    for key, value in a["policy"].items():
        assert torch.allclose(value.float(), b["policy"][key].float(), atol=1e-6), key
    for x, y in zip(a["ema"]["shadow_params"], b["ema"]["shadow_params"], strict=True):
        assert torch.allclose(x, y, atol=1e-6)
    lines = (tmp_path / "cut/metrics.jsonl").read_text().splitlines()
    assert [eval(ln)["step"] for ln in lines if '"loss"' in ln] == [1, 2, 3, 4, 5, 6]  # noqa: S307 - our JSON
    assert (tmp_path / "cut/loss.png").stat().st_size > 0
    assert (tmp_path / "cut/train_config.yaml").read_text().count("stop_after_steps") == 1


@pytest.mark.slow  # three 10-step runs at batch 32
def test_a_crash_between_checkpoints_after_an_epoch_boundary_resumes_to_the_uninterrupted_weights(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Checkpoints every 3 steps; the run dies after step 7 (its metrics line already written,
    the last checkpoint at step 6, in the second epoch). Resuming from step 6 continues the second
    epoch at its offset, drops the dead step's metrics line and ends on the weights of a run that
    never stopped, with every step logged exactly once."""
    from geoprop_fk.training import loop
    from geoprop_fk.training.loop import epoch_batches

    settings = {"steps": 10, "batch_size": 32, "checkpoint_every": 3, "val_every": 100}
    _, train_ds, _ = build_policy(train_config(dataset, tmp_path / "probe", **settings))
    steps_per_epoch = len(epoch_batches(len(train_ds), 32, 1, 0, 0, 0))
    assert 3 < steps_per_epoch < 6  # step 6 lies inside the second epoch, past its first step
    full = train(train_config(dataset, tmp_path / "full", **settings))
    real = loop.drift_rng

    def dies_at_step_8(seed: int, rank: int, step: int) -> object:
        if step == 7:  # called before the 8th optimiser step
            raise RuntimeError("killed")
        return real(seed, rank, step)

    monkeypatch.setattr(loop, "drift_rng", dies_at_step_8)
    with pytest.raises(RuntimeError, match="killed"):
        train(train_config(dataset, tmp_path / "cut", **settings))
    monkeypatch.setattr(loop, "drift_rng", real)
    cut = tmp_path / "cut"
    assert torch.load(cut / "checkpoints/last.pt", weights_only=False)["step"] == 6
    logged = [json.loads(line)["step"] for line in (cut / "metrics.jsonl").read_text().splitlines()]
    assert logged[-1] == 7  # the crashed run had logged a step past its checkpoint
    rest = train(train_config(dataset, cut, resume=True, **settings))
    assert rest.finished and rest.steps == full.steps == 10
    a = torch.load(tmp_path / "full/checkpoints/last.pt", weights_only=False)
    b = torch.load(cut / "checkpoints/last.pt", weights_only=False)
    for key, value in a["policy"].items():
        torch.testing.assert_close(b["policy"][key], value, atol=1e-6, rtol=0, msg=key)
    for x, y in zip(a["ema"]["shadow_params"], b["ema"]["shadow_params"], strict=True):
        torch.testing.assert_close(y, x, atol=1e-6, rtol=0)
    rows = [json.loads(line) for line in (cut / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "loss" in r] == list(range(1, 11))
    full_rows = [json.loads(line) for line in (tmp_path / "full/metrics.jsonl").read_text().splitlines()]
    assert [r["loss"] for r in rows if "loss" in r] == pytest.approx([r["loss"] for r in full_rows if "loss" in r])


def test_resume_refuses_a_changed_schedule_or_learning_rate(dataset: Path, tmp_path: Path) -> None:
    train(train_config(dataset, tmp_path / "run", stop_after_steps=2))
    with pytest.raises(GeoPropError, match=r"written for a 6-step schedule, this config has 8 steps"):
        train(train_config(dataset, tmp_path / "run", resume=True, steps=8))
    with pytest.raises(
        GeoPropError, match=r"is from a different run; resuming would not repeat it: lr: 0.0001 -> 0.0002"
    ):
        train(train_config(dataset, tmp_path / "run", resume=True, lr=2e-4))
    assert torch.load(tmp_path / "run/checkpoints/last.pt", weights_only=False)["step"] == 2  # untouched


def test_two_processes_train_to_identical_weights(dataset: Path, tmp_path: Path) -> None:
    script = tmp_path / "ddp.py"
    script.write_text(
        "import sys, torch\n"
        "from geoprop_fk.training import TrainConfig, train\n"
        "from tests.test_training import train_config\n"
        "from pathlib import Path\n"
        "cfg = train_config(Path(sys.argv[1]), Path(sys.argv[2]), steps=3, val_episodes=0)\n"
        "from accelerate import PartialState\n"
        "result = train(cfg)\n"
        "state = PartialState()\n"
        "torch.save(result.policy.state_dict(), Path(sys.argv[2]) / f'weights_rank{state.process_index}.pt')\n"
        "summary = f'world {state.num_processes} rank {state.process_index} steps {result.steps}'\n"
        "(Path(sys.argv[2]) / f'summary_rank{state.process_index}.txt').write_text(summary)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    with socket.socket() as probe:  # a port free now (a fixed one collides with another run on the machine)
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", str(port)]
    out = subprocess.run(
        [*cmd, str(script), str(dataset), str(tmp_path / "run")],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    # each rank reports in its own file: the two ranks' prints to one stdout can interleave mid-line
    for r in (0, 1):
        assert (tmp_path / "run" / f"summary_rank{r}.txt").read_text() == f"world 2 rank {r} steps 3"
    # every rank saved its own weights next to the shared checkpoint
    ranks = [torch.load(tmp_path / "run" / f"weights_rank{r}.pt", weights_only=True) for r in (0, 1)]
    for key, value in ranks[0].items():
        assert torch.equal(value, ranks[1][key]), key
    single = torch.load(tmp_path / "run/checkpoints/last.pt", weights_only=False)["policy"]
    initial, _, _ = build_policy(train_config(dataset, tmp_path / "x", steps=3, val_episodes=0))
    moved = [k for k, v in single.items() if v.is_floating_point() and not torch.equal(v, initial.state_dict()[k])]
    assert moved, "the weights did not train"


# ---------------------------------------------------------------- bad input, before training starts
def test_bad_training_input_is_named(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="was recorded with robot 'panda' but the config says robot='ur5'"):
        train(train_config(dataset, tmp_path, policy=tiny_policy_config(robot="ur5")))
    with pytest.raises(DatasetError, match=r"no camera 'wrist' in the dataset; it has \['front', 'side'\]"):
        train(train_config(dataset, tmp_path, policy=tiny_policy_config(camera="wrist")))
    with pytest.raises(DatasetError, match="actions have 8 values but the config says action_dim=7"):
        train(train_config(dataset, tmp_path, policy=tiny_policy_config(action_dim=7)))
    with pytest.raises(GeoPropError, match=r"crop_size \(64, 64\) is larger than the images"):
        train(train_config(dataset, tmp_path, policy=tiny_policy_config(crop_size=(64, 64))))
    with pytest.raises(GeoPropError, match="--resume: no checkpoint at"):
        train(train_config(dataset, tmp_path / "never", resume=True))
    with pytest.raises(DatasetError, match="dataset not found"):
        train(train_config(tmp_path / "missing.zarr", tmp_path))
    with pytest.raises(GeoPropError, match="unknown encoder 'transformer'"):
        tiny_policy_config(encoder="transformer")
    with pytest.raises(GeoPropError, match="n_action_steps=9 exceeds"):
        tiny_policy_config(n_action_steps=9)
    with pytest.raises(
        GeoPropError, match=r"unknown prediction_type 'v_prediction'; choose one of \('epsilon', 'sample'\)"
    ):
        tiny_policy_config(prediction_type="v_prediction")


def test_train_command_line(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from geoprop_fk.cli import main

    argv = ["train", "--dataset", str(dataset), "--out", str(tmp_path / "cli"), "--steps", "2", "--batch_size", "4"]
    argv += ["--progress", "false", "--precision", "fp32", "--policy.crop_size", f"[{CROP}, {CROP}]"]
    argv += ["--policy.down_dims", "[32, 64]", "--policy.action_horizon", "8", "--policy.n_action_steps", "4"]
    assert main(argv) == 0
    assert "train: finished; 2/2 steps" in capsys.readouterr().out
    assert DiffusionPolicy.from_pretrained(tmp_path / "cli" / "policy").config.down_dims == (32, 64)
    umask = os.umask(0)
    os.umask(umask)
    modes = {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / "cli" / "policy").iterdir()}
    assert set(modes.values()) == {0o666 & ~umask}, modes  # the weights as readable as the config
    import shutil

    from safetensors.torch import load_file, save_file

    other = shutil.copytree(tmp_path / "cli" / "policy", tmp_path / "other")
    state = load_file(str(other / "model.safetensors"))
    key = next(k for k, v in state.items() if v.dim() == 2)
    state[key] = torch.zeros(state[key].shape[0] + 1, state[key].shape[1])  # weights of another run's size
    save_file(state, str(other / "model.safetensors"))
    with pytest.raises(GeoPropError, match=rf"1 weights of another shape, e.g. {key}"):
        DiffusionPolicy.from_pretrained(other)
    assert main(["train", "--dataset", str(tmp_path / "nope.zarr")]) == 2
    assert "geoprop-fk train: error: dataset not found" in capsys.readouterr().err
    # a folder that holds a run is not trained over unasked; --resume alone means --resume true
    assert main(argv) == 2 and "already holds a run" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 0 and "had already finished (2 steps)" in capsys.readouterr().out
    assert main([*argv, "--overwrite", "--steps", "1"]) == 0 and "1/1 steps" in capsys.readouterr().out
    # bad values: one line naming them, not draccus's traceback
    for bad, message in (
        (["--steps", "-1"], "steps must be >= 0, got -1"),
        (["--steps", "abc"], "`steps`: Couldn't parse 'abc' into an int"),
        (["--policy.crop_size", "28,28"], 'a tuple or list is written as "[84, 84]"'),
        (["--policy.encoder", "bogus"], "unknown encoder 'bogus'"),
    ):
        assert main([*argv, "--overwrite", *bad]) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (bad, err)


# ---------------------------------------------------------------- crops and the camera
def test_random_crops_keep_the_projected_ee_on_the_rendered_ee() -> None:
    """Render the EE marker, crop at random offsets as training does, and compare the marker's
    centroid in each crop with the adapter's projection through the per-sample intrinsics."""
    from geoprop_fk.nn import EncoderSettings, GeoPropAdapter
    from geoprop_fk.policy import ImagePreprocessor, policy_camera
    from geoprop_fk.sim.marker_check import site_centroid
    from geoprop_fk.sim.tabletop import TabletopEnv

    size, crop = 96, 80
    env = TabletopEnv("panda", "pick_place", image_size=(size, size), render_images=False)
    try:
        env.reset(seed=3)
        site = env.model.site("ee_marker").id
        env.model.site_size[site] = [0.02, 0, 0]
        _, count = site_centroid(env.model, env.data, "front", (size, size), site)
        assert count > 12
        import mujoco

        opt = mujoco.MjvOption()
        opt.geomgroup[:] = 0
        opt.sitegroup[:] = 0
        opt.sitegroup[env.model.site_group[site]] = 1
        from geoprop_fk.sim.render import fast_renderer

        renderer = fast_renderer(env.model, size, size)
        renderer.enable_segmentation_rendering()
        renderer.update_scene(env.data, camera="front", scene_option=opt)
        seg = renderer.render()
        renderer.close()
        mask = (seg[..., 0] == site) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_SITE))
        image = np.repeat((mask * 255).astype(np.uint8)[..., None], 3, -1)
        camera = env.camera("front")
        q = torch.as_tensor(env.qpos, dtype=torch.float32)
    finally:
        env.close()
    nominal = policy_camera(camera, None, (crop, crop))
    B = 12
    images, K = ImagePreprocessor(None, (crop, crop))(
        torch.as_tensor(image).expand(B, 1, size, size, 3),
        nominal,
        train=True,
        generator=torch.Generator().manual_seed(1),
    )
    assert K is not None and len({tuple(k[:2, 2].tolist()) for k in K}) > 1  # different crops
    adapter = GeoPropAdapter("panda", nominal, variant="base", settings=EncoderSettings(backbone_width=16)).eval()
    out = adapter(images, q.expand(B, 1, -1), intrinsics=K)
    compared = 0
    for b in range(B):
        ys, xs = np.nonzero(images[b, 0, 0].numpy() > 0)  # the marker's pixels in this crop
        if len(xs) < mask.sum():
            continue  # the crop cuts the marker: its centroid would be biased
        centroid = np.array([xs.mean(), ys.mean()])
        assert np.linalg.norm(out.uv_px[b, 0, 0].numpy() - centroid) < 0.5, b
        compared += 1
    assert compared >= 3


def test_select_action_keeps_the_queues(dataset: Path, tmp_path: Path) -> None:
    from geoprop_fk.sim.tabletop import TabletopEnv

    policy, _, _ = build_policy(train_config(dataset, tmp_path))
    policy.eval()
    calls = []
    original = policy.predict_action

    def counting(batch: dict, **kwargs: object) -> torch.Tensor:
        calls.append(batch["valid"].clone())
        return original(batch, **kwargs)

    policy.predict_action = counting  # type: ignore[method-assign]
    env = TabletopEnv("panda", "press_button", image_size=(SIZE, SIZE))
    try:
        obs, _ = env.reset(seed=0)
        policy.reset()
        for _ in range(9):
            action = policy.select_action(obs)
            assert action.shape == (policy.config.action_dim,)
            obs, *_ = env.step(action)
    finally:
        env.close()
    assert len(calls) == 3  # steps 0, 4, 8 with n_action_steps = 4
    assert calls[0].tolist() == [[False] * (policy.state_frames - 1) + [True]]  # padded history at the start
    assert calls[1][0].sum() == min(5, policy.state_frames)


def test_evaluation_env_observations_reach_the_policy_as_the_recorded_frames(dataset: Path, tmp_path: Path) -> None:
    """Replaying a demonstration's actions in the evaluation env from its seed gives the
    recorded frames, and the policy's chunk from the env's observation history equals its
    chunk from the dataset window of the same step (same noise): training and closed-loop
    evaluation feed the policy the same inputs."""
    from geoprop_fk.evaluation.envs import EvaluationEnv

    policy, _, _ = build_policy(train_config(dataset, tmp_path))
    policy.eval()
    store = EpisodeStore(dataset)
    episode, seed = store.episode_slices()[1], int(store.episode_seeds[1])
    windows = policy.demo_windows(dataset)
    recorded = windows.data  # the episode store's arrays, read once by the dataset
    env = EvaluationEnv("tabletop", "press_button", (SIZE, SIZE), "front", policy.observation_keys)
    history = policy.new_history()
    shape = (1, policy.config.action_horizon, policy.config.action_dim)
    try:
        obs, _ = env.reset(seed=seed)
        for k, t in enumerate(range(episode.start, episode.stop)):
            for key in policy.observation_keys:
                np.testing.assert_array_equal(obs[key], recorded[key][t], err_msg=f"{key} at step {k}")
            history.push(obs)
            if k <= policy.state_frames or k % 5 == 0 or t == episode.stop - 1:  # every padded window
                noise = torch.randn(shape, generator=torch.Generator().manual_seed(k))
                from_env = policy.predict_action(stack_windows([history.window()]), noise=noise)
                from_dataset = policy.predict_action({n: v[None] for n, v in windows[t].items()}, noise=noise)
                torch.testing.assert_close(from_env, from_dataset, rtol=0, atol=0, msg=f"chunk at step {k}")
            obs, *_ = env.step(recorded["action"][t])
    finally:
        env.close()


def test_cartesian_state_policy(dataset: Path, tmp_path: Path) -> None:
    """Cartesian mode (MetaWorld's): position, orientation and gripper from the recorded keys."""
    cfg = train_config(dataset, tmp_path, policy=tiny_policy_config(state_mode="cartesian"))
    policy, train_ds, _ = build_policy(cfg)
    assert policy.encoder.robot is None and set(policy.observation_keys) >= {"ee_pos", "ee_quat_wxyz", "gripper"}
    batch = torch.utils.data.default_collate([train_ds[i] for i in range(4)])
    assert torch.isfinite(policy.compute_loss(batch)).all()
    half = policy.encoder.proprio_half_range[0]
    assert (half[3:7] < 1.0).all() and half[7] > 0  # orientation and gripper statistics are real, not placeholders
    assert replace(cfg.policy, state_mode="joint").state_mode == "joint"


def test_relative_actions_are_offsets_from_the_newest_joint_state(dataset: Path, tmp_path: Path) -> None:
    """Joint mode predicts offsets from q_t: statistics of the offsets, q_t added back on output."""
    policy, train_ds, _ = build_policy(train_config(dataset, tmp_path, policy=tiny_policy_config(encoder="no_proprio")))
    assert policy.config.relative_actions is None and policy.config.uses_relative_actions
    offsets = train_ds.action_offsets("qpos")
    sample = train_ds[7]
    np.testing.assert_allclose(
        offsets[7 * policy.config.action_horizon : 8 * policy.config.action_horizon],
        (sample["action"] - sample["qpos"][-1]).numpy(),
    )
    low, high = offsets.min(0), offsets.max(0)
    np.testing.assert_allclose(policy.action_centre.numpy(), (low + high) / 2, atol=1e-6)
    # the offsets span far less than the absolute targets: that is the point of them
    assert (high - low)[:7].max() < 0.5 * (train_ds.stats["action"]["max"] - train_ds.stats["action"]["min"])[:7].max()

    # No-Proprio's network sees no state, so shifting q_t shifts its actions by exactly that much
    policy.eval()
    batch = torch.utils.data.default_collate([train_ds[i] for i in (0, 9)])
    shifted = {**batch, "qpos": batch["qpos"] + 0.05}
    a = policy.predict_action(batch, generator=torch.Generator().manual_seed(0))
    b = policy.predict_action(shifted, generator=torch.Generator().manual_seed(0))
    arm = slice(0, 7)  # the finger target sits at its joint limit already, where it is clamped (below)
    torch.testing.assert_close((b - a)[..., arm], torch.full_like(a[..., arm], 0.05), atol=1e-5, rtol=0)
    # ... until the targets reach the joint limits, where they are clamped
    from geoprop_fk.kinematics import RobotModel

    upper = torch.as_tensor(RobotModel.from_spec("panda").position_limits[:, 1], dtype=torch.float32)
    beyond = policy.predict_action({**batch, "qpos": batch["qpos"] + 10.0}, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(beyond, upper.expand_as(beyond))

    absolute, _, _ = build_policy(
        train_config(dataset, tmp_path, policy=tiny_policy_config(encoder="no_proprio", relative_actions=False))
    )
    np.testing.assert_allclose(
        absolute.action_centre.numpy(),
        (train_ds.stats["action"]["min"] + train_ds.stats["action"]["max"]) / 2,
        atol=1e-6,
    )
    # a config saved without the field is refused (no default could say which targets it was trained on)
    saved = policy.config.to_dict()
    del saved["relative_actions"]
    with pytest.raises(GeoPropError, match=r"policy config misses \['relative_actions'\]"):
        PolicyConfig.from_dict(saved)
    with pytest.raises(GeoPropError, match="relative_actions=True needs state_mode='joint'"):
        tiny_policy_config(state_mode="cartesian", relative_actions=True)
    assert not tiny_policy_config(state_mode="cartesian").uses_relative_actions


def test_paper_presets_build_with_resnet18_and_vit_b() -> None:
    """The paper's setting: 224 px crops with a full-width ResNet-18 (GroupNorm) or ViT-B/16."""
    from geoprop_fk.camera import Camera

    camera = Camera.from_file(REPO / "calib" / "panda_front.json").resized(256, 256)
    for backbone, channels in (("resnet18", (64, 128, 256, 512)), ("vit_base_patch16_224", (768,) * 4)):
        cfg = PolicyConfig.paper(backbone=backbone, robot="panda", action_dim=8)
        policy = DiffusionPolicy(cfg, camera)
        assert policy.encoder.backbone.channels == channels and policy.nominal_camera.size == (224, 224)
        assert (policy.encoder.target_grid.width, policy.encoder.target_grid.height) == (14, 14)
        assert policy.config.action_horizon == 32 and policy.config.obs_horizon == 2


# ---------------------------------------------------------------------------- train-time extrinsic drift
def test_augmentation_drifts_stay_within_their_magnitudes_and_are_drawn_as_written() -> None:
    import math

    from geoprop_fk.camera import sample_drifts
    from geoprop_fk.camera.transforms import rotation_about_axis

    drifts = sample_drifts(5, 0.05, 3.0, np.random.default_rng(0), magnitudes="uniform")
    assert all(d.translation_norm_m <= 0.05 + 1e-12 and d.rotation_angle_deg <= 3.0 + 1e-9 for d in drifts)
    assert len({round(d.translation_norm_m, 9) for d in drifts}) == 5  # random magnitudes, not one
    # the draws, written out: direction, axis, then the two sizes (training's augmentation order)
    rng = np.random.default_rng(0)
    for d in drifts:
        t_dir, r_axis = rng.normal(size=3), rng.normal(size=3)
        t = rng.uniform(0.0, 0.05) * t_dir / np.linalg.norm(t_dir)
        R = rotation_about_axis(r_axis / np.linalg.norm(r_axis), math.radians(rng.uniform(0.0, 3.0)))
        np.testing.assert_allclose(d.t, t, rtol=0, atol=1e-15)
        np.testing.assert_allclose(d.R, R, rtol=0, atol=1e-15)
    with pytest.raises(Exception, match="magnitudes must be 'exact' or 'uniform'"):
        sample_drifts(2, 0.01, magnitudes="up to")


def test_per_sample_extrinsics_project_each_sample_with_its_own_camera(dataset: Path, tmp_path: Path) -> None:
    from geoprop_fk.camera import sample_drifts
    from geoprop_fk.exceptions import CameraError
    from geoprop_fk.training.loop import extrinsic_drift_batch

    policy, train_ds, _ = build_policy(train_config(dataset, tmp_path))
    policy.eval()
    batch = torch.utils.data.default_collate([train_ds[i] for i in (0, 4, 9, 13)])
    images, kwargs = policy.encoder_inputs(batch, train=False)
    nominal = policy.encoder(images, **kwargs).uv_px  # (B, To, A, 2)
    B = len(images)
    same = policy.nominal_camera.T_cam_world.expand(B, 4, 4)
    torch.testing.assert_close(policy.encoder(images, **kwargs, extrinsics=same).uv_px, nominal, atol=1e-4, rtol=0)
    with torch.autocast("cpu", dtype=torch.bfloat16):  # the motion runs in full precision under autocast too
        uv_bf16 = policy.encoder(images, **kwargs, extrinsics=same).uv_px
    torch.testing.assert_close(uv_bf16.float(), nominal, atol=1e-3, rtol=0)
    assert extrinsic_drift_batch(policy, batch, (0.0, 0.0), np.random.default_rng(3)) is batch  # zero drift: a no-op
    drifted_batch = extrinsic_drift_batch(policy, batch, (5.0, 3.0), np.random.default_rng(3))
    assert "T_cam_world" not in batch and drifted_batch["T_cam_world"].shape == (B, 4, 4)
    images_d, kwargs_d = policy.encoder_inputs(drifted_batch, train=False)
    drifted = policy.encoder(images_d, **kwargs_d).uv_px
    drifts = sample_drifts(B, 0.05, 3.0, np.random.default_rng(3), magnitudes="uniform")  # the same draws
    for b, drift in enumerate(drifts):
        one = {k: (v[b : b + 1] if torch.is_tensor(v) else v) for k, v in kwargs.items()}
        alone = policy.encoder(images[b : b + 1], **{**one, "camera": drift.apply(policy.nominal_camera)}).uv_px
        torch.testing.assert_close(drifted[b : b + 1], alone, atol=1e-3, rtol=0)
    shift = (drifted - nominal).norm(dim=-1).amax(dim=(1, 2))
    assert (shift > 0.05).all() and shift.unique().numel() == B  # every sample its own drift
    # bad extrinsics are refused by name, before anything is projected
    with pytest.raises(CameraError, match=r"shape \(B=4, 4, 4\), got \(4, 3, 4\)"):
        policy.encoder(images, **kwargs, extrinsics=same[:, :3])
    scaled = same.clone()
    scaled[1, :3, :3] *= 1.1
    with pytest.raises(CameraError, match=r"samples \[1\] are not rigid"):
        policy.encoder(images, **kwargs, extrinsics=scaled)


@pytest.mark.parametrize("encoder", ["geoprop", "vanilla"])
def test_extrinsic_augmentation_changes_the_loss_of_projecting_encoders_only(
    encoder: str, dataset: Path, tmp_path: Path
) -> None:
    from geoprop_fk.training.loop import drift_rng, extrinsic_drift_batch

    torch.manual_seed(0)
    policy, train_ds, _ = build_policy(train_config(dataset, tmp_path, policy=tiny_policy_config(encoder=encoder)))
    batch = torch.utils.data.default_collate([train_ds[i] for i in range(0, len(train_ds), max(1, len(train_ds) // 8))])

    def loss(drift: tuple[float, float] | None, step: int = 0) -> float:
        with torch.no_grad():
            augmented = extrinsic_drift_batch(policy, batch, drift, drift_rng(0, 0, step))
            return float(policy.compute_loss(augmented, torch.Generator().manual_seed(7)))

    plain, drifted = loss(None), loss((5.0, 3.0))
    assert loss((5.0, 3.0)) == drifted  # seeded by (seed, process, step): a resumed run repeats it
    if encoder == "vanilla":  # projects nothing: unaffected
        assert drifted == plain
    else:
        assert drifted != plain and loss((5.0, 3.0), step=1) != drifted


def test_train_passes_the_extrinsic_drift_option_to_every_step(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import geoprop_fk.training.loop as loop

    seen: list[tuple[tuple[float, float] | None, tuple[int, ...]]] = []
    real = loop.extrinsic_drift_batch

    def spy(policy: DiffusionPolicy, batch: dict, drift: tuple[float, float] | None, rng: np.random.Generator) -> dict:
        out = real(policy, batch, drift, rng)
        seen.append((drift, tuple(out["T_cam_world"].shape)))
        return out

    monkeypatch.setattr(loop, "extrinsic_drift_batch", spy)
    result = train(train_config(dataset, tmp_path, steps=2, val_episodes=0, extrinsic_drift_cm_deg=(2.5, 1.5)))
    batch_size = train_config(dataset, tmp_path).batch_size
    assert result.finished and seen == [((2.5, 1.5), (batch_size, 4, 4))] * 2
    assert "extrinsic_drift_cm_deg" in (tmp_path / "train_config.yaml").read_text()
    with pytest.raises(GeoPropError, match="extrinsic_drift_cm_deg"):
        train_config(dataset, tmp_path, extrinsic_drift_cm_deg=(-1.0, 0.0))


def test_resume_compares_what_a_run_computes_not_where_it_is_spelled(tmp_path: Path) -> None:
    """The run folder's location is left out, the dataset compared as a file, and a nested
    config's change named by its dotted key (not both whole configs)."""
    from geoprop_fk.training.loop import resume_mismatches

    saved = {"out": "rp_run", "dataset": "outputs/demos.zarr", "steps": 4, "policy": {"encoder": "geoprop", "d": 1}}
    moved = {**saved, "out": str(tmp_path / "elsewhere"), "dataset": "./outputs/demos.zarr"}
    assert resume_mismatches(saved, moved) == []
    changed = {**saved, "dataset": "outputs/other.zarr", "policy": {"encoder": "vanilla", "d": 1}}
    assert resume_mismatches(saved, changed) == [
        "dataset: 'outputs/demos.zarr' -> 'outputs/other.zarr'",
        "policy.encoder: 'geoprop' -> 'vanilla'",
    ]


def test_ctrl_c_stops_after_the_step_with_a_checkpoint_that_resume_continues(dataset: Path, tmp_path: Path) -> None:
    """SIGINT to `geoprop-fk train`: the run stops after the step it was in, writes the checkpoint
    of that step (not the last periodic one), says how to resume, and --resume finishes it."""
    import signal
    import time

    out = tmp_path / "run"
    argv = [sys.executable, "-m", "geoprop_fk.cli", "train", "--dataset", str(dataset), "--out", str(out)]
    argv += ["--steps", "400", "--batch_size", "4", "--checkpoint_every", "1000", "--log_every", "1"]
    argv += ["--progress", "false", "--precision", "fp32", "--policy.crop_size", f"[{CROP}, {CROP}]"]
    argv += ["--policy.down_dims", "[32, 64]", "--policy.action_horizon", "8", "--policy.n_action_steps", "4"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    metrics = out / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not metrics.is_file() or len(metrics.read_text().splitlines()) < 3):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr[-2000:]
    assert "interrupted; stopping after this step" in stderr and "Traceback" not in stderr
    stopped = torch.load(out / "checkpoints" / "last.pt", map_location="cpu", weights_only=False)["step"]
    assert 3 <= stopped < 400 and f"stopped at step {stopped} (resume with --resume true)" in stdout
    assert [json.loads(line)["step"] for line in metrics.read_text().splitlines()] == list(range(1, stopped + 1))
    more = [*argv, "--resume", "true", "--stop_after_steps", str(stopped + 2)]
    resumed = subprocess.run(more, capture_output=True, text=True, env=env, timeout=120)
    assert resumed.returncode == 0 and f"stopped at step {stopped + 2}" in resumed.stdout, resumed.stderr[-2000:]


def test_settings_the_data_cannot_honour_are_said(dataset: Path, tmp_path: Path) -> None:
    """More validation episodes than the dataset spares, and a batch larger than the training
    windows, warn instead of passing silently."""
    with pytest.warns(UserWarning, match=r"val_episodes=5 but .* has 3 episode\(s\): holding out 2"):
        build_policy(train_config(dataset, tmp_path / "a", val_episodes=5))
    with pytest.warns(UserWarning, match="is more than the .* training windows: every batch repeats windows"):
        train(train_config(dataset, tmp_path / "b", steps=1, batch_size=300, val_episodes=1))


def test_train_help_describes_every_option() -> None:
    """draccus takes a field's help from its comment; a docstring line "name: ..." in the class
    matched as the field's definition and hid it, so --dataset, --out, --seed ... had none."""
    from draccus.argparsing import ArgumentParser

    from geoprop_fk.training.config import TrainConfig

    actions = ArgumentParser(config_class=TrainConfig).parser._actions
    bare = [a.option_strings[0] for a in actions if a.option_strings and not (a.help or "").strip()]
    assert not bare, bare
