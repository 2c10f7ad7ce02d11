"""rho: image pixels -> continuous coordinates on a backbone's feature grid.

Each backbone level is a grid of cells; cell j (integer) is centred on image pixel
``stride * j + offset``:

- torchvision ResNet stage of stride s: ``offset = 0`` (cell j centred on pixel s*j; every
  strided conv/pool there uses padding k//2, which keeps the centres on even pixels);
- ViT with patch size P: ``offset = (P - 1) / 2`` (patch j covers pixels P*j ... P*j + P - 1,
  so for P = 16 it is centred on 16*j + 7.5).

Continuous cell coordinates put cell centres at integers. For ``F.grid_sample`` with
``align_corners=False`` the normalised coordinate is ``(2 * u_cell + 1) / W_f - 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class FeatureGrid:
    """One backbone level's grid: ``stride`` and ``offset`` in pixels, size in cells."""

    stride: float
    offset: float
    width: int
    height: int

    @classmethod
    def resnet(cls, stride: int, image_width: int, image_height: int) -> FeatureGrid:
        """A torchvision ResNet stage (stride 4, 8, 16, 32) for an input image size."""
        w, h = image_width, image_height
        for _ in range(int(round(math.log2(stride)))):
            w, h = (w + 1) // 2, (h + 1) // 2  # conv/pool with k=3 (or 7), pad k//2, stride 2
        return cls(float(stride), 0.0, w, h)

    @classmethod
    def vit(cls, patch_size: int, image_width: int, image_height: int) -> FeatureGrid:
        """A ViT patch grid (patches do not overlap; trailing pixels are dropped)."""
        return cls(float(patch_size), (patch_size - 1) / 2.0, image_width // patch_size, image_height // patch_size)

    def to_cells(self, uv_px: torch.Tensor) -> torch.Tensor:
        """Pixel coordinates (..., 2) -> continuous cell coordinates (..., 2), centres at integers."""
        return (uv_px - self.offset) / self.stride

    def to_pixels(self, uv_cell: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`to_cells`."""
        return uv_cell * self.stride + self.offset

    def aligned_cell(self, uv_px: torch.Tensor) -> torch.Tensor:
        """The integer cell (..., 2) (column, row) whose centre is nearest, clamped into the grid."""
        cells = torch.round(self.to_cells(uv_px)).long()
        limit = torch.tensor([self.width - 1, self.height - 1], device=cells.device)
        return torch.minimum(cells.clamp_min(0), limit)

    def inside(self, uv_px: torch.Tensor) -> torch.Tensor:
        """Whether the pixel lies on the grid's covered area (cell edges), (...) bool."""
        c = self.to_cells(uv_px)
        upper = torch.tensor([self.width - 0.5, self.height - 0.5], dtype=c.dtype, device=c.device)
        return ((c >= -0.5) & (c <= upper)).all(-1)

    def to_grid_sample(self, uv_px: torch.Tensor) -> torch.Tensor:
        """Pixel coordinates (..., 2) -> ``grid_sample`` coordinates in [-1, 1] (align_corners=False)."""
        c = self.to_cells(uv_px)
        size = torch.tensor([self.width, self.height], dtype=c.dtype, device=c.device)
        return (2.0 * c + 1.0) / size - 1.0
