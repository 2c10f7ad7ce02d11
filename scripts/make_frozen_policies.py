"""Write the frozen policies of ``tests/test_frozen_policies.py``: small saved policies of every kind,
a fixed observation stream and the actions each policy gave on it when they were made.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 .venv/bin/python scripts/make_frozen_policies.py
    ... scripts/make_frozen_policies.py --only geoprop_front_wrist   # add one new kind, keep the rest

A refactor of the policy code must keep what users saved before it: every folder here has to load
with the code of the day and give the recorded actions. Run this only to add a new kind of policy,
never to make a failing comparison pass (that would hide the change the test exists to catch).

What is written under ``tests/data/frozen_policies/`` (about 5 MB in all):

- ``native/<name>/``: ``DiffusionPolicy.save_pretrained`` folders trained a few steps on two
  simulator demos: every encoder in joint mode on the tabletop (press_button, Panda, 48 px), and
  GeoProp in cartesian mode on MetaWorld (sweep-into, ``tcp_pos``, sample prediction), and GeoProp
  on the front and the wrist camera (``geoprop_front_wrist``; demos and stream with the wrist camera);
- ``lerobot/geoprop/``: the ``pretrained_model`` folder of a 3-step ``lerobot-train`` run of the
  ``geoprop_diffusion`` plugin (weights, config, camera, LeRobot's processors);
- ``<folder>/expected.safetensors``: the observation stream (``obs.<t>.<key>``), the initial
  noise of the chunk (``noise``), the chunk ``predict_action`` / ``predict_window_chunk`` gave on
  the window of the last frames with that noise (``chunk``) and the actions ``select_action``
  gave over the stream after ``torch.manual_seed(0)`` (``actions``; the plugin's with ``noise``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "tests" / "data" / "frozen_policies"
STEPS = 8  # control steps of the stored observation stream (two chunks of 4 actions)
SIZE, CROP = 48, 40


def tiny_policy(**overrides: object):
    from geoprop_fk.policy import PolicyConfig

    settings: dict[str, object] = {
        "camera": "front",
        "crop_size": (CROP, CROP),
        "backbone_width": 4,
        "d_model": 16,
        "spatial_softmax_keypoints": 8,
        "down_dims": (8, 16),
        "diffusion_step_embed_dim": 16,
        "action_horizon": 8,
        "n_action_steps": 4,
        "num_inference_steps": 3,
    }
    return PolicyConfig(**{**settings, **overrides})


def env_stream(kind: str, task: str, seed: int, wrist_camera: bool = False) -> list[dict]:
    """``STEPS`` env observations of one episode under small random actions (the env's own format)."""
    from geoprop_fk.sim.collect import make_env

    env = make_env(kind, task, image_size=(SIZE, SIZE), wrist_camera=wrist_camera)
    try:
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        stream = [obs]
        for _ in range(STEPS - 1):
            low, high = env.action_space.low, env.action_space.high
            centre = obs["qpos"][: low.shape[0]] if kind == "tabletop" else np.zeros_like(low)
            action = np.clip(centre + 0.05 * (high - low) * rng.uniform(-1, 1, low.shape), low, high)
            obs, *_ = env.step(action.astype(np.float32))
            stream.append(obs)
        return stream
    finally:
        env.close()


def flat_stream(stream: list[dict]) -> dict[str, torch.Tensor]:
    out: dict[str, torch.Tensor] = {}
    for t, obs in enumerate(stream):
        for name, image in obs["images"].items():
            out[f"obs.{t}.images.{name}"] = torch.as_tensor(np.ascontiguousarray(image))
        for key, value in obs.items():
            if key != "images":
                out[f"obs.{t}.{key}"] = torch.as_tensor(np.asarray(value))
    return out


def native(
    name: str, kind: str, task: str, demos: Path, policy_overrides: dict, work: Path, wrist_camera: bool = False
) -> None:
    from geoprop_fk.policy import DiffusionPolicy, stack_windows
    from geoprop_fk.training import TrainConfig, train

    cfg = TrainConfig(
        dataset=str(demos),
        out=str(work / name),
        policy=tiny_policy(**policy_overrides),
        steps=4,
        batch_size=4,
        lr=1e-3,
        val_episodes=0,
        checkpoint_every=4,
        progress=False,
        precision="fp32",
        seed=0,
    )
    folder = OUT / "native" / name
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(train(cfg).policy_dir, folder)
    policy = DiffusionPolicy.from_pretrained(folder).eval()
    stream = env_stream(kind, task, seed=10_000, wrist_camera=wrist_camera)
    history = policy.new_history()
    for obs in stream[-policy.state_frames :]:
        history.push(obs)
    shape = (1, policy.config.action_horizon, policy.config.action_dim)
    noise = torch.randn(shape, generator=torch.Generator().manual_seed(1))
    chunk = policy.predict_action(stack_windows([history.window()]), noise=noise)
    policy.reset()
    torch.manual_seed(0)
    actions = torch.as_tensor(np.stack([policy.select_action(obs) for obs in stream]))
    tensors = {**flat_stream(stream), "noise": noise, "chunk": chunk, "actions": actions}
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(folder / "expected.safetensors"))
    print(f"native/{name}: chunk {tuple(chunk.shape)}, {len(stream)} actions", flush=True)


