"""Global pooling of a backbone level (the last by default): the spatial-softmax keypoints say where
things are."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.nn import EncoderSettings, build_backbone, build_encoder
from geoprop_fk.nn.pooling import GlobalAveragePool, SpatialSoftmax
from geoprop_fk.policy import PolicyConfig

CALIB = Path(__file__).resolve().parent.parent / "calib" / "panda_front.json"


@pytest.mark.parametrize(("h", "w"), [(2, 2), (3, 5), (7, 7)])
def test_a_sharp_peak_gives_its_cell_centre(h: int, w: int) -> None:
    pool = SpatialSoftmax(in_channels=3, num_keypoints=2)
    with torch.no_grad():  # keypoint 0 reads channel 0, keypoint 1 channel 2, both sharply
        pool.keypoints.weight.zero_()
        pool.keypoints.bias.zero_()
        pool.keypoints.weight[0, 0] = 100.0
        pool.keypoints.weight[1, 2] = 100.0
    x = torch.zeros(4, 3, h, w)
    gen = torch.Generator().manual_seed(h * 10 + w)
    rows, cols = torch.randint(0, h, (4, 2), generator=gen), torch.randint(0, w, (4, 2), generator=gen)
    for b in range(4):
        x[b, 0, rows[b, 0], cols[b, 0]] = 1.0
        x[b, 2, rows[b, 1], cols[b, 1]] = 1.0
    out = pool(x).view(4, 2, 2)  # (B, K, (x, y))
    expected = torch.stack(((2 * cols + 1) / w - 1, (2 * rows + 1) / h - 1), -1).float()
    torch.testing.assert_close(out, expected, atol=1e-4, rtol=0)


def test_a_flat_map_gives_the_centre_and_the_peak_moves_the_keypoint_continuously() -> None:
    pool = SpatialSoftmax(in_channels=1, num_keypoints=1)
    with torch.no_grad():
        pool.keypoints.weight.fill_(1.0)
        pool.keypoints.bias.zero_()
    torch.testing.assert_close(pool(torch.zeros(1, 1, 4, 6)), torch.zeros(1, 2), atol=1e-6, rtol=0)
    x = torch.zeros(1, 1, 1, 2)
    xs = []
    for a in torch.linspace(-3, 3, 7):  # logit difference between the two cells
        x[0, 0, 0, 1] = a
        xs.append(pool(x)[0, 0].item())
    assert all(b > a for a, b in zip(xs, xs[1:], strict=False)), xs
    assert -0.5 < xs[0] < 0 < xs[-1] < 0.5  # between the two cell centres -0.5 and 0.5


def test_the_backbone_pools_into_2k_values_and_the_mean_by_default() -> None:
    torch.manual_seed(0)
    plain = build_backbone("resnet18", (64, 64), width=16, norm="group")
    assert isinstance(plain.pool, GlobalAveragePool) and plain.pooled_dim == 128
    kp = build_backbone("resnet18", (64, 64), width=16, norm="group", spatial_softmax_keypoints=8)
    levels, pooled = kp(torch.rand(3, 3, 64, 64))
    assert kp.pooled_dim == 16 and pooled.shape == (3, 16)
    assert pooled.abs().max() < 1  # expected positions of cell centres lie inside (-1, 1)
    (pooled * torch.randn_like(pooled)).sum().backward()
    assert kp.stem[0].weight.grad.abs().sum() > 0  # the backbone learns through the keypoints
    vit = build_backbone("vit_tiny_patch16_224", (32, 32), spatial_softmax_keypoints=4)
    assert vit(torch.rand(1, 3, 32, 32))[1].shape == (1, 8)


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "32"])
def test_bad_keypoint_counts_are_refused_by_name(bad: object) -> None:
    with pytest.raises(GeoPropError, match="spatial_softmax_keypoints must be a positive integer"):
        build_backbone("resnet18", (64, 64), width=16, spatial_softmax_keypoints=bad)  # type: ignore[arg-type]


def test_every_encoder_takes_the_option_and_policies_default_to_keypoints() -> None:
    from geoprop_fk.camera import Camera

    cam = Camera.from_file(CALIB).resized(64, 64)
    for name in ("geoprop", "no_proprio", "vanilla", "heatmap", "rc_pe"):
        enc = build_encoder(
            name,
            "panda",
            cam,
            settings=EncoderSettings(backbone_width=16, backbone_norm="group", spatial_softmax_keypoints=8),
        )
        assert isinstance(enc.backbone.pool, SpatialSoftmax) and enc.global_proj.in_features == 16, name
    assert PolicyConfig().spatial_softmax_keypoints == 32
    legacy = PolicyConfig().to_dict()
    del legacy["spatial_softmax_keypoints"]  # a config.json written before the field existed
    with pytest.raises(GeoPropError, match=r"misses \['spatial_softmax_keypoints'\]"):
        PolicyConfig.from_dict(legacy)


@pytest.mark.parametrize("level", [0, 1, -2])
def test_the_global_pool_reads_the_level_it_is_given(level: int) -> None:
    torch.manual_seed(0)
    kp = build_backbone(
        "resnet18", (56, 56), width=16, norm="group", spatial_softmax_keypoints=8, global_pool_level=level
    )
    assert kp.pool.keypoints.in_channels == kp.channels[level] and kp.pooled_dim == 16
    images = torch.rand(2, 3, 56, 56)
    levels, pooled = kp(images)
    torch.testing.assert_close(pooled, kp.pool(levels[level]))
    avg = build_backbone("resnet18", (56, 56), width=16, norm="group", global_pool_level=level)
    levels, pooled = avg(images)
    assert avg.pooled_dim == avg.channels[level]
    torch.testing.assert_close(pooled, levels[level].mean(dim=(-2, -1)))


@pytest.mark.parametrize("bad", [4, -5, 1.0, True, "0"])
def test_bad_pool_levels_are_refused_by_name(bad: object) -> None:
    with pytest.raises(GeoPropError, match=r"global pool level must be an integer index .* 4 levels .* got"):
        build_backbone("resnet18", (64, 64), width=16, global_pool_level=bad)  # type: ignore[arg-type]


def test_policies_pass_the_pool_level_to_every_encoder_and_save_it(tmp_path) -> None:
    from geoprop_fk.camera import Camera

    cam = Camera.from_file(CALIB).resized(64, 64)
    for name in ("geoprop", "no_proprio", "vanilla", "vanilla_raw", "heatmap", "rc_pe"):
        enc = build_encoder(
            name, "panda", cam, settings=EncoderSettings(backbone_width=16, backbone_norm="group", global_pool_level=0)
        )
        assert enc.backbone.pool_level == 0 and enc.global_proj.in_features == 16, name
    assert PolicyConfig().global_pool_level == -1
    legacy = PolicyConfig().to_dict()
    del legacy["global_pool_level"]  # a config.json written before the field existed
    with pytest.raises(GeoPropError, match=r"misses \['global_pool_level'\]"):
        PolicyConfig.from_dict(legacy)
    from geoprop_fk.policy import DiffusionPolicy

    policy = DiffusionPolicy(PolicyConfig(global_pool_level=0, crop_size=None, robot="panda", action_dim=7), cam)
    assert policy.encoder.backbone.pool_level == 0
    loaded = DiffusionPolicy.from_pretrained(policy.save_pretrained(tmp_path / "policy"))
    assert loaded.config.global_pool_level == 0 and loaded.encoder.backbone.pool_level == 0
