"""Demonstration datasets: zarr stores (Diffusion Policy layout) and training windows."""

from .dataset import DemoWindowDataset, normaliser_stats
from .store import FORMAT, DatasetError, EpisodeStore, EpisodeWriter

__all__ = ["FORMAT", "DatasetError", "DemoWindowDataset", "EpisodeStore", "EpisodeWriter", "normaliser_stats"]
