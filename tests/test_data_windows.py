"""Training windows: Diffusion Policy's alignment (actions start at the oldest observation
frame t - To + 1), padding at episode edges, episode selection for train/validation splits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.data import DatasetError, DemoWindowDataset, EpisodeWriter

LENGTHS = (5, 3)  # frames 0..4 and 5..7


@pytest.fixture(scope="module")
def frame_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Every array holds its own global frame index, so a window shows which frames it took."""
    writer = EpisodeWriter(tmp_path_factory.mktemp("windows") / "frames.zarr", {"robot": "none"})
    start = 0
    for n in LENGTHS:
        frames = np.arange(start, start + n, dtype=np.float64)
        writer.add_episode(
            {
                "qpos": np.repeat(frames[:, None], 3, axis=1),
                "action": np.repeat(frames[:, None], 2, axis=1) + 100.0,
                "img_front": np.broadcast_to(frames[:, None, None, None], (n, 4, 4, 3)).astype(np.uint8),
            }
        )
        start += n
    return writer.save()


# (t, state frames, image frames, action frames, valid) for To=2, Ta=4, H=2, worked out by hand:
# state t-To-H+2 .. t, images t-To+1 .. t, actions t-To+1 .. t-To+Ta, clipped to the episode.
EXPECTED = [
    (0, [0, 0, 0], [0, 0], [0, 0, 1, 2], [False, False, True]),
    (1, [0, 0, 1], [0, 1], [0, 1, 2, 3], [False, True, True]),
    (4, [2, 3, 4], [3, 4], [3, 4, 4, 4], [True, True, True]),
    (5, [5, 5, 5], [5, 5], [5, 5, 6, 7], [False, False, True]),
    (7, [5, 6, 7], [6, 7], [6, 7, 7, 7], [True, True, True]),
]


@pytest.mark.parametrize(("t", "state", "image", "action", "valid"), EXPECTED)
def test_window_alignment_at_episode_edges(
    frame_store: Path, t: int, state: list[int], image: list[int], action: list[int], valid: list[bool]
) -> None:
    ds = DemoWindowDataset(frame_store, obs_horizon=2, action_horizon=4, state_frames=3)
    sample = ds[t]
    assert sample["qpos"][:, 0].tolist() == state and sample["qpos"].shape == (3, 3)
    assert sample["img_front"][:, 0, 0, 0].tolist() == image and sample["img_front"].shape == (2, 4, 4, 3)
    assert sample["img_front"].dtype == torch.uint8
    assert (sample["action"][:, 0] - 100).tolist() == action and sample["action"].shape == (4, 2)
    assert sample["valid"].tolist() == valid


def test_first_action_is_the_oldest_observation_frame(frame_store: Path) -> None:
    for to in (1, 2, 3):
        ds = DemoWindowDataset(frame_store, obs_horizon=to, action_horizon=3, state_frames=to)
        for i in range(len(ds)):
            sample = ds[i]
            # The oldest observation frame and the first action are the same frame (both clipped alike).
            assert sample["action"][0, 0] - 100 == sample["qpos"][0, 0]


def test_episode_selection_for_a_split(frame_store: Path) -> None:
    full = DemoWindowDataset(frame_store, obs_horizon=2, action_horizon=4)
    assert full.episodes == [0, 1] and [full.episode_of(i) for i in range(len(full))] == [0] * 5 + [1] * 3
    val = DemoWindowDataset(frame_store, obs_horizon=2, action_horizon=4, episode_indices=[1])
    assert len(val) == LENGTHS[1] and val.episodes == [1] and val.episode_of(0) == 1
    assert val[0]["qpos"][-1, 0] == 5.0  # the first frame of episode 1
    # Statistics come from the selected episodes only (no validation data in training stats).
    assert val.stats["qpos"]["min"][0] == 5.0 and full.stats["qpos"]["min"][0] == 0.0
    for bad in ([2], [], [0, 0], [-1]):
        with pytest.raises(DatasetError, match="episode_indices must be distinct episode numbers in 0..1"):
            DemoWindowDataset(frame_store, episode_indices=bad)
