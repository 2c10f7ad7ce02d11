"""Policies saved before a change load after it and act the same.

``tests/data/frozen_policies/`` holds small saved policies of every kind (native
``save_pretrained`` folders of every encoder, GeoProp in cartesian mode on MetaWorld, and a
``lerobot-train`` checkpoint of the ``geoprop_diffusion`` plugin), each with the observation stream
and the actions it gave when it was made (``scripts/make_frozen_policies.py``). A refactor of the
policy code that changes any of them fails here. Remaking the files to pass hides the change.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

FROZEN = Path(__file__).resolve().parent / "data" / "frozen_policies"
NATIVE = sorted(p.name for p in (FROZEN / "native").iterdir() if p.is_dir())
ATOL = 1e-6


@pytest.fixture(autouse=True)
def one_thread():
    """The files were made at one thread: the summation order of a CPU kernel follows the thread
    count (2 threads move a MetaWorld chunk by 5e-6, past the tolerance)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def stream_of(expected: dict[str, torch.Tensor]) -> list[dict]:
    """``obs.<t>.<key>`` tensors -> the list of observations (``images.<cam>`` nested as the env gives them)."""
    steps: dict[int, dict] = defaultdict(dict)
    for key, value in expected.items():
        if not key.startswith("obs."):
            continue
        _, t, name = key.split(".", 2)
        steps[int(t)][name] = value
    return [steps[t] for t in sorted(steps)]


def env_observation(frame: dict[str, torch.Tensor]) -> dict:
    obs: dict = {"images": {}}
    for name, value in frame.items():
        if name.startswith("images."):
            obs["images"][name.removeprefix("images.")] = value.numpy()
        else:
            obs[name] = value.numpy()
    return obs


def test_every_kind_of_policy_is_frozen() -> None:
    from geoprop_fk.nn import ENCODERS

    manifest = json.loads((FROZEN / "manifest.json").read_text())
    assert set(ENCODERS) <= set(NATIVE) and "geoprop_cartesian_metaworld" in NATIVE
    assert sorted(manifest["policies"]) == sorted([*(f"native/{n}" for n in NATIVE), "lerobot/geoprop"])


@pytest.mark.parametrize("name", NATIVE)
def test_a_native_policy_saved_before_loads_and_gives_the_same_actions(name: str) -> None:
    from geoprop_fk.policy import DiffusionPolicy, stack_windows

    folder = FROZEN / "native" / name
    expected = load_file(str(folder / "expected.safetensors"))
    policy = DiffusionPolicy.from_pretrained(folder).eval()
    stream = [env_observation(f) for f in stream_of(expected)]
    history = policy.new_history()
    for obs in stream[-policy.state_frames :]:
        history.push(obs)
    chunk = policy.predict_action(stack_windows([history.window()]), noise=expected["noise"])
    torch.testing.assert_close(chunk, expected["chunk"], atol=ATOL, rtol=0)
    policy.reset()
    torch.manual_seed(0)
    actions = np.stack([policy.select_action(obs) for obs in stream])
    np.testing.assert_allclose(actions, expected["actions"].numpy(), atol=ATOL, rtol=0)


def test_a_lerobot_train_checkpoint_saved_before_loads_and_gives_the_same_actions() -> None:
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_policy_geoprop import GeopropDiffusionPolicy

    folder = FROZEN / "lerobot" / "geoprop"
    expected = load_file(str(folder / "expected.safetensors"))
    policy = GeopropDiffusionPolicy.from_pretrained(folder).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    policy.reset()
    actions = torch.cat(
        [
            post(policy.select_action(pre({k: v[None] for k, v in obs.items()}), noise=expected["noise"]))
            for obs in stream_of(expected)
        ]
    )
    torch.testing.assert_close(actions, expected["actions"], atol=ATOL, rtol=0)
