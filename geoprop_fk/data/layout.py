"""The frame layout that collection writes, training reads and the policies take: one flat dict per
time step, ``img_<camera>`` (H, W, 3) uint8 per camera beside the state keys (``qpos``, ``ee_pos``,
...). An env observation nests its images (``{"images": {camera: HWC}, "qpos": ...}``);
:func:`observation_record` flattens it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

IMAGE_KEY_PREFIX = "img_"


def image_key(camera: str) -> str:
    """The dataset key of a camera's images (``img_<camera>``)."""
    return f"{IMAGE_KEY_PREFIX}{camera}"


def camera_of_image_key(key: str) -> str | None:
    """The camera an image key names (``img_front`` -> ``front``); None for other keys."""
    return key[len(IMAGE_KEY_PREFIX) :] if key.startswith(IMAGE_KEY_PREFIX) else None


def observation_record(obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """An env observation ({"images": {cam: HWC}, "qpos": ..., ...}) as one dataset frame
    ({"img_<cam>": HWC, "qpos": ..., ...})."""
    record = {image_key(n): np.asarray(im) for n, im in obs.get("images", {}).items()}
    record.update({k: np.asarray(v) for k, v in obs.items() if k != "images"})
    return record
