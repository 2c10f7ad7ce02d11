"""Demonstration datasets: zarr stores (Diffusion Policy layout), LeRobotDatasets in and out, and
training windows."""

from .dataset import DemoWindowDataset, normaliser_stats
from .layout import image_key, observation_record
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
    "image_key",
    "normaliser_stats",
    "observation_record",
    "open_episode_source",
    "write_lerobot_dataset",
]
