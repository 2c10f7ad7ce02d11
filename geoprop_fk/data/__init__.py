"""Demonstration datasets: zarr stores (Diffusion Policy layout), LeRobotDatasets in and out, and
training windows."""

from .dataset import DemoWindowDataset, normaliser_stats
from .lerobot_format import LeRobotEpisodeSource, open_episode_source, write_lerobot_dataset
from .lerobot_names import StateMappingError, StateNameMap
from .store import FORMAT, DatasetError, EpisodeStore, EpisodeWriter

__all__ = [
    "FORMAT",
    "DatasetError",
    "DemoWindowDataset",
    "EpisodeStore",
    "EpisodeWriter",
    "LeRobotEpisodeSource",
    "StateMappingError",
    "StateNameMap",
    "normaliser_stats",
    "open_episode_source",
    "write_lerobot_dataset",
]
