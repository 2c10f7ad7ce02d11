"""Training Diffusion Policies on demonstration datasets (``geoprop-fk train``).

Names are imported on first use, so ``geoprop_fk.training.cli`` (and ``geoprop-fk --help``)
does not import torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_NAMES = {"TrainConfig": "config", "TrainResult": "loop", "build_policy": "loop", "train": "loop"}

if TYPE_CHECKING:
    from .config import TrainConfig
    from .loop import TrainResult, build_policy, train

__all__ = ["TrainConfig", "TrainResult", "build_policy", "train"]


def __getattr__(name: str) -> Any:
    if name in _NAMES:
        return getattr(importlib.import_module(f".{_NAMES[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
