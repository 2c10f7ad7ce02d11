"""A CPU-sized heatmap network for robot keypoints (the markerless detector's model).

:class:`KeypointNet` is a small U-Net: four stride-2 stages (to 1/16 of the image, wide enough a
context to tell the elbow from the wrist), then upsampling with skips back to 1/2, and one
heatmap of logits per keypoint at stride 2. :func:`decode_heatmaps` reads each map's peak with
sub-pixel precision (the probability-weighted mean in a 7 x 7 window around the arg-max, so a
second mode elsewhere does not pull it) and a confidence (the probability mass in that window).
:func:`heatmap_loss` trains it: cross-entropy against a Gaussian around the true pixel plus the
distance of the map's soft-argmax to it (the term that makes the peak sub-pixel accurate).

Written from torch layers: torchvision and timm offer keypoint models (Keypoint R-CNN, HRNet) at
tens of millions of parameters and hundreds of milliseconds on a CPU; this one has 0.35 M at
width 16 and runs in about 4 ms at the policy's 64 px images (1 thread).

Pixel convention (OpenCV's): pixel (0, 0)'s centre is (0, 0); heatmap cell (i, j) at stride
``s`` covers image pixels ``s j .. s j + s - 1``, so its centre is ``s j + (s - 1) / 2``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

STRIDE = 2
WINDOW = 7  # the decode window, heatmap cells (5 would bias a 1-cell Gaussian's peak by 0.07 px)


def _block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class KeypointNet(nn.Module):
    """RGB images -> one heatmap of logits per keypoint at stride 2.

    Args:
        num_points: K, the number of keypoints.
        width: channels of the first stage (then 2x, 4x, 6x).

    ``forward(images)``: (B, 3, H, W) float in [0, 1], H and W multiples of 16 -> (B, K, H/2, W/2).
    """

    def __init__(self, num_points: int, width: int = 16) -> None:
        super().__init__()
        w = int(width)
        self.num_points, self.width = int(num_points), w
        self.enc = nn.ModuleList(
            [
                nn.Sequential(_block(3, w, 2), _block(w, w)),
                nn.Sequential(_block(w, 2 * w, 2), _block(2 * w, 2 * w)),
                nn.Sequential(_block(2 * w, 4 * w, 2), _block(4 * w, 4 * w)),
                nn.Sequential(_block(4 * w, 6 * w, 2), _block(6 * w, 6 * w)),
            ]
        )
        self.dec = nn.ModuleList([_block(10 * w, 4 * w), _block(6 * w, 2 * w), _block(3 * w, 2 * w)])
        self.head = nn.Conv2d(2 * w, self.num_points, 1)
        self.register_buffer("rgb_mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 4 or images.shape[1] != 3 or images.shape[-1] % 16 or images.shape[-2] % 16:
            raise ValueError(
                f"KeypointNet takes (B, 3, H, W) images with H, W multiples of 16, got {tuple(images.shape)}"
            )
        x = images - self.rgb_mean
        skips = []
        for stage in self.enc:
            x = stage(x)
            skips.append(x)
        for block, skip in zip(self.dec, reversed(skips[:-1]), strict=True):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
        return self.head(x)


def _centre_px(cell: torch.Tensor) -> torch.Tensor:
    """Heatmap cell index -> the image pixel at its centre."""
    return cell * STRIDE + (STRIDE - 1) / 2.0


def _cell_centres_px(n: int, like: torch.Tensor) -> torch.Tensor:
    return _centre_px(torch.arange(n, dtype=like.dtype, device=like.device))


def soft_argmax_px(logits: torch.Tensor) -> torch.Tensor:
    """(B, K, h, w) logits -> (B, K, 2) the softmax-weighted mean pixel (u, v), differentiable."""
    B, K, h, w = logits.shape
    prob = logits.flatten(2).softmax(-1).view(B, K, h, w)
    u = (prob.sum(2) * _cell_centres_px(w, logits)).sum(-1)
    v = (prob.sum(3) * _cell_centres_px(h, logits)).sum(-1)
    return torch.stack([u, v], dim=-1)


def decode_heatmaps(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, K, h, w) logits -> uv_px (B, K, 2) and confidence (B, K) in [0, 1].

    The pixel is the probability-weighted mean over the 7 x 7 cells around each map's arg-max
    (cells outside the map left out); the confidence is the probability mass in that window.
    """
    B, K, h, w = logits.shape
    prob = logits.flatten(2).softmax(-1)  # (B, K, h w)
    peak = prob.argmax(-1)
    py, px = peak // w, peak % w
    r = WINDOW // 2
    offsets = torch.arange(-r, r + 1, device=logits.device)
    ys = (py[..., None, None] + offsets[:, None]).expand(B, K, WINDOW, WINDOW)
    xs = (px[..., None, None] + offsets[None, :]).expand(B, K, WINDOW, WINDOW)
    inside = (ys >= 0) & (ys < h) & (xs >= 0) & (xs < w)
    idx = (ys.clamp(0, h - 1) * w + xs.clamp(0, w - 1)).flatten(2)
    p = prob.gather(-1, idx) * inside.flatten(2)
    mass = p.sum(-1).clamp_min(1e-12)
    u = (p * _centre_px(xs.flatten(2).to(prob.dtype))).sum(-1) / mass
    v = (p * _centre_px(ys.flatten(2).to(prob.dtype))).sum(-1) / mass
    return torch.stack([u, v], dim=-1), mass.clamp(0.0, 1.0)


def heatmap_loss(
    logits: torch.Tensor,
    uv_px: torch.Tensor,
    in_view: torch.Tensor,
    sigma_cells: float = 1.0,
    coord_weight: float = 0.5,
    out_of_view_weight: float = 0.2,
) -> torch.Tensor:
    """Training loss of (B, K, h, w) logits against the true pixels (B, K, 2) of keypoints in
    view (B, K) bool: cross-entropy with a Gaussian of ``sigma_cells`` around the true pixel plus
    ``coord_weight`` x the L1 distance (in cells) of the soft-argmax to it; a keypoint out of view
    is pulled towards a flat map (cross-entropy with the uniform distribution, weighted
    ``out_of_view_weight``), so its confidence stays low instead of a confident peak at the border."""
    B, K, h, w = logits.shape
    seen = in_view.to(logits.dtype)
    uv_px = torch.where(in_view[..., None], uv_px, torch.zeros_like(uv_px))  # off-image labels may be inf
    cu, cv = _cell_centres_px(w, logits), _cell_centres_px(h, logits)
    du = (cu.view(1, 1, 1, w) - uv_px[..., 0, None, None]) / STRIDE
    dv = (cv.view(1, 1, h, 1) - uv_px[..., 1, None, None]) / STRIDE
    target = torch.exp(-(du**2 + dv**2) / (2 * sigma_cells**2)).flatten(2)
    target = target / target.sum(-1, keepdim=True).clamp_min(1e-12)
    log_p = logits.flatten(2).log_softmax(-1)
    ce = -(target * log_p).sum(-1)
    flat = -log_p.mean(-1)  # cross-entropy with the uniform map
    coord = (soft_argmax_px(logits) - uv_px).abs().sum(-1) / STRIDE
    per_point = seen * (ce + coord_weight * coord) + (1 - seen) * out_of_view_weight * flat
    return per_point.sum() / (B * K)
