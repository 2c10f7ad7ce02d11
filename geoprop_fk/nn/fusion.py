"""Multi-level aggregation ("FPN") into one sampling map in which EVERY level takes part.

A plain top-down FPN's stride-16 output only sees c4 and c5, which would leave FiLM on c2/c3
dead weight. Here each level is resampled onto the sampling grid with its cell centres aligned
(finer levels: average pooling whose window is centred on the coarse cell; coarser levels:
bilinear sampling at the fine cells' centres), the levels are concatenated and one 1x1 conv
(equivalent to summing per-level lateral 1x1 convs) plus a depthwise 3x3 mixes them. Resampling
before the 1x1 conv is exact (both are linear) and keeps the cost at the 14x14 resolution.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..camera.grid import FeatureGrid


def resample_level(feature: torch.Tensor, src: FeatureGrid, dst: FeatureGrid) -> torch.Tensor:
    """Resample (B, C, h, w) from grid ``src`` onto grid ``dst`` with aligned cell centres."""
    if src == dst:
        return feature
    ratio = dst.stride / src.stride
    aligned = src.offset == dst.offset == 0.0
    if aligned and ratio > 1 and float(ratio).is_integer():
        f = int(ratio)
        # Window of f + 1 cells centred on source cell f * J, i.e. on pixel dst.stride * J.
        out = F.avg_pool2d(feature, kernel_size=f + 1, stride=f, padding=f // 2, count_include_pad=False)
        if out.shape[-2:] == (dst.height, dst.width):
            return out
    elif aligned and ratio == 0.5:
        # Coarse cell k sits on fine cell 2k: interpolate with align_corners=True onto 2n - 1
        # cells (exactly aligned), then repeat the border cell if the fine grid has 2n.
        h, w = feature.shape[-2:]
        out = F.interpolate(feature, size=(2 * h - 1, 2 * w - 1), mode="bilinear", align_corners=True)
        out = F.pad(
            out, (0, max(0, dst.width - out.shape[-1]), 0, max(0, dst.height - out.shape[-2])), mode="replicate"
        )
        return out[..., : dst.height, : dst.width]
    # General case: bilinear sampling of the source at the destination cell centres.
    rows, cols = torch.meshgrid(
        torch.arange(dst.height, dtype=feature.dtype, device=feature.device),
        torch.arange(dst.width, dtype=feature.dtype, device=feature.device),
        indexing="ij",
    )
    uv_px = dst.to_pixels(torch.stack((cols, rows), -1).reshape(1, -1, 2)).expand(feature.shape[0], -1, -1)
    src_grid = FeatureGrid(src.stride, src.offset, feature.shape[-1], feature.shape[-2])
    coords = src_grid.to_grid_sample(uv_px)
    out = F.grid_sample(feature, coords[:, :, None, :], mode="bilinear", padding_mode="border", align_corners=False)
    return out[..., 0].reshape(feature.shape[0], feature.shape[1], dst.height, dst.width)


_MAX_TABLE = 4_000_000  # entries of a precomputed impulse-response table (16 MB in float32)


class LevelFusion(nn.Module):
    """Resample all levels to the sampling grid and fuse them into ``out_channels``.

    ``out = smooth(relu(pre))``, ``pre = mix(concat of levels resampled to the target grid)``.
    The 1x1 ``mix`` is one conv over the concatenated levels; a level coarser than the target is
    projected by its slice of ``mix`` before it is upsampled (cheaper, and exact since both
    steps are linear).
    """

    def __init__(self, in_channels: tuple[int, ...], out_channels: int) -> None:
        super().__init__()
        self.in_channels = tuple(in_channels)
        self.mix = nn.Conv2d(sum(in_channels), out_channels, kernel_size=1)
        self.smooth = nn.Conv2d(out_channels, out_channels, kernel_size=3, padding=1, groups=out_channels)
        self._response_tables: dict[tuple[FeatureGrid, FeatureGrid], torch.Tensor] = {}

    def level_weight(self, level: int) -> torch.Tensor:
        """The slice of ``mix`` that acts on level ``level``: (out_channels, C_l)."""
        start = sum(self.in_channels[:level])
        return self.mix.weight[:, start : start + self.in_channels[level], 0, 0]

    def pre_activation(self, levels: list[torch.Tensor], grids: list[FeatureGrid], target: FeatureGrid) -> torch.Tensor:
        """``mix`` of the levels resampled to the target grid, (B, out_channels, h, w)."""
        fine, fine_idx, out = [], [], None
        for i, (x, grid) in enumerate(zip(levels, grids, strict=True)):
            if grid.stride > target.stride:  # coarse: project, then upsample
                y = resample_level(F.conv2d(x, self.level_weight(i)[..., None, None]), grid, target)
                out = y if out is None else out + y
            else:
                fine.append(resample_level(x, grid, target))
                fine_idx.append(i)
        weight = (
            torch.cat([self.level_weight(i) for i in fine_idx], 1)
            if len(fine_idx) < len(levels)
            else self.mix.weight[:, :, 0, 0]
        )
        x = torch.cat(fine, 1) if len(fine) > 1 else fine[0]
        # A 1x1 conv as one matmul: faster than oneDNN's conv for these small maps on the CPU.
        y = torch.baddbmm(self.mix.bias[None, :, None], weight.expand(x.shape[0], -1, -1), x.flatten(2))
        y = y.view(x.shape[0], -1, *x.shape[-2:])
        return y if out is None else out + y

    def head(self, pre: torch.Tensor) -> torch.Tensor:
        """``smooth(relu(pre))``."""
        return self.smooth(F.relu(pre))

    def forward(self, levels: list[torch.Tensor], grids: list[FeatureGrid], target: FeatureGrid) -> torch.Tensor:
        """levels[l]: (B, C_l, H_l, W_l) on grids[l] -> (B, out_channels, target.height, target.width)."""
        return self.head(self.pre_activation(levels, grids, target))

    def response(self, grid: FeatureGrid, target: FeatureGrid, cells: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        """Target-grid response (..., h, w) of a unit impulse at ``cells`` (..., 2) of ``grid``.

        Precomputed per grid pair (a table of one resampled one-hot map per source cell).
        """
        flat = cells[..., 1] * grid.width + cells[..., 0]
        if grid == target:
            return F.one_hot(flat, grid.width * grid.height).to(dtype).view(*flat.shape, target.height, target.width)
        n_src, n_dst = grid.width * grid.height, target.width * target.height
        if n_src * n_dst > _MAX_TABLE:  # large images: resample one-hot maps on the fly
            impulse = F.one_hot(flat.reshape(-1), n_src).to(dtype).view(-1, 1, grid.height, grid.width)
            return resample_level(impulse, grid, target).view(*flat.shape, target.height, target.width)
        key = (grid, target)
        if key not in self._response_tables:
            eye = torch.eye(grid.width * grid.height, dtype=torch.float64).view(-1, 1, grid.height, grid.width)
            table = torch.cat([resample_level(chunk, grid, target) for chunk in eye.split(1024)])
            self._response_tables[key] = table.view(-1, target.height, target.width)
        table = self._response_tables[key]
        if table.dtype != dtype or table.device != cells.device:
            table = self._response_tables[key] = table.to(dtype=dtype, device=cells.device)
        return table[flat]

    def impulse_pre_activation(
        self, deltas: list[torch.Tensor], cells: list[torch.Tensor], grids: list[FeatureGrid], target: FeatureGrid
    ) -> torch.Tensor:
        """Change of :meth:`pre_activation` when level l changes by ``deltas[l]`` (B, A, C_l) at
        ``cells[l]`` (B, A, 2) only (the local FiLM), without recomputing the dense levels.

        ``mix`` and resampling are linear, so a change d at one cell adds
        ``(W_l d) x response(cell)``. Returns one change per arm, (B, A, out_channels, h, w):
        each arm's modulation stays its own (the paper modulates per arm).
        """
        # Levels on the same grid (all of a ViT's) share the cell and its response: sum their
        # projected changes first, then spread them once.
        groups: dict[FeatureGrid, list[int]] = {}
        for i, grid in enumerate(grids):
            groups.setdefault(grid, []).append(i)
        total = None
        for grid, members in groups.items():
            projected = sum(deltas[i] @ self.level_weight(i).T for i in members)  # (B, A, D)
            response = self.response(grid, target, cells[members[0]], deltas[members[0]].dtype)  # (B, A, h, w)
            change = projected[..., None, None] * response[:, :, None]
            total = change if total is None else total + change
        return total
