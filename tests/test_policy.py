"""Diffusion Policy's conditional 1D UNet: shapes, conditioning, gradients."""

from __future__ import annotations

import pytest
import torch

from geoprop_fk.policy import ConditionalUnet1D


def test_unet_shapes_and_conditioning() -> None:
    torch.manual_seed(0)
    unet = ConditionalUnet1D(input_dim=7, global_cond_dim=64, down_dims=(32, 64, 128), diffusion_step_embed_dim=32)
    x = torch.randn(3, 16, 7)
    cond = torch.randn(3, 64)
    out = unet(x, torch.tensor([1, 10, 50]), cond)
    assert out.shape == x.shape
    assert not torch.allclose(out, unet(x, torch.tensor([1, 10, 50]), cond + 1.0))
    assert not torch.allclose(out, unet(x, 99, cond))
    out.square().mean().backward()
    assert all(p.grad is not None for p in unet.parameters())


def test_original_size_parameter_count() -> None:
    unet = ConditionalUnet1D(input_dim=7, global_cond_dim=1024)
    n = sum(p.numel() for p in unet.parameters())
    assert 60e6 < n < 80e6  # down dims (256, 512, 1024), kernel 5: ~71M with this conditioning


def test_film_terms_of_all_steps_at_once_equal_the_per_step_conditioning() -> None:
    torch.manual_seed(0)
    unet = ConditionalUnet1D(input_dim=7, global_cond_dim=24, down_dims=(32, 64, 128), diffusion_step_embed_dim=32)
    x, cond = torch.randn(3, 16, 7), torch.randn(3, 24)
    timesteps = torch.tensor([90, 50, 10, 0])
    with torch.no_grad():
        film = unet.film_terms(timesteps, cond)
        assert len(film) == 12 and film[0].shape == (4, 3, 2 * 32)
        for k, t in enumerate(timesteps):
            torch.testing.assert_close(unet(x, None, None, film=[f[k] for f in film]), unet(x, t, cond))
    with pytest.raises(ValueError, match="one term per conditioned block"):
        unet(x, None, None, film=film[:-1])
