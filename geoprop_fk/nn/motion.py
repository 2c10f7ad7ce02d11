"""Predictive kinematic sampling: quadratic extrapolation of the EE position ahead of time.

For each frame t, a polynomial per Cartesian axis is least-squares fitted to ``k`` past
positions at t, t - s, ..., t - (k-1) s (``stride`` s control steps apart) and evaluated
``steps_ahead`` control steps ahead. The paper uses k = 4, s = 1, one step ahead. With n < k
valid frames (episode start) the order drops to min(2, n - 1): one frame -> hold, two -> linear,
three -> exact quadratic. The fit is a fixed linear combination of the window, so the weights
are precomputed per n.

Why stride and horizon are settings: one control step moves MetaWorld's hand about 1 mm, so a
one-step look-ahead lands within a fraction of a pixel of the current EE at 224 px and nearly
duplicates tau_t; a longer stride/horizon looks further along the motion.
"""

from __future__ import annotations

import torch
from torch import nn

from ..exceptions import GeoPropError


def extrapolation_weights(k: int, order: int = 2, ahead: float = 1.0) -> torch.Tensor:
    """(k, k) float64: row n-1 holds the weights of the n most recent window frames (right-aligned,
    oldest first, one time unit apart) that predict the position ``ahead`` units after the newest
    with a polynomial of order min(order, n-1)."""
    table = torch.zeros(k, k, dtype=torch.float64)
    for n in range(1, k + 1):
        p = min(order, n - 1)
        tau = torch.arange(-(n - 1), 1, dtype=torch.float64)
        V = torch.stack([tau**i for i in range(p + 1)], -1)  # (n, p+1)
        target = torch.tensor([float(ahead) ** i for i in range(p + 1)], dtype=torch.float64)
        table[n - 1, k - n :] = target @ torch.linalg.pinv(V)
    return table


class QuadraticExtrapolator(nn.Module):
    """Predict r_{t + steps_ahead} from a position history (oldest -> newest).

    Args:
        history: k, the frames in the fit (paper: 4).
        order: polynomial order (2 = quadratic).
        steps_ahead: control steps between the newest frame and the prediction (paper: 1).
        stride: control steps between the fitted frames (paper: 1).
    """

    def __init__(self, history: int = 4, order: int = 2, steps_ahead: int = 1, stride: int = 1) -> None:
        super().__init__()
        for name, value in (("history", history), ("steps_ahead", steps_ahead), ("stride", stride)):
            if not isinstance(value, int) or value < 1:
                raise GeoPropError(f"{name} must be an integer >= 1, got {value!r}")
        self.history, self.order, self.steps_ahead, self.stride = history, order, steps_ahead, stride
        weights = extrapolation_weights(history, order, ahead=steps_ahead / stride)
        self.register_buffer("weights", weights.float(), persistent=False)
        self._weights64 = weights

    @property
    def span(self) -> int:
        """State frames one prediction reads: (history - 1) * stride + 1."""
        return (self.history - 1) * self.stride + 1

    def forward(self, positions: torch.Tensor, valid: torch.Tensor | None = None, frames: int = 1) -> torch.Tensor:
        """Extrapolate for the last ``frames`` time steps.

        Args:
            positions: (B, T, A, 3).
            valid: (B, T) bool, False for padded frames at the start of an episode (the valid
                frames of a row are its last ones); None = all valid.
            frames: how many of the newest time steps to predict for (the observation horizon).

        Returns:
            (B, frames, A, 3) predicted positions ``steps_ahead`` steps after each frame.
        """
        B, T = positions.shape[:2]
        k, s = self.history, self.stride
        weights = self._weights64.to(positions) if positions.dtype == torch.float64 else self.weights.to(positions)
        n_valid = torch.full((B,), T, device=positions.device) if valid is None else valid.sum(1)
        pad = self.span - 1
        padded = torch.cat((positions[:, :1].expand(B, pad, *positions.shape[2:]), positions), 1)
        first_valid = T - n_valid  # index of the oldest valid frame
        out = []
        for i in range(T - frames, T):
            window = padded[:, i : i + pad + 1 : s]  # frames i-(k-1)s .. i, (B, k, A, 3)
            n = (torch.div(i - first_valid, s, rounding_mode="floor") + 1).clamp(1, k)  # valid frames in it
            w = weights[n - 1]  # (B, k)
            out.append(torch.einsum("bk,bkac->bac", w, window))
        return torch.stack(out, 1)