def lerobot(demos: Path, work: Path) -> None:
    """3 steps of lerobot-train with the plugin on the demos (as a LeRobotDataset); the stream is
    the dataset's own frames (LeRobot's observation format)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from geoprop_fk.data.lerobot_format import video_backend, write_lerobot_dataset
    from lerobot_policy_geoprop import GeopropDiffusionPolicy

    repo_id = "local/geoprop_frozen"
    root = work / "lerobot"
    write_lerobot_dataset(demos, root, repo_id=repo_id)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "HF_LEROBOT_HOME": str(work / "home")}
    run_dir = work / "lerobot_run"
    cmd = [str(Path(sys.executable).with_name("lerobot-train")), "--policy.type=geoprop_diffusion"]
    cmd += ["--policy.robot=panda", "--policy.camera=front", "--policy.down_dims=[8, 16]", "--policy.backbone_width=4"]
    cmd += ["--policy.horizon=8", "--policy.n_action_steps=4", "--policy.num_inference_steps=2"]
    cmd += ["--policy.noise_scheduler_type=DDIM", "--policy.crop_shape=[40, 40]", "--policy.d_model=16"]
    cmd += ["--policy.diffusion_step_embed_dim=16", "--policy.device=cpu", "--policy.push_to_hub=false"]
    cmd += [f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", f"--dataset.video_backend={video_backend()}"]
    cmd += ["--steps=3", "--batch_size=4", "--num_workers=0", "--save_freq=3", "--log_freq=1", "--eval_freq=0"]
    cmd += ["--wandb.enable=false", f"--output_dir={run_dir}", "--seed=0"]
    subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, timeout=900)
    folder = OUT / "lerobot" / "geoprop"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(run_dir / "checkpoints" / "000003" / "pretrained_model", folder)
    policy = GeopropDiffusionPolicy.from_pretrained(folder).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    dataset = LeRobotDataset(repo_id, root=root, video_backend=video_backend())
    keys = ["observation.state", *(k for k in dataset[0] if k.startswith("observation.images."))]
    stream = [{k: dataset[i][k] for k in keys} for i in range(STEPS)]
    shape = (1, policy.config.horizon, policy.config.action_feature.shape[0])
    noise = torch.randn(shape, generator=torch.Generator().manual_seed(1))
    policy.reset()
    actions = torch.cat(
        [post(policy.select_action(pre({k: v[None] for k, v in obs.items()}), noise=noise)) for obs in stream]
    )
    tensors = {f"obs.{t}.{k}": v for t, obs in enumerate(stream) for k, v in obs.items()}
    tensors.update(noise=noise, actions=actions)
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(folder / "expected.safetensors"))
    print(f"lerobot/geoprop: {len(stream)} actions", flush=True)


def main(argv: list[str] | None = None) -> int:
    from geoprop_fk.nn import ENCODERS
    from geoprop_fk.sim.collect import collect_demos

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", nargs="+", default=None, help="make only these (a new kind); keep the others")
    only = parser.parse_args(argv).only

    def wanted(name: str) -> bool:
        return only is None or name in only

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="frozen_") as tmp:
        work = Path(tmp)
        tabletop = collect_demos(
            "tabletop", "press_button", 2, work / "tabletop.zarr", image_size=(SIZE, SIZE), progress=False
        ).path
        for encoder in ENCODERS:
            if wanted(encoder):
                native(encoder, "tabletop", "press_button", tabletop, {"encoder": encoder}, work)
        if wanted("geoprop_front_wrist"):
            with_wrist = collect_demos(
                "tabletop", "press_button", 2, work / "wrist.zarr", (SIZE, SIZE), progress=False, wrist_camera=True
            ).path
            two = {"encoder": "geoprop", "camera": None, "cameras": ("front", "wrist")}
            native("geoprop_front_wrist", "tabletop", "press_button", with_wrist, two, work, wrist_camera=True)
        if wanted("geoprop_cartesian_metaworld"):
            metaworld = collect_demos(
                "metaworld", "sweep-into", 2, work / "metaworld.zarr", image_size=(SIZE, SIZE), progress=False
            ).path
            cartesian = {
                "encoder": "geoprop",
                "camera": "corner",
                "state_mode": "cartesian",
                "ee_position_key": "tcp_pos",
                "prediction_type": "sample",
                "sampling_stride": 4,
                "lookahead_steps": 8,
                "history_stride": 2,
            }
            native("geoprop_cartesian_metaworld", "metaworld", "sweep-into", metaworld, cartesian, work)
        if wanted("lerobot"):
            lerobot(tabletop, work)
    manifest = {
        "made_with": "scripts/make_frozen_policies.py",
        "policies": sorted(str(p.parent.relative_to(OUT)) for p in OUT.rglob("expected.safetensors")),
    }
    (OUT / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
