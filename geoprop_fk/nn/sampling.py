"""Bilinear sampling of feature maps at pixel locations (the grounded tokens)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..camera.grid import FeatureGrid
from ..exceptions import GeoPropError

#: grid_sample coordinates are clamped to this range, so far-outside points (behind the camera,
#: off-image) stay finite.
_GRID_LIMIT = 2.0


def sample_at_pixels(feature: torch.Tensor, grid: FeatureGrid, uv_px: torch.Tensor) -> torch.Tensor:
    """Bilinear sample of ``feature`` (B, C, H, W) at pixels ``uv_px`` (B, N, 2) -> (B, N, C).

    Uses ``F.grid_sample(align_corners=False)`` with the grid's pixel->cell mapping, so a pixel at
    a cell centre returns that cell exactly. Border padding: a visible EE between the last cell
    centre and the image edge reads the edge cells (zero padding would fade the token out there);
    EEs out of view are replaced by a learned token by the encoders.
    """
    if feature.dim() != 4 or tuple(feature.shape[-2:]) != (grid.height, grid.width):
        raise GeoPropError(
            f"feature must be (B, C, H={grid.height}, W={grid.width}) for this grid, got {tuple(feature.shape)}"
        )
    if uv_px.dim() != 3 or uv_px.shape[0] != feature.shape[0] or uv_px.shape[-1] != 2:
        raise GeoPropError(f"uv_px must be (B={feature.shape[0]}, N, 2) pixels, got {tuple(uv_px.shape)}")
    coords = grid.to_grid_sample(uv_px).clamp(-_GRID_LIMIT, _GRID_LIMIT).to(feature.dtype)
    out = F.grid_sample(feature, coords[:, :, None, :], mode="bilinear", padding_mode="border", align_corners=False)
    return out[..., 0].transpose(1, 2)
