"""Diffusion Policy's conditional 1D UNet: shapes, conditioning, gradients, the matmul convolution."""

from __future__ import annotations

import pytest
import torch

from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.policy import ConditionalUnet1D
from geoprop_fk.policy.ddim import DDIMUpdate
from geoprop_fk.policy.unet1d import TemporalConv1d, TemporalConvTranspose1d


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


@pytest.mark.parametrize(
    ("c_in", "c_out", "batch", "length", "bias"),
    [(6, 5, 1, 4, True), (8, 8, 3, 8, True), (4, 7, 2, 1, False), (16, 16, 1, 2, True)],
)
def test_matmul_transposed_convolution_equals_it_and_its_gradients(
    c_in: int, c_out: int, batch: int, length: int, bias: bool
) -> None:
    """The UNet's upsampling (kernel 4, stride 2, padding 1) computed polyphase as one matmul."""
    torch.manual_seed(0)
    conv = TemporalConvTranspose1d(c_in, c_out, 4, 2, 1, bias=bias).double()
    torch.manual_seed(0)
    plain = torch.nn.ConvTranspose1d(c_in, c_out, 4, 2, 1, bias=bias).double()
    assert torch.equal(conv.weight, plain.weight)  # same init per seed, same parameters
    x = torch.randn(batch, c_in, length, dtype=torch.float64, requires_grad=True)
    reference = conv(x)
    ref_dx, ref_dw = torch.autograd.grad(reference.square().sum(), (x, conv.weight))
    conv.as_matmul = True
    out = conv(x)
    assert out.shape == reference.shape == (batch, c_out, 2 * length)
    torch.testing.assert_close(out, reference, rtol=1e-12, atol=1e-12)
    dx, dw = torch.autograd.grad(out.square().sum(), (x, conv.weight))
    torch.testing.assert_close(dx, ref_dx, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(dw, ref_dw, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(("kernel", "stride", "padding", "output_padding"), [(3, 2, 1, 1), (4, 1, 1, 0), (2, 2, 0, 0)])
def test_other_transposed_convolutions_keep_pytorchs_kernel(
    kernel: int, stride: int, padding: int, output_padding: int
) -> None:
    torch.manual_seed(0)
    conv = TemporalConvTranspose1d(3, 4, kernel, stride, padding, output_padding).double()
    x = torch.randn(2, 3, 5, dtype=torch.float64)
    reference = conv(x)
    conv.as_matmul = True
    assert torch.equal(conv(x), reference)


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
@pytest.mark.parametrize("steps", [10, 100])
def test_ddim_update_equals_the_diffusers_step(prediction_type: str, steps: int) -> None:
    """DDIMUpdate (optimize_for_inference's DDIM) against DDIMScheduler.step along a whole chain,
    with model outputs large enough that the clean-sample estimate gets clipped."""
    from diffusers import DDIMScheduler

    sampler = DDIMScheduler(
        num_train_timesteps=100,
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        prediction_type=prediction_type,
        set_alpha_to_one=True,
        steps_offset=0,
    )
    sampler.set_timesteps(steps)
    update = DDIMUpdate(sampler)
    generator = torch.Generator().manual_seed(0)
    x_ref = x = torch.randn(3, 16, 8, generator=generator)
    clipped = 0
    for k, t in enumerate(sampler.timesteps):
        out = 1.5 * torch.randn(3, 16, 8, generator=generator)
        step = sampler.step(out, t, x_ref)
        clipped += int((step.pred_original_sample.abs() == 1).sum())
        x_ref, x = step.prev_sample, update(k, out, x_ref)
        torch.testing.assert_close(x, x_ref, rtol=1e-5, atol=1e-5)
    assert clipped > 0  # the clip was exercised


def test_ddim_update_refuses_what_it_does_not_cover() -> None:
    from diffusers import DDIMScheduler

    sampler = DDIMScheduler(num_train_timesteps=100, prediction_type="v_prediction")
    sampler.set_timesteps(10)
    with pytest.raises(GeoPropError, match="prediction_type='v_prediction'"):
        DDIMUpdate(sampler)
    with pytest.raises(GeoPropError, match="set_timesteps"):
        DDIMUpdate(DDIMScheduler(num_train_timesteps=100))


def test_unet_with_matmul_convolutions_keeps_its_weights_and_output() -> None:
    torch.manual_seed(0)
    unet = ConditionalUnet1D(input_dim=7, global_cond_dim=24, down_dims=(32, 64, 128), diffusion_step_embed_dim=32)
    keys = set(unet.state_dict())
    assert "final_conv.1.weight" in keys and "down_modules.0.2.weight" in keys  # nn.Conv1d's names, as saved before
    assert "up_modules.0.2.weight" in keys  # nn.ConvTranspose1d's
    x, cond = torch.randn(1, 16, 7), torch.randn(1, 24)
    with torch.no_grad():
        reference = unet(x, torch.tensor([10]), cond)
        assert unet.convs_as_matmul() is unet
        n_matmul = sum(1 for m in unet.modules() if isinstance(m, TemporalConv1d) and m.as_matmul)
        assert n_matmul == sum(1 for m in unet.modules() if isinstance(m, torch.nn.Conv1d)) > 20
        n_up = sum(1 for m in unet.modules() if isinstance(m, TemporalConvTranspose1d) and m.as_matmul)
        assert n_up == sum(1 for m in unet.modules() if isinstance(m, torch.nn.ConvTranspose1d)) == 2
        torch.testing.assert_close(unet(x, torch.tensor([10]), cond), reference, rtol=1e-5, atol=1e-5)
        assert not torch.equal(unet(x, torch.tensor([10]), cond), reference)  # it did take the other path
    assert set(unet.state_dict()) == keys
    unet.convs_as_matmul(False)
    assert not any(m.as_matmul for m in unet.modules() if isinstance(m, TemporalConv1d | TemporalConvTranspose1d))
