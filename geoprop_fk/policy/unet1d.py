"""Diffusion Policy's ConditionalUnet1D (Chi et al., 2023), the policy head of the paper.

A 1D temporal UNet over the action chunk (B, T, action_dim), conditioned by FiLM (scale and
bias, DP's ``cond_predict_scale=True``) on the diffusion-step embedding concatenated with the
encoder's flat observation vector. Layout and
defaults follow the original (down dims 256, 512, 1024; kernel 5; GroupNorm 8; Mish). Written
here because neither diffusers nor timm ships this conditional variant (diffusers' UNet1DModel
has no global conditioning); the noise schedulers come from diffusers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ..exceptions import GeoPropError


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device) * -(math.log(10000) / (half - 1)))
        angles = t.float()[:, None] * freqs[None]
        return torch.cat((angles.sin(), angles.cos()), -1)


class TemporalConv1d(nn.Conv1d):
    """``nn.Conv1d`` (same parameters, same state_dict) that can run as unfold + one matmul.

    With ``as_matmul`` set (see :meth:`ConditionalUnet1D.convs_as_matmul`) the convolution is
    computed as ``linear(unfold(pad(x)), weight)``: the same sums, reordered (results agree to
    float rounding, about 1e-6). Why by hand: on CPU, PyTorch runs a Conv1d with few output
    positions (batch-1 sampling at the UNet's coarse levels) through
    ``aten::_slow_conv2d_forward``, slower than ``F.linear`` on the same weights for the T = 4
    layers that hold most of them (``benchmarks/policy.py --sections kernels`` measures both;
    BENCHMARKS.md keeps the figures); no library ships a 1D conv-as-matmul. Zero padding,
    dilation 1 and groups 1 only, which is what the UNet uses.
    """

    as_matmul: bool = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C_in, T) -> (B, C_out, T_out)."""
        if not self.as_matmul:
            return super().forward(x)
        (k,), (stride,), (pad,) = self.kernel_size, self.stride, self.padding
        B = x.shape[0]
        cols = F.pad(x, (pad, pad)).unfold(2, k, stride)  # (B, C_in, T_out, k)
        T_out = cols.shape[2]
        cols = cols.permute(0, 2, 1, 3).reshape(B * T_out, -1)  # (B*T_out, C_in*k), weight's (C_in, k) order
        out = F.linear(cols, self.weight.reshape(self.out_channels, -1), self.bias)
        return out.view(B, T_out, self.out_channels).transpose(1, 2)


class TemporalConvTranspose1d(nn.ConvTranspose1d):
    """``nn.ConvTranspose1d`` (same parameters and state_dict) that can run as one matmul.

    With ``as_matmul`` set, the UNet's upsampling (kernel 4, stride 2, padding 1: T -> 2T) is
    computed as ``z = x^T @ W`` (every input position times every tap, ``W`` viewed as
    (C_in, C_out * 4), no copy) followed by the overlap-add: output 2m is z[m, tap 1] +
    z[m - 1, tap 3], output 2m + 1 is z[m, tap 2] + z[m + 1, tap 0]. Why by hand: PyTorch's CPU
    kernel (``aten::slow_conv_transpose2d``) is slow at batch 1 inside the compiled UNet, where
    inductor fuses the overlap-add into the matmul; eager, the two are about even
    (``benchmarks/policy.py --sections kernels latency``; BENCHMARKS.md keeps the figures).
    Other kernel sizes, strides, paddings, output paddings, dilations or groups use PyTorch's
    kernel.
    """

    as_matmul: bool = False

    def _is_upsampling(self) -> bool:
        return (
            self.kernel_size == (4,)
            and self.stride == (2,)
            and self.padding == (1,)
            and self.output_padding == (0,)
            and self.dilation == (1,)
            and self.groups == 1
        )

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        """``x`` (B, C_in, T) -> (B, C_out, 2T) for the UNet's upsampling."""
        if not (self.as_matmul and output_size is None and self._is_upsampling()):
            return super().forward(x, output_size)
        B, c_in, T = x.shape
        z = (x.transpose(1, 2).reshape(B * T, c_in) @ self.weight.view(c_in, -1)).view(B, T, self.out_channels, 4)
        from_previous = F.pad(z[:, :-1, :, 3], (0, 0, 1, 0))  # z[m - 1, tap 3], zero at m = 0
        from_next = F.pad(z[:, 1:, :, 0], (0, 0, 0, 1))  # z[m + 1, tap 0], zero at m = T - 1
        out = torch.stack((z[..., 1] + from_previous, z[..., 2] + from_next), 2).view(B, 2 * T, self.out_channels)
        if self.bias is not None:
            out = out + self.bias
        return out.transpose(1, 2)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int = 8) -> None:
        super().__init__(
            TemporalConv1d(c_in, c_out, kernel_size, padding=kernel_size // 2), nn.GroupNorm(n_groups, c_out), nn.Mish()
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM conditioning in between: ``scale * h + bias`` from the condition
    (Diffusion Policy's ``cond_predict_scale=True``), or ``h + bias`` with ``predict_scale=False``."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        cond_dim: int,
        kernel_size: int = 5,
        n_groups: int = 8,
        predict_scale: bool = True,
    ) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(c_in, c_out, kernel_size, n_groups), Conv1dBlock(c_out, c_out, kernel_size, n_groups)]
        )
        self.predict_scale = predict_scale
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out if predict_scale else c_out))
        self.residual_conv = TemporalConv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None, film: torch.Tensor | None = None) -> torch.Tensor:
        """``x`` (B, C_in, T); ``cond`` (B, cond_dim), or ``film`` = ``cond_encoder(cond)`` (B, C or
        2C) computed beforehand (:meth:`ConditionalUnet1D.film_terms`)."""
        out = self.blocks[0](x)
        film = (self.cond_encoder(cond) if film is None else film)[..., None]  # (B, C or 2C, 1)
        if self.predict_scale:
            scale, bias = film.chunk(2, dim=1)
            out = scale * out + bias
        else:
            out = out + film
        return self.blocks[1](out) + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """noise prediction: ``forward(sample (B, T, A), timestep (B,), global_cond (B, G)) -> (B, T, A)``.

    T must be divisible by 2 ** (len(down_dims) - 1).
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        diffusion_step_embed_dim: int = 256,
        down_dims: Sequence[int] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
        cond_predict_scale: bool = True,
    ) -> None:
        super().__init__()
        all_dims = [input_dim, *down_dims]
        dsed = diffusion_step_embed_dim
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(), nn.Linear(dsed * 4, dsed)
        )
        cond_dim = dsed + global_cond_dim
        in_out = list(zip(all_dims[:-1], all_dims[1:], strict=True))
        mid = all_dims[-1]
        self.mid_modules = nn.ModuleList(
            [
                ConditionalResidualBlock1D(mid, mid, cond_dim, kernel_size, n_groups, cond_predict_scale)
                for _ in range(2)
            ]
        )
        self.down_modules = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.down_modules.append(
                nn.ModuleList(
                    [
                        ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups, cond_predict_scale),
                        ConditionalResidualBlock1D(c_out, c_out, cond_dim, kernel_size, n_groups, cond_predict_scale),
                        TemporalConv1d(c_out, c_out, 3, 2, 1) if not last else nn.Identity(),
                    ]
                )
            )
        self.up_modules = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(reversed(in_out[1:])):
            last = i == len(in_out) - 1
            self.up_modules.append(
                nn.ModuleList(
                    [
                        ConditionalResidualBlock1D(
                            c_out * 2, c_in, cond_dim, kernel_size, n_groups, cond_predict_scale
                        ),
                        ConditionalResidualBlock1D(c_in, c_in, cond_dim, kernel_size, n_groups, cond_predict_scale),
                        TemporalConvTranspose1d(c_in, c_in, 4, 2, 1) if not last else nn.Identity(),
                    ]
                )
            )
        self.final_conv = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups), TemporalConv1d(down_dims[0], input_dim, 1)
        )

    def convs_as_matmul(self, enabled: bool = True) -> ConditionalUnet1D:
        """Run every :class:`TemporalConv1d` and :class:`TemporalConvTranspose1d` of the UNet as
        unfold + matmul (``enabled``) or as PyTorch's convolution (the default). Same weights;
        outputs agree to float rounding. Faster for batch-1 sampling on CPU (see the two
        classes). Returns self."""
        for module in self.modules():
            if isinstance(module, TemporalConv1d | TemporalConvTranspose1d):
                module.as_matmul = enabled
        return self

    def _blocks(self) -> list[ConditionalResidualBlock1D]:
        """The conditioned blocks in the order :meth:`forward` runs them."""
        down = [b for res1, res2, _ in self.down_modules for b in (res1, res2)]
        up = [b for res1, res2, _ in self.up_modules for b in (res1, res2)]
        return [*down, *self.mid_modules, *up]

    def film_terms(self, timesteps: torch.Tensor, global_cond: torch.Tensor) -> list[torch.Tensor]:
        """Every block's FiLM terms for several diffusion steps at once: ``timesteps`` (S,),
        ``global_cond`` (B, G) -> per block (S, B, C or 2C).

        A sampler calls the UNet S times with the same observation; computing the conditioning
        of all S steps in one batched call per block (instead of S calls) saves most of the small
        matmuls of batch-1 inference. ``forward(..., film=[f[k] for f in terms])`` then equals
        ``forward(..., timesteps[k], global_cond)``.
        """
        S, B = timesteps.shape[0], global_cond.shape[0]
        step_emb = self.diffusion_step_encoder(timesteps.to(global_cond.device))  # (S, dsed)
        cond = torch.cat(
            (step_emb[:, None].expand(S, B, -1), global_cond[None].expand(S, B, -1).to(step_emb.dtype)), -1
        ).reshape(S * B, -1)
        return [block.cond_encoder(cond).view(S, B, -1) for block in self._blocks()]

    def forward(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor | int | None,
        global_cond: torch.Tensor | None,
        film: Sequence[torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """``film``: the blocks' FiLM terms for this step (see :meth:`film_terms`), used instead
        of ``timestep`` and ``global_cond`` (which may then be None)."""
        x = sample.transpose(1, 2)
        cond = None
        if film is None:
            if not torch.is_tensor(timestep):
                timestep = torch.tensor([timestep], device=sample.device)
            timestep = timestep.expand(sample.shape[0])
            cond = torch.cat((self.diffusion_step_encoder(timestep), global_cond), -1)
        n_blocks = 4 * len(self.down_modules)  # 2 per down level, 2 per up level (one fewer), 2 in the middle
        if film is not None and len(film) != n_blocks:
            raise GeoPropError(f"film must hold one term per conditioned block ({n_blocks}), got {len(film)}")
        terms = iter(film if film is not None else [None] * n_blocks)
        skips = []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, cond, next(terms)), cond, next(terms))
            skips.append(x)
            x = down(x)
        for block in self.mid_modules:
            x = block(x, cond, next(terms))
        for res1, res2, up in self.up_modules:
            x = torch.cat((x, skips.pop()), 1)
            x = up(res2(res1(x, cond, next(terms)), cond, next(terms)))
        return self.final_conv(x).transpose(1, 2)
