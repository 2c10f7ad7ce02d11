"""An episode's seed alone fixes its initial configuration, and held-out is checked on the
configurations themselves (MetaWorld ignored reset seeds, so its 'held-out' episodes once
replayed the demonstrations' configurations)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.evaluation.heldout import shared_configs
from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.sim.metaworld_env import MetaWorldEnv


@pytest.mark.parametrize("task", ["sweep-into", "push-wall", "basketball"])
def test_metaworld_seed_fixes_the_configuration_on_any_instance(task: str) -> None:
    first, second = MetaWorldEnv(task, render_images=False), MetaWorldEnv(task, render_images=False, seed=7)
    try:
        forward = [first.reset(seed=s)[1]["initial_config"] for s in (0, 1, 2, 3)]
        # another instance, another construction seed, the seeds in another order
        backward = [second.reset(seed=s)[1]["initial_config"] for s in (3, 2, 1, 0)][::-1]
        assert forward == backward
        assert first.reset(seed=0)[1]["initial_config"] == forward[0]  # the same seed again: the same episode
        vectors = [np.concatenate(list(c.values())) for c in forward]
        assert all(np.abs(a - b).max() > 1e-3 for i, a in enumerate(vectors) for b in vectors[i + 1 :])
        # the reported configuration is where the objects are
        obs, info = first.reset(seed=12)
        assert np.allclose(info["initial_config"]["object"], first.unwrapped.obj_init_pos[:3], atol=0.05)
        assert np.allclose(info["initial_config"]["goal"], first.unwrapped._target_pos, atol=1e-9)
    finally:
        first.close()
        second.close()


def test_metaworld_seeds_draw_many_distinct_configurations() -> None:
    """MetaWorld's own MT1 sampling had 50 configurations; 200 seeds give 200 here."""
    env = MetaWorldEnv("push-wall", render_images=False)
    try:
        vectors = {
            tuple(np.round(np.concatenate(list(env.reset(seed=s)[1]["initial_config"].values())), 6))
            for s in range(200)
        }
    finally:
        env.close()
    assert len(vectors) == 200


def test_metaworld_reset_refuses_a_bad_seed() -> None:
    env = MetaWorldEnv("push-wall", render_images=False)
    try:
        with pytest.raises(GeoPropError, match="seed must be a non-negative integer or None, got -1"):
            env.reset(seed=-1)
    finally:
        env.close()


def test_shared_configs_finds_equal_positions_and_refuses_unknown_ones() -> None:
    a = {"object": [0.1, 0.6, 0.02], "goal": [0.0, 0.8, 0.02]}
    b = {"object": [0.1, 0.6, 0.02], "goal": [0.0, 0.81, 0.02]}
    assert shared_configs([a, b], [b, a, {"object": [0.0, 0.0, 0.0], "goal": [0.0, 0.0, 0.0]}]) == [(0, 1), (1, 0)]
    assert shared_configs([a], [b]) == []
    with pytest.raises(GeoPropError, match="1 evaluation episodes .* record no initial configuration"):
        shared_configs([a], [None])
    with pytest.raises(GeoPropError, match="different objects"):
        shared_configs([a], [{"puck": [0, 0, 0]}])


def test_metaworld_dataset_and_evaluation_share_no_configuration(tmp_path: Path) -> None:
    """Collected demonstrations record their configurations; an evaluation on the study's seeds
    starts from none of them, and the same episodes come out with one env or two."""
    from geoprop_fk.data import EpisodeStore
    from geoprop_fk.evaluation import evaluate_policy
    from geoprop_fk.policy import DiffusionPolicy, PolicyConfig
    from geoprop_fk.sim.collect import collect_demos

    report = collect_demos("metaworld", "sweep-into", 3, tmp_path / "d.zarr", image_size=(32, 32), progress=False)
    store = EpisodeStore(report.path)
    demo_configs = store.episode_configs
    assert len(demo_configs) == 3 and all(c is not None and set(c) == {"object", "goal"} for c in demo_configs)
    # the recorded configuration is the one the episode's first frame shows
    first = store.array("state")[store.episode_slices()[0].start]
    np.testing.assert_allclose(demo_configs[0]["object"], first[4:7], atol=1e-12)
    env = MetaWorldEnv("sweep-into", image_size=(32, 32), render_images=False)
    camera = env.camera()
    env.close()
    config = PolicyConfig(
        encoder="geoprop",
        state_mode="cartesian",
        camera="corner",
        action_dim=4,
        crop_size=(28, 28),
        backbone_width=16,
        d_model=16,
        down_dims=(16, 32),
        action_horizon=8,
        n_action_steps=4,
        num_inference_steps=2,
    )
    torch.manual_seed(0)
    policy = DiffusionPolicy(config, camera, action_stats={"min": -np.ones(4), "max": np.ones(4)})
    runs = {
        n: evaluate_policy(policy, "metaworld", "sweep-into", 3, seed=10_000, n_envs=n, max_steps=4, progress=False)
        for n in (1, 2)
    }
    one, two = ([(e.seed, e.initial_config, e.steps) for e in runs[n].episodes] for n in (1, 2))
    assert one == two
    # batched inference of two envs rounds differently from one at the float32 level only
    ends = [np.array([e.final_ee_pos for e in runs[n].episodes]) for n in (1, 2)]
    np.testing.assert_allclose(ends[0], ends[1], atol=1e-6)
    eval_configs = [e.initial_config for e in runs[1].episodes]
    assert shared_configs(demo_configs, eval_configs) == []
    # ... while the demonstrations' own seeds give their configurations back
    replay = evaluate_policy(
        policy, "metaworld", "sweep-into", 1, seed=int(store.episode_seeds[0]), n_envs=1, max_steps=1, progress=False
    )
    assert shared_configs(demo_configs, [replay.episodes[0].initial_config]) == [(0, 0)]


def test_tabletop_reset_reports_its_configuration() -> None:
    from geoprop_fk.sim.tabletop import TabletopEnv

    env = TabletopEnv("panda", "push_puck", render_images=False)
    try:
        _, info = env.reset(seed=4)
        assert set(info["initial_config"]) == {"puck", "target"}
        assert info["initial_config"] == env.reset(seed=4)[1]["initial_config"]
        assert info["initial_config"] != env.reset(seed=5)[1]["initial_config"]
    finally:
        env.close()
