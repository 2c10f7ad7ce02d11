"""Demonstration datasets on disk: a zarr store laid out like Diffusion Policy's ReplayBuffer.

Layout::

    <name>.zarr/
      data/<key>          time axis first, all episodes concatenated (e.g. data/img_front
                          (N, H, W, 3) uint8, data/qpos (N, J), data/ee_pos (N, A, 3),
                          data/gripper (N, A), data/action (N, action_dim))
      meta/episode_ends   (E,) int64, exclusive end index of every episode
      .attrs              format, env, task, robot spec name and joint order, image size,
                          camera calibrations {name: Camera.to_dict()}, counts

Writing is atomic: episodes are buffered and the store is written to a temporary folder beside
the target, which is renamed into place only when complete (``attrs["complete"] = True``). An
interrupted collection never leaves a dataset that looks complete.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import GeoPropError

FORMAT = "geoprop-demos/1"


class DatasetError(GeoPropError):
    """A dataset is missing, incomplete, empty or lacks a key."""


class EpisodeWriter:
    """Buffer episodes, then :meth:`save` them atomically."""

    def __init__(self, path: str | Path, attrs: dict[str, Any]) -> None:
        self.path = Path(path)
        self.attrs = dict(attrs)
        self.episodes: list[dict[str, np.ndarray]] = []

    def add_episode(self, steps: dict[str, np.ndarray]) -> None:
        """One episode: key -> array with the time axis first (all keys the same length)."""
        lengths = {k: len(v) for k, v in steps.items()}
        if len(set(lengths.values())) != 1 or not lengths or next(iter(lengths.values())) == 0:
            raise DatasetError(f"an episode needs non-empty arrays of one length per key, got lengths {lengths}")
        if self.episodes and set(steps) != set(self.episodes[0]):
            raise DatasetError(
                f"episode keys {sorted(steps)} differ from the first episode's {sorted(self.episodes[0])}"
            )
        self.episodes.append({k: np.asarray(v) for k, v in steps.items()})

    def save(self) -> Path:
        if not self.episodes:
            raise DatasetError(f"no episodes to write to {self.path}")
        import zarr

        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        try:
            root = zarr.open_group(str(tmp), mode="w")
            data = root.create_group("data")
            for key in self.episodes[0]:
                arr = np.concatenate([ep[key] for ep in self.episodes])
                chunks = (min(len(arr), 256 if arr.ndim <= 2 else 32), *arr.shape[1:])
                data.create_array(key, data=arr, chunks=chunks)
            ends = np.cumsum([len(next(iter(ep.values()))) for ep in self.episodes]).astype(np.int64)
            root.create_group("meta").create_array("episode_ends", data=ends)
            root.attrs.update(
                {
                    **self.attrs,
                    "format": FORMAT,
                    "n_episodes": len(self.episodes),
                    "n_steps": int(ends[-1]),
                    "complete": True,
                }
            )
            old = None
            if self.path.exists():
                old = self.path.with_name(f".{self.path.name}.old-{os.getpid()}")
                os.replace(self.path, old)
            os.replace(tmp, self.path)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        return self.path


class EpisodeStore:
    """Read a dataset written by :class:`EpisodeWriter` (arrays are loaded on demand)."""

    def __init__(self, path: str | Path) -> None:
        import zarr

        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"dataset not found: {self.path}")
        try:
            self.root = zarr.open_group(str(self.path), mode="r")
        except Exception as err:  # zarr raises assorted errors for non-stores
            raise DatasetError(f"{self.path} is not a zarr dataset: {err}") from err
        self.attrs = dict(self.root.attrs)
        if not self.attrs.get("complete"):
            raise DatasetError(f"{self.path} is incomplete (an interrupted collection?): attrs['complete'] is not set")
        for group in ("data", "meta"):
            if group not in self.root:
                raise DatasetError(f"{self.path}: missing group '{group}'")
        if "episode_ends" not in self.root["meta"]:
            raise DatasetError(f"{self.path}: missing key 'meta/episode_ends'")
        self.episode_ends = np.asarray(self.root["meta/episode_ends"][:], dtype=np.int64)
        if len(self.episode_ends) == 0 or self.episode_ends[-1] == 0:
            raise DatasetError(f"{self.path}: the dataset is empty (no episodes)")

    @property
    def keys(self) -> list[str]:
        return sorted(self.root["data"].keys())

    def array(self, key: str) -> np.ndarray:
        """The whole ``data/<key>`` array (N, ...)."""
        if key not in self.root["data"]:
            raise DatasetError(f"{self.path}: missing key 'data/{key}'; keys: {self.keys}")
        return np.asarray(self.root["data"][key][:])

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    def episode_slices(self) -> list[slice]:
        starts = np.r_[0, self.episode_ends[:-1]]
        return [slice(int(s), int(e)) for s, e in zip(starts, self.episode_ends, strict=True)]
