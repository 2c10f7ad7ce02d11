"""LeRobot policy plugin: LeRobot's Diffusion Policy with a geoprop-fk observation encoder.

Importing this package registers the policy type ``geoprop_diffusion`` with LeRobot's config
registry (``lerobot-train --policy.type=geoprop_diffusion``); lerobot-train and lerobot-eval
import it themselves through ``register_third_party_plugins`` once the distribution
``lerobot_policy_geoprop`` is installed. geoprop-fk's ``load_policy`` (``geoprop-fk evaluate``)
finds the checkpoints through the loader this distribution registers (``bridge.load_for_geoprop``).
"""

import importlib

from .configuration_geoprop_diffusion import GeopropDiffusionConfig

__all__ = [
    "GeopropDiffusionConfig",
    "GeopropDiffusionPolicy",
    "LeRobotPolicyBridge",
    "load_for_geoprop",
    "make_geoprop_diffusion_pre_post_processors",
]


#: name -> module of what loads on first use (the config alone registers the policy type)
_LAZY = {
    "GeopropDiffusionPolicy": ".modeling_geoprop_diffusion",
    "LeRobotPolicyBridge": ".bridge",
    "load_for_geoprop": ".bridge",
    "make_geoprop_diffusion_pre_post_processors": ".processor_geoprop_diffusion",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
