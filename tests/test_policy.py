"""Diffusion Policy's conditional 1D UNet: shapes, conditioning, gradients, the matmul convolution."""

from __future__ import annotations

import pytest
import torch

from geoprop_fk.policy import ConditionalUnet1D
from geoprop_fk.policy.unet1d import TemporalConv1d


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


@pytest.mark.parametrize(
    ("c_in", "c_out", "kernel", "stride", "padding", "batch", "length"),
    [
        (6, 5, 5, 1, 2, 1, 4),
        (6, 5, 5, 1, 2, 3, 16),
        (8, 8, 3, 2, 1, 2, 9),
        (7, 3, 1, 1, 0, 1, 8),
        (4, 4, 3, 2, 1, 1, 2),
    ],
)
def test_matmul_convolution_equals_the_convolution_and_its_gradients(
    c_in: int, c_out: int, kernel: int, stride: int, padding: int, batch: int, length: int
) -> None:
    torch.manual_seed(0)
    conv = TemporalConv1d(c_in, c_out, kernel, stride, padding).double()
    torch.manual_seed(0)
    plain = torch.nn.Conv1d(c_in, c_out, kernel, stride, padding).double()
    assert torch.equal(conv.weight, plain.weight) and torch.equal(conv.bias, plain.bias)  # same init per seed
    x = torch.randn(batch, c_in, length, dtype=torch.float64, requires_grad=True)
    reference = conv(x)
    (ref_dx, ref_dw) = torch.autograd.grad(reference.square().sum(), (x, conv.weight))
    conv.as_matmul = True
    out = conv(x)
    assert out.shape == reference.shape == (batch, c_out, (length + 2 * padding - kernel) // stride + 1)
    torch.testing.assert_close(out, reference, rtol=1e-12, atol=1e-12)
    dx, dw = torch.autograd.grad(out.square().sum(), (x, conv.weight))
    torch.testing.assert_close(dx, ref_dx, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(dw, ref_dw, rtol=1e-12, atol=1e-12)


def test_unet_with_matmul_convolutions_keeps_its_weights_and_output() -> None:
    torch.manual_seed(0)
    unet = ConditionalUnet1D(input_dim=7, global_cond_dim=24, down_dims=(32, 64, 128), diffusion_step_embed_dim=32)
    keys = set(unet.state_dict())
    assert "final_conv.1.weight" in keys and "down_modules.0.2.weight" in keys  # nn.Conv1d's names, as saved before
    x, cond = torch.randn(1, 16, 7), torch.randn(1, 24)
    with torch.no_grad():
        reference = unet(x, torch.tensor([10]), cond)
        assert unet.convs_as_matmul() is unet
        n_matmul = sum(1 for m in unet.modules() if isinstance(m, TemporalConv1d) and m.as_matmul)
        assert n_matmul == sum(1 for m in unet.modules() if isinstance(m, torch.nn.Conv1d)) > 20
        torch.testing.assert_close(unet(x, torch.tensor([10]), cond), reference, rtol=1e-5, atol=1e-5)
        assert not torch.equal(unet(x, torch.tensor([10]), cond), reference)  # it did take the other path
    assert set(unet.state_dict()) == keys
    unet.convs_as_matmul(False)
    assert not any(m.as_matmul for m in unet.modules() if isinstance(m, TemporalConv1d))
