"""Feature-grid mapping rho against real backbones (gradient support of one output cell)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from geoprop_fk.camera import FeatureGrid


def _support_centre(grad: torch.Tensor) -> tuple[float, float]:
    """Centre of the bounding box of the non-zero gradient (x, y) in pixels."""
    mask = grad.abs().sum(dim=(0, 1)) > 0
    ys, xs = torch.nonzero(mask, as_tuple=True)
    return (xs.min().item() + xs.max().item()) / 2, (ys.min().item() + ys.max().item()) / 2


@pytest.mark.parametrize(("stage", "stride"), [("layer1", 4), ("layer2", 8), ("layer3", 16), ("layer4", 32)])
def test_resnet_stage_cell_is_centred_on_stride_times_j(stage: str, stride: int) -> None:
    from torchvision.models import resnet18
    from torchvision.models.feature_extraction import create_feature_extractor

    torch.manual_seed(0)
    net = create_feature_extractor(resnet18(weights=None).eval(), {stage: "out"})
    size = 1024 if stride == 32 else 640  # big enough that the cell's receptive field is interior
    img = torch.randn(1, 3, size, size, requires_grad=True)
    out = net(img)["out"]
    grid = FeatureGrid.resnet(stride, size, size)
    assert (grid.width, grid.height) == (out.shape[-1], out.shape[-2])
    j, i = grid.width // 2 + 1, grid.height // 2 - 1
    out[0, :, i, j].sum().backward()
    cx, cy = _support_centre(img.grad)
    expected = grid.to_pixels(torch.tensor([float(j), float(i)]))
    assert abs(cx - expected[0].item()) <= 1.0 and abs(cy - expected[1].item()) <= 1.0
    assert expected.tolist() == [stride * j, stride * i]
    assert grid.aligned_cell(expected).tolist() == [j, i]


def test_vit_patch_is_centred_on_16j_plus_7_5() -> None:
    import timm

    net = timm.create_model("vit_tiny_patch16_224", pretrained=False, num_classes=0)
    img = torch.randn(1, 3, 224, 224, requires_grad=True)
    tokens = net.patch_embed(img)  # (1, 196, D): the grid the adapter samples is this one
    grid = FeatureGrid.vit(16, 224, 224)
    assert grid.width * grid.height == tokens.shape[1]
    j, i = 5, 9
    tokens[0, i * grid.width + j].sum().backward()
    cx, cy = _support_centre(img.grad)
    assert (cx, cy) == (16 * j + 7.5, 16 * i + 7.5)
    assert grid.to_cells(torch.tensor([cx, cy])).tolist() == [j, i]


def test_grid_sample_at_a_cell_centre_returns_the_cell() -> None:
    grid = FeatureGrid.resnet(16, 224, 224)  # 14x14
    feat = torch.randn(2, 8, grid.height, grid.width)
    cells = torch.tensor([[[3.0, 7.0]], [[13.0, 0.0]]])  # (B, 1, 2) column, row
    uv_px = grid.to_pixels(cells)
    sampled = F.grid_sample(feat, grid.to_grid_sample(uv_px)[:, :, None], align_corners=False)[..., 0, 0]
    expected = torch.stack([feat[0, :, 7, 3], feat[1, :, 0, 13]])
    assert torch.allclose(sampled, expected, atol=2e-6)


def test_aligned_cell_clamps_into_the_grid() -> None:
    grid = FeatureGrid.vit(16, 224, 224)
    uv = torch.tensor([[-40.0, 3.0], [500.0, 230.0], [23.4, 24.0]])
    assert grid.aligned_cell(uv).tolist() == [[0, 0], [13, 13], [1, 1]]
    assert grid.inside(uv).tolist() == [False, False, True]
    assert np.isclose(grid.to_cells(torch.tensor([7.5, 7.5])).tolist(), [0.0, 0.0]).all()
