"""What a policy does with its actions, shared by the native policy and the LeRobot plugin.

- :func:`executed_actions`: the part of a predicted chunk that a control loop executes.
- :func:`clamp_to_limits`: targets summed from offsets can pass the joint limits; they are clamped.
- Relative actions, in the two action spaces the policies see. The native
  :class:`~geoprop_fk.policy.DiffusionPolicy` takes actions in the dataset's units and learns
  ``a - q_t`` min-max normalised with the statistics of those offsets (its own buffers).
  LeRobot's processors normalise absolute actions before the plugin's policy sees them, so there
  :class:`NormalisedOffsets` takes the offsets in that normalised space.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn


def executed_actions(chunk: Tensor, obs_horizon: int, n_action_steps: int) -> Tensor:
    """The actions (B, n_action_steps, A) of a chunk (B, Ta, A) that a control loop executes,
    starting at the current step (index To - 1 of the chunk: Diffusion Policy's alignment)."""
    start = obs_horizon - 1
    return chunk[:, start : start + n_action_steps]


def clamp_to_limits(actions: Tensor, low: Tensor, high: Tensor) -> Tensor:
    """Actions (..., A) clamped to [low, high] (A,) per dimension (infinite bounds: no limit)."""
    return torch.clamp(actions, low.to(actions.device), high.to(actions.device))


class NormalisedOffsets(nn.Module):
    """Action chunks as offsets from the newest state, inside a min-max normalised action space.

    With n(x) = 2 (x - min) / (max - min) - 1 the normalisation of the absolute actions (LeRobot's
    processor, from the dataset's action statistics), the model's target is (n(a) - n(s_t)) / scale:
    the offset of each action from the newest state in normalised units, divided by the largest
    such offset in the dataset (per dimension) so that it spans about [-1, 1]. Dimensions whose
    actions never change keep their absolute value. Sampled offsets are added back and clamped to
    the joint limits (:meth:`set_limits`).

    Args:
        action_dim: A.
    """

    def __init__(self, action_dim: int) -> None:
        super().__init__()
        self.register_buffer("action_min", torch.zeros(action_dim))
        self.register_buffer("action_max", torch.ones(action_dim))
        self.register_buffer("offset_scale", torch.ones(action_dim))
        self.register_buffer("limit_low", torch.full((action_dim,), -torch.inf))
        self.register_buffer("limit_high", torch.full((action_dim,), torch.inf))

    def normalised(self, x: Tensor) -> Tensor:
        """Absolute values (..., A) in dataset units -> n(x); constant dimensions give 0."""
        span = self.action_max - self.action_min
        moving = span > 0
        n = 2 * (x - self.action_min) / torch.where(moving, span, 1.0) - 1
        return torch.where(moving, n, torch.zeros_like(n))  # constant dimensions: no reference

    @torch.no_grad()
    def fit(
        self,
        states: np.ndarray,
        actions: np.ndarray,
        episode_index: np.ndarray,
        action_deltas: Sequence[int],
        action_min: np.ndarray,
        action_max: np.ndarray,
    ) -> None:
        """Set the statistics from a dataset's frames.

        Args:
            states, actions: (N, A) every frame's state and action in dataset units, stored by episode.
            episode_index: (N,) each frame's episode.
            action_deltas: the chunk's frame offsets from the newest observation (past an
                episode's ends the frame is clamped to the episode, as LeRobot pads).
            action_min, action_max: (A,) the action statistics of the normalisation.
        """
        low = torch.as_tensor(np.asarray(action_min, dtype=np.float32)).reshape(-1)
        high = torch.as_tensor(np.asarray(action_max, dtype=np.float32)).reshape(-1)
        self.action_min.copy_(low)
        self.action_max.copy_(high)
        state = self.normalised(torch.from_numpy(np.asarray(states, dtype=np.float32)))
        action = self.normalised(torch.from_numpy(np.asarray(actions, dtype=np.float32)))
        episode = torch.from_numpy(np.asarray(episode_index, dtype=np.int64))
        frames = torch.arange(len(episode))
        first = torch.searchsorted(episode, episode, side="left")
        last = torch.searchsorted(episode, episode, side="right") - 1
        largest = torch.zeros_like(self.offset_scale)
        for k in action_deltas:
            rows = torch.minimum(torch.maximum(frames + k, first), last)
            largest = torch.maximum(largest, (action[rows] - state).abs().amax(0))
        # constant dimensions keep their absolute value (normalised to -1): scale 1
        self.offset_scale.copy_(torch.where(high > low, largest.clamp_min(1e-3), 1.0))

    @torch.no_grad()
    def set_limits(self, limits: Tensor) -> None:
        """Joint limits (2, A) in dataset units (either order per dimension) -> the clamp's bounds."""
        span = self.action_max - self.action_min
        ends = 2 * (limits.float() - self.action_min) / torch.where(span > 0, span, 1.0) - 1
        self.limit_low.copy_(ends.amin(0))
        self.limit_high.copy_(ends.amax(0))

    def to_offsets(self, actions: Tensor, state: Tensor) -> Tensor:
        """Normalised absolute actions (B, T, A), newest state (B, S) in dataset units -> targets."""
        return (actions - self.normalised(state)[:, None]) / self.offset_scale

    def from_offsets(self, offsets: Tensor, state: Tensor) -> Tensor:
        """Model outputs (B, T, A) -> normalised absolute actions, clamped to the joint limits."""
        actions = offsets * self.offset_scale + self.normalised(state)[:, None]
        return clamp_to_limits(actions, self.limit_low, self.limit_high)
