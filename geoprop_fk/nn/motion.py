"""Predictive kinematic sampling: quadratic extrapolation of the EE position one step ahead.

For each frame, a polynomial per Cartesian axis is least-squares fitted to the last ``k``
positions at times -k+1 .. 0 and evaluated at +1. With n < k valid frames (episode start) the
order drops to min(2, n - 1): one frame -> hold, two -> linear, three -> exact quadratic. The
fit is a fixed linear combination of the window, so the weights are precomputed per n.
"""

from __future__ import annotations

import torch
from torch import nn


def extrapolation_weights(k: int, order: int = 2) -> torch.Tensor:
    """(k, k) float64: row n-1 holds the weights of the n most recent frames (right-aligned,
    oldest first) that predict the next position with a polynomial of order min(order, n-1)."""
    table = torch.zeros(k, k, dtype=torch.float64)
    for n in range(1, k + 1):
        p = min(order, n - 1)
        tau = torch.arange(-(n - 1), 1, dtype=torch.float64)
        V = torch.stack([tau**i for i in range(p + 1)], -1)  # (n, p+1)
        target = torch.ones(p + 1, dtype=torch.float64)  # powers of tau = +1
        table[n - 1, k - n :] = target @ torch.linalg.pinv(V)
    return table


class QuadraticExtrapolator(nn.Module):
    """Predict r_{t+1} from a position history (oldest -> newest)."""

    def __init__(self, history: int = 4, order: int = 2) -> None:
        super().__init__()
        if history < 1:
            raise ValueError(f"history must be >= 1, got {history}")
        self.history = history
        self.register_buffer("weights", extrapolation_weights(history, order).float(), persistent=False)
        self._weights64 = extrapolation_weights(history, order)

    def forward(self, positions: torch.Tensor, valid: torch.Tensor | None = None, frames: int = 1) -> torch.Tensor:
        """Extrapolate for the last ``frames`` time steps.

        Args:
            positions: (B, T, A, 3).
            valid: (B, T) bool, False for padded frames at the start of an episode (the valid
                frames of a row are its last ones); None = all valid.
            frames: how many of the newest time steps to predict for (the observation horizon).

        Returns:
            (B, frames, A, 3) predicted next positions.
        """
        B, T = positions.shape[:2]
        k = self.history
        weights = self._weights64.to(positions) if positions.dtype == torch.float64 else self.weights.to(positions)
        n_valid = torch.full((B,), T, device=positions.device) if valid is None else valid.sum(1)
        padded = torch.cat((positions[:, :1].expand(B, k - 1, *positions.shape[2:]), positions), 1)
        out = []
        for i in range(T - frames, T):
            window = padded[:, i : i + k]  # frames i-k+1 .. i, (B, k, A, 3)
            first_valid = T - n_valid  # index of the oldest valid frame
            n = (i - first_valid + 1).clamp(1, k)  # valid frames in this window
            w = weights[n - 1]  # (B, k)
            out.append(torch.einsum("bk,bkac->bac", w, window))
        return torch.stack(out, 1)
