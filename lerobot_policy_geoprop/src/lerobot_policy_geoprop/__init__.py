"""LeRobot policy plugin: LeRobot's Diffusion Policy with a geoprop-fk observation encoder.

Importing this package registers the policy type ``geoprop_diffusion`` with LeRobot's config
registry (``lerobot-train --policy.type=geoprop_diffusion``); lerobot-train and lerobot-eval
import it themselves through ``register_third_party_plugins`` once the distribution
``lerobot_policy_geoprop`` is installed. geoprop-fk's ``load_policy`` (``geoprop-fk evaluate``)
finds the checkpoints through the loader this distribution registers (``bridge.load_for_geoprop``).
"""

from .configuration_geoprop_diffusion import GeopropDiffusionConfig

__all__ = [
    "GeopropDiffusionConfig",
    "GeopropDiffusionPolicy",
    "LeRobotPolicyBridge",
    "load_for_geoprop",
    "make_geoprop_diffusion_pre_post_processors",
]


def __getattr__(name: str):  # the policy and processors load on first use (the config is enough to register)
    if name == "GeopropDiffusionPolicy":
        from .modeling_geoprop_diffusion import GeopropDiffusionPolicy

        return GeopropDiffusionPolicy
    if name in ("LeRobotPolicyBridge", "load_for_geoprop"):
        from . import bridge

        return getattr(bridge, name)
    if name == "make_geoprop_diffusion_pre_post_processors":
        from .processor_geoprop_diffusion import make_geoprop_diffusion_pre_post_processors

        return make_geoprop_diffusion_pre_post_processors
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
