"""Policy evaluation: rollouts over fixed seeds in parallel envs, success with Wilson intervals,
test-time camera drift, videos (``geoprop-fk evaluate``). Any :class:`EvaluatedPolicy` rolls out;
:func:`load_policy` also reads the folders of packages that register a loader (the LeRobot plugin's
``lerobot-train`` checkpoints), without this package importing them.

Names are imported lazily, so ``geoprop_fk.evaluation.cli`` (and ``geoprop-fk --help``) does not
import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_NAMES = {
    "DEFAULT_START_SEED": "heldout",
    "evaluate_policy": "rollout",
    "DriftSetting": "drift",
    "parse_triple": "drift",
    "EpisodeResult": "result",
    "EvaluationResult": "result",
    "METRICS": "result",
    "wilson_interval": "stats",
    "PairedDifference": "stats",
    "paired_difference": "stats",
    "pooled_difference": "stats",
    "shared_configs": "heldout",
    "EvaluatedPolicy": "evaluated_policy",
    "EvaluatedPolicyConfig": "evaluated_policy",
    "load_policy": "evaluated_policy",
}

__all__ = sorted(_NAMES)


def __getattr__(name: str) -> Any:
    if name in _NAMES:
        return getattr(importlib.import_module(f".{_NAMES[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
