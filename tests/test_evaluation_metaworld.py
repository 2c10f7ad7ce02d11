"""MetaWorld evaluation: the hand orientation in the observations (Sawyer FK) and a Cartesian
policy rolled out end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.sim.metaworld_env import MetaWorldEnv


def test_metaworld_observation_has_the_hand_orientation_of_the_sawyer_fk() -> None:
    env = MetaWorldEnv("pick-place", render_images=False)
    try:
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(0)
        for _ in range(15):
            obs, *_ = env.step(rng.uniform(-1, 1, size=4))
            quat = obs["ee_quat_wxyz"]
            assert quat.shape == (1, 4)
            assert np.linalg.norm(quat) == pytest.approx(1.0, abs=1e-9)
            fk = env.robot.forward(torch.as_tensor(obs["qpos"]))
            expected = fk.quat_wxyz.numpy()
            # q and -q are the same rotation
            assert min(np.abs(quat - expected).max(), np.abs(quat + expected).max()) < 1e-6
            np.testing.assert_allclose(fk.position.numpy(), obs["ee_pos"], atol=1e-6)
    finally:
        env.close()


def test_cartesian_policy_evaluates_in_metaworld(tmp_path: Path) -> None:
    from geoprop_fk.evaluation import evaluate_policy
    from geoprop_fk.policy import DiffusionPolicy, PolicyConfig

    env = MetaWorldEnv("button-press", image_size=(96, 96), render_images=False)
    camera, low, high = env.camera(), env.action_space.low, env.action_space.high
    env.close()
    config = PolicyConfig(
        encoder="geoprop",
        state_mode="cartesian",
        robot=None,
        camera="corner",
        action_dim=4,
        backbone_width=16,
        d_model=32,
        down_dims=(32, 64),
        action_horizon=8,
        n_action_steps=4,
        num_inference_steps=2,
    )
    torch.manual_seed(0)
    policy = DiffusionPolicy(config, camera, action_stats={"min": low, "max": high})
    result = evaluate_policy(
        policy,
        "metaworld",
        "button-press",
        2,
        seed=50,
        n_envs=1,
        max_steps=6,
        progress=False,
        video_path=tmp_path / "v.mp4",
    )
    assert [(e.seed, e.steps) for e in result.episodes] == [(50, 6), (51, 6)]
    assert result.env == "metaworld" and result.max_steps == 6
    assert (tmp_path / "v.mp4").stat().st_size > 1000
    import imageio.v2 as imageio

    frames = imageio.mimread(tmp_path / "v.mp4")
    assert len(frames) == 7 and frames[0].shape == (84 * 4, 84 * 4, 3)  # reset frame + 6 steps


def test_a_cartesian_policy_grounds_the_point_its_config_names(tmp_path: Path) -> None:
    """``ee_position_key='tcp_pos'`` projects MetaWorld's tcp_center (between the fingers) and
    fits the state statistics on it; the default projects the hand body 4-5 cm above it."""
    from geoprop_fk.data import EpisodeStore
    from geoprop_fk.policy import PolicyConfig
    from geoprop_fk.sim.collect import collect_demos
    from geoprop_fk.training import TrainConfig, build_policy

    path = collect_demos("metaworld", "button-press", 2, tmp_path / "d.zarr", image_size=(48, 48), progress=False).path
    store = EpisodeStore(path)
    tcp, hand = store.array("tcp_pos"), store.array("ee_pos")
    gap = np.linalg.norm(tcp - hand, axis=-1)
    assert 0.03 < gap.min() and gap.max() < 0.06
    pixels = {}
    for key in ("ee_pos", "tcp_pos"):
        cfg = TrainConfig(
            dataset=str(path),
            out=str(tmp_path / key),
            policy=PolicyConfig(
                camera="corner",
                crop_size=None,
                backbone_width=16,
                d_model=16,
                down_dims=(16, 32),
                action_horizon=8,
                n_action_steps=4,
                num_inference_steps=2,
                ee_position_key=key,
            ),
            steps=1,
            batch_size=2,
            progress=False,
        )
        policy, train_ds, _ = build_policy(cfg)
        assert key in policy.observation_keys
        batch = torch.utils.data.default_collate([train_ds[i] for i in (0, 5)])
        images, kwargs = policy.encoder_inputs(batch, train=False)
        out = policy.encoder(images, **kwargs)
        expected, _, _ = policy.camera.project(torch.as_tensor(batch[key])[:, -policy.config.obs_horizon :])
        torch.testing.assert_close(out.uv_px, expected.to(out.uv_px), atol=1e-3, rtol=0)
        centre = policy.encoder.proprio_centre[0, :3].numpy()
        data = store.array(key)[: store.episode_slices()[0].stop]  # the training episode (the last is held out)
        np.testing.assert_allclose(centre, (data.min((0, 1)) + data.max((0, 1))) / 2, atol=1e-5)
        pixels[key] = out.uv_px
    assert (pixels["ee_pos"] - pixels["tcp_pos"]).norm(dim=-1).min() > 0.5  # a different point in the image
