"""Training windows from a demonstration store, as Diffusion Policy samples them.

Sample ``i`` is a time step t of some episode: images of frames t-To+1 .. t, low-dimensional
keys (joint states, EE positions) of frames t-To-H+2 .. t with H = ``state_history`` (the extra
frames feed GeoProp's look-ahead fit, which uses H = 4 per observation frame), all padded by
repeating the episode's first frame, and actions t .. t+Ta-1 (padded by repeating the last
action). ``valid`` (To + H - 1,) marks the real (non-padded) low-dimensional frames. Normalisation statistics (min, max, mean, std) of actions and low-dimensional keys.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from .store import DatasetError, EpisodeStore


def normaliser_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    flat = x.reshape(len(x), -1).astype(np.float64)
    return {"min": flat.min(0), "max": flat.max(0), "mean": flat.mean(0), "std": flat.std(0)}


class DemoWindowDataset(Dataset):
    """Windows of ``obs_horizon`` observations and ``action_horizon`` actions.

    Args:
        path: a dataset written by ``geoprop-fk collect``.
        obs_keys: data keys returned per observation frame (images are uint8 (To, H, W, 3)).
        action_key: the action key.
    """

    def __init__(
        self,
        path: str | Path,
        obs_horizon: int = 2,
        action_horizon: int = 16,
        obs_keys: Sequence[str] | None = None,
        action_key: str = "action",
        state_history: int = 4,
    ) -> None:
        if obs_horizon < 1 or action_horizon < 1 or state_history < 1:
            raise DatasetError(
                f"horizons must be >= 1, got obs_horizon={obs_horizon}, action_horizon={action_horizon}, state_history={state_history}"
            )
        self.state_history = state_history
        self.store = EpisodeStore(path)
        self.obs_horizon, self.action_horizon = obs_horizon, action_horizon
        self.obs_keys = list(obs_keys) if obs_keys is not None else [k for k in self.store.keys if k != action_key]
        self.action_key = action_key
        self.data = {k: self.store.array(k) for k in [*self.obs_keys, action_key]}
        self.index = []  # (global step, episode start, episode end)
        for sl in self.store.episode_slices():
            self.index.extend((t, sl.start, sl.stop) for t in range(sl.start, sl.stop))
        self.stats = {
            k: normaliser_stats(v) for k, v in self.data.items() if not k.startswith("img") and v.dtype != np.uint8
        }

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        t, start, end = self.index[i]
        state_t = np.arange(t - self.obs_horizon - self.state_history + 2, t + 1)
        state_idx = np.clip(state_t, start, end - 1)
        act_idx = np.clip(np.arange(t, t + self.action_horizon), start, end - 1)
        sample = {}
        for k in self.obs_keys:
            idx = state_idx[-self.obs_horizon :] if self.is_image_key(k) else state_idx
            sample[k] = torch.as_tensor(self.data[k][idx])
        sample[self.action_key] = torch.as_tensor(self.data[self.action_key][act_idx])
        sample["valid"] = torch.as_tensor(state_t >= start)
        return sample

    def is_image_key(self, key: str) -> bool:
        """Images get ``obs_horizon`` frames; everything else the longer state window."""
        arr = self.data[key]
        return key.startswith("img") or (arr.dtype == np.uint8 and arr.ndim >= 4)
