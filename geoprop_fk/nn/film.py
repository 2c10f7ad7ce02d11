"""Spatially-aligned FiLM: modulate ONLY the feature cell under the projected end effector.

For level l, a two-layer MLP maps the proprio vector p = [x, y, z, qw, qx, qy, qz, g] to
channel-wise (gamma, beta); the aligned cell c becomes ``(1 + gamma) * F[c] + beta`` and every
other cell is left bit-identical. The MLP's last layer starts at zero, so the module is the
identity at initialisation.
"""

from __future__ import annotations

import torch
from torch import nn

PROPRIO_DIM = 8


class LocalFiLM(nn.Module):
    """FiLM for one backbone level with ``channels`` channels."""

    def __init__(self, channels: int, hidden: int = 64, proprio_dim: int = PROPRIO_DIM) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(proprio_dim, hidden), nn.SiLU(), nn.Linear(hidden, 2 * channels))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def delta(self, cell_features: torch.Tensor, proprio: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        """The change FiLM makes to each aligned cell: ``gamma * F[c] + beta`` (0 when inactive).

        Args:
            cell_features: F at the aligned cells, (B, A, C).
            proprio: (B, A, 8).
            active: (B, A) bool.

        Returns:
            (B, A, C).
        """
        gamma, beta = self.mlp(proprio).chunk(2, dim=-1)
        return torch.where(active[..., None], gamma * cell_features + beta, torch.zeros_like(cell_features))

    def forward(
        self, feature: torch.Tensor, cells: torch.Tensor, proprio: torch.Tensor, active: torch.Tensor
    ) -> torch.Tensor:
        """The modulated map: a copy of ``feature`` (B, C, H, W) whose aligned cells become
        ``(1 + gamma) * F[c] + beta``; every other cell is bit-identical.

        Args:
            feature: (B, C, H, W).
            cells: aligned integer cells (B, A, 2) as (column, row), inside the grid.
            proprio: (B, A, 8).
            active: (B, A) bool; inactive arms (EE out of view) leave the map untouched.

        Two arms on the same cell add their changes (each computed from the unmodulated cell).
        """
        batch = torch.arange(feature.shape[0], device=feature.device)[:, None]
        cols, rows = cells[..., 0], cells[..., 1]  # (B, A)
        raw = feature[batch, :, rows, cols]  # (B, A, C)
        change = self.delta(raw, proprio, active)
        out = feature.clone()
        for arm in range(cells.shape[1]):
            b, r, c = batch[:, 0], rows[:, arm], cols[:, arm]
            out[b, :, r, c] = torch.where(active[:, arm, None], out[b, :, r, c] + change[:, arm], out[b, :, r, c])
        return out
