"""Bilinear sampling of feature maps at pixel locations (the grounded tokens)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..camera.grid import FeatureGrid

#: grid_sample coordinates are clamped to this range: far-outside points (behind the camera,
#: off-image) read zeros and stay finite.
_GRID_LIMIT = 2.0


def sample_at_pixels(feature: torch.Tensor, grid: FeatureGrid, uv_px: torch.Tensor) -> torch.Tensor:
    """Bilinear sample of ``feature`` (B, C, H, W) at pixels ``uv_px`` (B, N, 2) -> (B, N, C).

    Uses ``F.grid_sample(align_corners=False)`` with the grid's pixel->cell mapping, so a pixel at
    a cell centre returns that cell exactly; outside the grid reads zero padding.
    """
    coords = grid.to_grid_sample(uv_px).clamp(-_GRID_LIMIT, _GRID_LIMIT).to(feature.dtype)
    out = F.grid_sample(feature, coords[:, :, None, :], mode="bilinear", padding_mode="zeros", align_corners=False)
    return out[..., 0].transpose(1, 2)
