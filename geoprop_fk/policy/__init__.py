"""Diffusion Policy around any geoprop-fk encoder: config, observations, actions, UNet, save/load.

The observation (:mod:`.observation`) and action (:mod:`.actions`) pieces are public: the LeRobot
plugin's policy builds its encoder inputs and relative actions with them.
"""

from ..data.layout import image_key, observation_record  # the frame layout the policies take (data/layout.py)
from .actions import NormalisedOffsets, clamp_to_limits, executed_actions
from .config import PolicyConfig
from .control import ActionQueue, ObservationHistory, stack_windows
from .diffusion import DiffusionPolicy
from .observation import (
    PolicyView,
    cartesian_proprio,
    encoder_images_of_views,
    proprio_range,
    state_tail,
)
from .preprocess import ImagePreprocessor, policy_camera
from .unet1d import ConditionalUnet1D

__all__ = [
    "ActionQueue",
    "ConditionalUnet1D",
    "DiffusionPolicy",
    "ImagePreprocessor",
    "NormalisedOffsets",
    "ObservationHistory",
    "PolicyConfig",
    "PolicyView",
    "cartesian_proprio",
    "clamp_to_limits",
    "encoder_images_of_views",
    "executed_actions",
    "image_key",
    "observation_record",
    "policy_camera",
    "proprio_range",
    "stack_windows",
    "state_tail",
]
