"""The control loop's queues: the observation window a policy reads and the actions it executes.

- :class:`ObservationHistory`: the last frames of one env as a dataset window (what
  :meth:`DiffusionPolicy.predict_action` takes, batched with :func:`stack_windows`).
- :class:`ActionQueue`: the executed part of the last sampled chunk, one action per control step;
  a new chunk is due when it is empty. :meth:`DiffusionPolicy.select_action` and the evaluation
  rollout (one queue per env worker) both use it; the LeRobot plugin keeps LeRobot's own queues,
  as LeRobot's ``select_action`` contract asks.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from ..data.layout import observation_record
from ..exceptions import GeoPropError


class ObservationHistory:
    """The last ``length`` frames of one env, as a dataset window (padded by repeating the first).

    ``push(obs)`` adds an env observation; ``window()`` returns {key: (length, ...)} plus
    ``valid`` (length,) bool, the format :meth:`DiffusionPolicy.predict_action` takes (batch it
    with :func:`stack_windows`).
    """

    def __init__(self, length: int, keys: list[str]) -> None:
        self.length, self.keys = length, list(keys)
        self.frames: deque[dict[str, np.ndarray]] = deque(maxlen=length)

    def reset(self) -> None:
        self.frames.clear()

    def push(self, obs: Mapping[str, Any]) -> None:
        record = observation_record(obs)
        missing = [k for k in self.keys if k not in record]
        if missing:
            raise GeoPropError(f"the observation lacks {missing} (it has {sorted(record)})")
        self.frames.append({k: record[k] for k in self.keys})

    def window(self) -> dict[str, np.ndarray]:
        if not self.frames:
            raise GeoPropError("no observation yet: push one first (after env.reset)")
        pad = self.length - len(self.frames)
        frames = [self.frames[0]] * pad + list(self.frames)
        out = {k: np.stack([f[k] for f in frames]) for k in self.keys}
        out["valid"] = np.arange(self.length) >= pad
        return out


def stack_windows(windows: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """A list of :meth:`ObservationHistory.window` results -> one batch of tensors."""
    return {k: torch.as_tensor(np.stack([w[k] for w in windows])) for k in windows[0]}


class ActionQueue:
    """The actions still to execute from the last chunk, oldest first.

    ``refill(executed)`` takes one sample's executed actions (n_action_steps, action_dim) (a row
    of :meth:`DiffusionPolicy.executed_actions`), only when the queue is empty; ``pop()`` returns
    the next (action_dim,) action; ``clear()`` at every env reset.
    """

    def __init__(self) -> None:
        self._actions: deque[np.ndarray] = deque()

    def __len__(self) -> int:
        return len(self._actions)

    @property
    def empty(self) -> bool:
        """Whether a new chunk is due."""
        return not self._actions

    def refill(self, executed: np.ndarray) -> None:
        if self._actions:
            raise GeoPropError(f"refill with {len(self._actions)} actions of the last chunk still queued")
        executed = np.asarray(executed)
        if executed.ndim != 2 or not len(executed):
            raise GeoPropError(f"executed actions must be (n_action_steps >= 1, action_dim), got {executed.shape}")
        self._actions.extend(executed)

    def pop(self) -> np.ndarray:
        if not self._actions:
            raise GeoPropError("no action queued: refill from a new chunk first")
        return self._actions.popleft()

    def clear(self) -> None:
        self._actions.clear()
