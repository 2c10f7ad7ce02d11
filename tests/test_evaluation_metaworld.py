"""MetaWorld evaluation: the hand orientation in the observations (Sawyer FK) and a Cartesian
policy rolled out end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("metaworld")

from geoprop_fk.sim.metaworld_env import MetaWorldEnv  # noqa: E402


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
