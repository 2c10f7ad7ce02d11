"""Training windows from a demonstration store, as Diffusion Policy samples them.

Sample ``i`` is a time step t (the newest observation frame) of some episode, with To =
``obs_horizon``, Ta = ``action_horizon`` and Th = ``state_frames``:

- images: frames t-To+1 .. t, (To, H_img, W_img, 3) uint8;
- low-dimensional keys (joint states, EE positions): frames t-To-H+2 .. t, (To + H - 1, ...)
  oldest -> newest (the extra frames feed GeoProp's look-ahead fit, H = 4 per observation frame);
- actions: frames t-To+1 .. t-To+Ta (Diffusion Policy's alignment: the action window starts with
  the oldest observation frame), (Ta, action_dim);
- ``valid`` (To + H - 1,) bool marks the real (non-padded) low-dimensional frames.

Frames before the episode's start repeat its first frame (first action); frames after its end
repeat its last frame (last action). Normalisation statistics (min, max, mean, std) of actions and
low-dimensional keys are computed over the selected episodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from .layout import camera_of_image_key
from .store import DatasetError


def normaliser_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    flat = x.reshape(len(x), -1).astype(np.float64)
    return {"min": flat.min(0), "max": flat.max(0), "mean": flat.mean(0), "std": flat.std(0)}


class DemoWindowDataset(Dataset):
    """Windows of ``obs_horizon`` observations and ``action_horizon`` actions.

    Args:
        path: a dataset written by ``geoprop-fk collect`` (a zarr store, verified and limit-checked
            on open), a local LeRobotDataset folder, or an already open source
            (:func:`~geoprop_fk.data.lerobot_format.open_episode_source`).
        obs_horizon: To, observation frames per sample.
        action_horizon: Ta, actions per sample.
        obs_keys: data keys returned per observation frame (images are uint8 (To, H, W, 3)).
        action_key: the action key.
        state_frames: Th >= To, the low-dimensional frames per sample ending at the newest
            observation (a policy's ``state_frames``: GeoProp's look-ahead fits more frames than
            To); None: To.
        episode_indices: episode numbers to use (e.g. a train/validation split); all by default.

    Attributes:
        episodes: the episode numbers used, in sample order.
    """

    def __init__(
        self,
        path: str | Path | Any,
        obs_horizon: int = 2,
        action_horizon: int = 16,
        obs_keys: Sequence[str] | None = None,
        action_key: str = "action",
        state_frames: int | None = None,
        episode_indices: Sequence[int] | None = None,
    ) -> None:
        state_frames = obs_horizon if state_frames is None else state_frames
        if obs_horizon < 1 or action_horizon < 1 or state_frames < obs_horizon:
            raise DatasetError(
                f"horizons must be >= 1 and state_frames >= obs_horizon, got obs_horizon={obs_horizon}, "
                f"action_horizon={action_horizon}, state_frames={state_frames}"
            )
        self.state_frames = state_frames
        from .lerobot_format import open_episode_source

        self.store = open_episode_source(path)
        self.obs_horizon, self.action_horizon = obs_horizon, action_horizon
        self.obs_keys = list(obs_keys) if obs_keys is not None else [k for k in self.store.keys if k != action_key]
        self.action_key = action_key
        self.data = {k: self.store.array(k) for k in [*self.obs_keys, action_key]}  # read once, in memory
        n_episodes = self.store.n_episodes
        self.episodes = list(range(n_episodes)) if episode_indices is None else [int(e) for e in episode_indices]
        bad = [e for e in self.episodes if not 0 <= e < n_episodes]
        if bad or not self.episodes or len(set(self.episodes)) != len(self.episodes):
            raise DatasetError(
                f"episode_indices must be distinct episode numbers in 0..{n_episodes - 1}, got {list(episode_indices or [])}"
            )
        slices = self.store.episode_slices()
        self.index: list[tuple[int, int, int, int]] = []  # (global step, episode start, end, episode)
        for e in self.episodes:
            sl = slices[e]
            self.index.extend((t, sl.start, sl.stop, e) for t in range(sl.start, sl.stop))
        rows = np.concatenate([np.arange(slices[e].start, slices[e].stop) for e in self.episodes])
        self.stats = {
            k: normaliser_stats(v[rows])
            for k, v in self.data.items()
            if not k.startswith("img") and v.dtype != np.uint8
        }

    def __len__(self) -> int:
        return len(self.index)

    def episode_of(self, i: int) -> int:
        """Episode number of sample ``i``."""
        return self.index[i][3]

    def indices(self, i: int) -> dict[str, np.ndarray]:
        """Global frame indices of sample ``i``: ``state`` (Th,), ``image`` (To,),
        ``action`` (Ta,), after padding at the episode's edges."""
        t, start, end, _ = self.index[i]
        state_t = np.arange(t - self.state_frames + 1, t + 1)
        first_obs = t - self.obs_horizon + 1
        action_t = np.arange(first_obs, first_obs + self.action_horizon)
        return {
            "state": np.clip(state_t, start, end - 1),
            "image": np.clip(state_t[-self.obs_horizon :], start, end - 1),
            "action": np.clip(action_t, start, end - 1),
            "valid": state_t >= start,
        }

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        idx = self.indices(i)
        sample = {}
        for k in self.obs_keys:
            sample[k] = torch.as_tensor(self.data[k][idx["image"] if self.is_image_key(k) else idx["state"]])
        sample[self.action_key] = torch.as_tensor(self.data[self.action_key][idx["action"]])
        sample["valid"] = torch.as_tensor(idx["valid"])
        return sample

    def action_offsets(self, state_key: str = "qpos") -> np.ndarray:
        """Every sample's actions minus its newest state frame: (N * Ta, action_dim).

        The values a policy with relative actions learns; their statistics normalise them.
        """
        actions, states = self.data[self.action_key], self.data[state_key]
        if actions.shape[1:] != states.shape[1:]:
            raise DatasetError(
                f"{self.store.path}: relative actions need actions shaped like {state_key!r}, "
                f"got {actions.shape[1:]} and {states.shape[1:]}"
            )
        action_rows = np.stack([self.indices(i)["action"] for i in range(len(self))])  # (N, Ta)
        state_rows = np.array([t for t, *_ in self.index])  # the newest frame of each sample
        offsets = actions[action_rows] - states[state_rows][:, None]
        return offsets.reshape(-1, *actions.shape[1:])

    def is_image_key(self, key: str) -> bool:
        """Images get ``obs_horizon`` frames; everything else the longer state window."""
        arr = self.data[key]
        return camera_of_image_key(key) is not None or (arr.dtype == np.uint8 and arr.ndim >= 4)
