"""Pre/post-processors of ``geoprop_diffusion``: LeRobot's diffusion pipelines, with this policy's
normalisation map (state and images IDENTITY, actions MIN_MAX).

The state stays in the dataset's units (the policy maps it by name to radians for FK) and the
images in [0, 1] (the encoder normalises them itself); actions are min-max normalised with the
dataset statistics and un-normalised after sampling, as in LeRobot. Since
``GeopropDiffusionConfig`` is a ``DiffusionConfig``, ``lerobot.policies.factory.make_pre_post_processors``
builds these same pipelines through LeRobot's diffusion factory; this module is the plugin entry
that LeRobot's naming convention (``make_<type>_pre_post_processors`` in ``processor_*.py``) names.
"""

from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors

#: (pre-processor, post-processor) of a ``geoprop_diffusion`` policy from ``(config,
#: dataset_stats=...)``: LeRobot's diffusion pipelines (rename, batch, device, normalise the actions
#: only, un-normalise them, to CPU), under the name LeRobot's plugin convention looks up.
make_geoprop_diffusion_pre_post_processors = make_diffusion_pre_post_processors
