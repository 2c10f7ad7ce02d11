"""Training Diffusion Policies on demonstration datasets (``geoprop-fk train``)."""

from .config import TrainConfig
from .loop import TrainResult, build_policy, train

__all__ = ["TrainConfig", "TrainResult", "build_policy", "train"]
