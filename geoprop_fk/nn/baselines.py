"""The paper's baselines behind the same interface as :class:`GeoPropAdapter`.

- ``NoProprioEncoder``: images only; tokens [h_global] per frame.
- ``VanillaEncoder``: a two-layer MLP encodes the proprio of all arms into one token,
  concatenated with the visual token: [h_global, s_t] per frame (the paper's Vanilla).
- ``RawStateEncoder``: the raw proprio concatenated with the visual feature, as Diffusion
  Policy codebases do (no state parameters). ``flat`` = [h_global, p_t] per frame; as a token the
  raw state is zero-padded to D.
- ``HeatmapEncoder``: one Gaussian heatmap per arm of the projected EE as extra input channels
  (their first-layer weights start at zero); tokens [h_global].
- ``RCPEEncoder``: normalised offsets of every grid cell to the projected EE,
  (dx, dy) = ((x - u) / (W / 2), (y - v) / (H / 2)), sinusoidally encoded and added to every
  visual token of the fused map; the tokens are pooled by a 1x1 conv + ReLU + mean:
  tokens [h_rcpe, h_global].
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from ..exceptions import GeoPropError
from ..kinematics import RobotModel
from .encoder_base import CameraInput, EncoderInputs, EncoderOutput, EncoderSettings, StateVisionEncoder
from .film import PROPRIO_DIM
from .fusion import LevelFusion


class NoProprioEncoder(StateVisionEncoder):
    uses_state = False
    reads_proprio = False
    uses_camera = False

    def camera_tokens_per_frame(self) -> int:
        return 1

    def encode(self, frames: torch.Tensor, B: int, To: int, inputs: EncoderInputs) -> EncoderOutput:
        _, pooled = self.backbone_for(inputs)(frames)
        tokens = self.global_token(pooled).reshape(B, To, self.d_model)
        return EncoderOutput(tokens, tokens.flatten(1))


class VanillaEncoder(StateVisionEncoder):
    uses_camera = False

    def __init__(
        self,
        urdf: RobotModel | str | Path | None = None,
        camera: CameraInput | None = None,
        *,
        state_hidden: int | None = None,
        settings: EncoderSettings | None = None,
    ) -> None:
        """``state_hidden``: hidden width of the state MLP (default ``d_model``; larger values make
        the parameter-matched control of the study); ``settings``: :class:`EncoderSettings`."""
        super().__init__(urdf, camera, settings=settings)
        d, h = self.d_model, state_hidden or self.d_model
        self.state_mlp = nn.Sequential(nn.Linear(PROPRIO_DIM * self.num_arms, h), nn.ReLU(), nn.Linear(h, d))

    def camera_tokens_per_frame(self) -> int:
        return 2

    def encode(self, frames: torch.Tensor, B: int, To: int, inputs: EncoderInputs) -> EncoderOutput:
        assert inputs.proprio is not None
        _, pooled = self.backbone_for(inputs)(frames)
        p = inputs.proprio[:, -To:].reshape(B * To, -1).to(pooled.dtype)
        tokens = torch.cat((self.global_token(pooled), self.state_mlp(p)[:, None]), 1)
        tokens = tokens.reshape(B, To * 2, self.d_model)
        return EncoderOutput(tokens, tokens.flatten(1))


class RawStateEncoder(StateVisionEncoder):
    uses_camera = False

    def __init__(
        self,
        urdf: RobotModel | str | Path | None = None,
        camera: CameraInput | None = None,
        *,
        settings: EncoderSettings | None = None,
    ) -> None:
        super().__init__(urdf, camera, settings=settings)
        if PROPRIO_DIM * self.num_arms > self.d_model:
            raise GeoPropError(f"d_model={self.d_model} is smaller than the raw state ({PROPRIO_DIM * self.num_arms})")

    def camera_tokens_per_frame(self) -> int:
        return 2

    def camera_flat_dim(self, obs_horizon: int = 1) -> int:
        return obs_horizon * (self.d_model + PROPRIO_DIM * self.num_arms)

    def encode(self, frames: torch.Tensor, B: int, To: int, inputs: EncoderInputs) -> EncoderOutput:
        assert inputs.proprio is not None
        _, pooled = self.backbone_for(inputs)(frames)
        h = self.global_token(pooled)[:, 0]  # (B*To, D)
        p = inputs.proprio[:, -To:].reshape(B * To, -1).to(h.dtype)
        padded = torch.cat((p, p.new_zeros(B * To, self.d_model - p.shape[1])), 1)
        tokens = torch.stack((h, padded), 1).reshape(B, To * 2, self.d_model)
        flat = torch.cat((h, p), 1).reshape(B, -1)
        return EncoderOutput(tokens, flat)


class HeatmapEncoder(StateVisionEncoder):
    reads_proprio = False

    def __init__(
        self,
        urdf: RobotModel | str | Path | None,
        camera: CameraInput,
        *,
        sigma_px: float | None = None,
        settings: EncoderSettings | None = None,
    ) -> None:
        """``sigma_px``: Gaussian width (default 4% of the shorter image side)."""
        super().__init__(urdf, camera, settings=settings)
        w, h = self.image_size
        self.sigma_px = float(sigma_px) if sigma_px is not None else 0.04 * min(w, h)
        ys, xs = torch.meshgrid(
            torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij"
        )
        self.register_buffer("pixel_grid", torch.stack((xs, ys), -1), persistent=False)  # (H, W, 2)

    def extra_input_channels(self) -> int:
        return self.num_arms  # one heatmap channel per arm

    def camera_tokens_per_frame(self) -> int:
        return 1

    def heatmaps(self, uv_px: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
        """(N, A, 2) pixels, (N, A) visible -> (N, A, H, W) Gaussians (zero when not visible)."""
        d2 = ((self.pixel_grid[None, None] - uv_px[:, :, None, None, :].to(self.pixel_grid)) ** 2).sum(-1)
        return torch.exp(-d2 / (2 * self.sigma_px**2)) * visible[:, :, None, None]

    def encode(self, frames: torch.Tensor, B: int, To: int, inputs: EncoderInputs) -> EncoderOutput:
        assert inputs.positions is not None
        uv, visible = self.project(inputs, inputs.positions[:, -To:])
        maps = self.heatmaps(uv.reshape(B * To, self.num_arms, 2), visible.reshape(B * To, self.num_arms))
        _, pooled = self.backbone_for(inputs)(torch.cat((frames, maps.to(frames.dtype)), 1))
        tokens = self.global_token(pooled).reshape(B, To, self.d_model)
        return EncoderOutput(tokens, tokens.flatten(1), uv, visible)


def sinusoidal_encoding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """(..., C) -> (..., C * 2 * n_freqs): sin/cos at frequencies pi * 2^k."""
    freqs = math.pi * (2.0 ** torch.arange(n_freqs, dtype=x.dtype, device=x.device))
    angles = x[..., None] * freqs
    return torch.cat((angles.sin(), angles.cos()), -1).flatten(-2)


class RCPEEncoder(StateVisionEncoder):
    reads_proprio = False

    def __init__(
        self,
        urdf: RobotModel | str | Path | None,
        camera: CameraInput,
        *,
        n_freqs: int = 8,
        settings: EncoderSettings | None = None,
    ) -> None:
        """``n_freqs``: sinusoidal frequencies per offset coordinate."""
        super().__init__(urdf, camera, settings=settings)
        self.n_freqs = n_freqs
        self.fusion = LevelFusion(self.backbone.channels, self.d_model)
        self.pe_proj = nn.Linear(2 * 2 * n_freqs * self.num_arms, self.d_model)
        self.pool = nn.Conv2d(self.d_model, self.d_model, 1)
        g = self.target_grid
        rows, cols = torch.meshgrid(
            torch.arange(g.height, dtype=torch.float32), torch.arange(g.width, dtype=torch.float32), indexing="ij"
        )
        self.register_buffer("cell_px", g.to_pixels(torch.stack((cols, rows), -1)), persistent=False)  # (h, w, 2)

    def camera_tokens_per_frame(self) -> int:
        return 2

    def relative_offsets(self, uv_px: torch.Tensor) -> torch.Tensor:
        """(N, A, 2) -> (N, A, h, w, 2): ((x - u) / (W / 2), (y - v) / (H / 2)) per cell."""
        half = torch.tensor([self.image_size[0] / 2.0, self.image_size[1] / 2.0], device=uv_px.device)
        return (self.cell_px[None, None] - uv_px[:, :, None, None, :].to(self.cell_px)) / half

    def encode(self, frames: torch.Tensor, B: int, To: int, inputs: EncoderInputs) -> EncoderOutput:
        assert inputs.positions is not None
        A = self.num_arms
        uv, visible = self.project(inputs, inputs.positions[:, -To:])
        levels, pooled = self.backbone_for(inputs)(frames)
        feature = self.fusion(levels, self.grids, self.target_grid)  # (N, D, h, w)
        offsets = self.relative_offsets(uv.reshape(B * To, A, 2)).clamp(-4.0, 4.0)
        offsets = offsets * visible.reshape(B * To, A, 1, 1, 1)  # no position signal when out of view
        pe = sinusoidal_encoding(offsets.permute(0, 2, 3, 1, 4).flatten(3), self.n_freqs)  # (N, h, w, A*2*2F)
        feature = feature + self.pe_proj(pe.to(feature.dtype)).permute(0, 3, 1, 2)
        h_rcpe = torch.relu(self.pool(feature)).mean(dim=(-2, -1))[:, None]
        tokens = torch.cat((h_rcpe, self.global_token(pooled)), 1).reshape(B, To * 2, self.d_model)
        return EncoderOutput(tokens, tokens.flatten(1), uv, visible)
