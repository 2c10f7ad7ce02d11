"""Diffusion Policy around any geoprop-fk encoder: config, preprocessing, UNet, save/load."""

from ..data.layout import image_key, observation_record  # the frame layout the policies take (data/layout.py)
from .config import PolicyConfig
from .control import ActionQueue, ObservationHistory, stack_windows
from .diffusion import DiffusionPolicy
from .preprocess import ImagePreprocessor, policy_camera
from .unet1d import ConditionalUnet1D

__all__ = [
    "ActionQueue",
    "ConditionalUnet1D",
    "DiffusionPolicy",
    "ImagePreprocessor",
    "ObservationHistory",
    "PolicyConfig",
    "image_key",
    "observation_record",
    "policy_camera",
    "stack_windows",
]
