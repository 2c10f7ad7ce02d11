"""Pre/post-processors of ``geoprop_diffusion``: LeRobot's diffusion pipelines, with this policy's
normalisation map (state and images IDENTITY, actions MIN_MAX).

The state stays in the dataset's units (the policy maps it by name to radians for FK) and the
images in [0, 1] (the encoder normalises them itself); actions are min-max normalised with the
dataset statistics and un-normalised after sampling, as in LeRobot. Since
``GeopropDiffusionConfig`` is a ``DiffusionConfig``, ``lerobot.policies.factory.make_pre_post_processors``
builds these same pipelines through LeRobot's diffusion factory; this module is the plugin entry
that LeRobot's naming convention (``make_<type>_pre_post_processors`` in ``processor_*.py``) names.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors
from lerobot.processor import PolicyAction, PolicyProcessorPipeline

from .configuration_geoprop_diffusion import GeopropDiffusionConfig


def make_geoprop_diffusion_pre_post_processors(
    config: GeopropDiffusionConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """(pre-processor, post-processor) of a ``geoprop_diffusion`` policy.

    Args:
        config: the policy config (features and ``normalization_mapping`` set).
        dataset_stats: LeRobot's dataset statistics (``dataset.meta.stats``).

    Returns:
        LeRobot's diffusion pipelines: rename, batch, device, normalise (actions only) / un-normalise
        actions, to CPU.
    """
    return make_diffusion_pre_post_processors(config, dataset_stats=dataset_stats)
