"""Held-out checks on the data itself: do an evaluation's episodes start from configurations that
no demonstration started from?

A configuration is an episode's initial object/goal positions, ``{name: [x, y, z]}``, as the
envs report it at reset (``info["initial_config"]``), datasets record it
(:attr:`EpisodeStore.episode_configs`) and evaluations keep it
(:attr:`EpisodeResult.initial_config`). Seeds are only labels: MetaWorld once ignored them, and two
different labels then named the same configuration. Comparing the positions catches that.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..exceptions import GeoPropError

#: First evaluation seed: episode i runs seed 10_000 + i, away from the demonstrations' 0, 1, ...
DEFAULT_START_SEED = 10_000
#: Two configurations closer than this (metres, largest coordinate difference) are the same.
SAME_CONFIG_ATOL = 1e-6


def config_vector(config: Mapping[str, Sequence[float]]) -> np.ndarray:
    """The positions of a configuration as one vector, names in sorted order."""
    return np.concatenate([np.asarray(config[k], dtype=np.float64).reshape(-1) for k in sorted(config)])


def shared_configs(
    demo_configs: Sequence[Mapping[str, Sequence[float]] | None],
    eval_configs: Sequence[Mapping[str, Sequence[float]] | None],
    atol: float = SAME_CONFIG_ATOL,
) -> list[tuple[int, int]]:
    """Pairs (demo index, evaluation index) whose configurations are the same within ``atol``.

    Raises:
        GeoPropError: when a configuration is missing on either side (the check cannot be made:
            data collected or evaluated before configurations were recorded), or when the two
            sides name different objects.
    """
    for side, configs in (("demonstration", demo_configs), ("evaluation", eval_configs)):
        missing = [i for i, c in enumerate(configs) if c is None]
        if missing:
            raise GeoPropError(
                f"{len(missing)} {side} episodes (e.g. index {missing[0]}) record no initial configuration; "
                "collect or evaluate them again with this version to check that they are held out"
            )
    if not demo_configs or not eval_configs:
        return []
    names = {tuple(sorted(c)) for c in (*demo_configs, *eval_configs) if c is not None}
    if len(names) != 1:
        raise GeoPropError(f"the episodes name different objects {sorted(names)}: not the same task?")
    demos = np.stack([config_vector(c) for c in demo_configs if c is not None])
    evals = np.stack([config_vector(c) for c in eval_configs if c is not None])
    close = np.abs(demos[:, None, :] - evals[None, :, :]).max(-1) <= atol
    return [(int(d), int(e)) for d, e in zip(*np.nonzero(close), strict=True)]
