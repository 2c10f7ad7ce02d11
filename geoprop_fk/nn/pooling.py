"""Global pooling of the last backbone level into the global feature h_global.

- :class:`GlobalAveragePool`: the mean over positions (torchvision's ResNet head; it keeps what
  the image holds but not where).
- :class:`SpatialSoftmax`: Diffusion Policy's replacement (from robomimic; LeRobot's
  ``spatial_softmax_num_keypoints``): a 1x1 convolution to K keypoint maps, a softmax over
  positions per map, and the expected (x, y) of each, so the global feature says *where* things
  are. Written here (15 lines) because torchvision has none and LeRobot's lives in its policy
  module, which the core library must not import.
"""

from __future__ import annotations

import torch
from torch import nn


class GlobalAveragePool(nn.Module):
    """(B, C, h, w) -> (B, C): the mean over positions."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.mean(dim=(-2, -1))


class SpatialSoftmax(nn.Module):
    """(B, C, h, w) -> (B, 2K) expected keypoint positions (x, y interleaved per keypoint).

    Positions are cell centres in normalised coordinates ((2j + 1) / w - 1, in (-1, 1); the
    ``align_corners=False`` convention of :func:`torch.nn.functional.grid_sample`), so the output
    does not depend on the map's size for the same image content.

    Args:
        in_channels: C of the pooled level.
        num_keypoints: K; the 1x1 convolution maps C channels to K keypoint logits.
    """

    def __init__(self, in_channels: int, num_keypoints: int = 32) -> None:
        super().__init__()
        self.num_keypoints = int(num_keypoints)
        self.keypoints = nn.Conv2d(in_channels, self.num_keypoints, kernel_size=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, _, h, w = x.shape
        logits = self.keypoints(x).flatten(2)  # (B, K, h*w)
        weights = torch.softmax(logits.float(), dim=-1).to(x.dtype)
        ys = (2 * torch.arange(h, device=x.device, dtype=x.dtype) + 1) / h - 1
        xs = (2 * torch.arange(w, device=x.device, dtype=x.dtype) + 1) / w - 1
        grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1).reshape(h * w, 2)  # (h*w, 2) as (x, y)
        return (weights @ grid).reshape(B, 2 * self.num_keypoints)
