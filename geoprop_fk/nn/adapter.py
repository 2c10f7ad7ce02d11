"""``GeoPropAdapter``: the paper's encoder (geometric grounding, local FiLM, look-ahead token).

Per observation frame, with the EE position r_t projected to pixels q_t = Pi_K(R r_t + t):

1. Spatially-aligned FiLM (``film=True``): at every backbone level l the aligned cell
   c_t^l = round(rho_l(q_t)) becomes (1 + gamma_l(p_t)) * F_l[c] + beta_l(p_t); all other
   cells stay bit-identical. Applied BEFORE the aggregation: F_mod = FPN(modulated levels).
2. Geometric grounding: tau_t = bilinear sample of F_mod at rho(q_t) (of F_raw without FiLM).
3. Predictive kinematic sampling (``motion=True``): a quadratic fit per axis to the last
   ``history`` EE positions is extrapolated one step, projected, and tau_pre is sampled from
   F_raw = FPN(unmodulated levels), so it does not depend on the FiLM parameters.

Tokens per frame: [tau_t (per arm), tau_pre (per arm, with motion), h_global] + a learned
token-type embedding. An EE outside the image or behind the camera gets a learned
"out of view" token (and no FiLM), and ``EncoderOutput.visible`` says so.

Ablations (paper): ``variant="base"`` (grounding only), ``"mot"`` (+Mot), ``"film"`` (+FiLM),
``"full"``.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import nn

from ..camera import Camera
from ..kinematics import RobotModel
from .encoder_base import EncoderOutput, RobotState, StateVisionEncoder
from .film import LocalFiLM
from .fusion import LevelFusion
from .motion import QuadraticExtrapolator
from .sampling import sample_at_pixels

VARIANTS = {"base": (False, False), "mot": (False, True), "film": (True, False), "full": (True, True)}


class GeoPropAdapter(StateVisionEncoder):
    """GeoProp encoder: images + joint-state history -> tokens (B, N, D).

    Args:
        urdf: RobotModel, spec name (``"panda"``), URDF path or XML (with ``ee_links``), or None
            for Cartesian state (pass ``ee_positions`` to forward; set ``num_arms``).
        camera: Camera or camera-file path, for the images the policy sees.
        variant: ``"full"`` (default), ``"base"``, ``"mot"`` or ``"film"`` (paper's ablations).
        history: frames in the quadratic look-ahead fit (paper: 4).
        film_hidden: hidden width of each level's FiLM MLP.
        Other arguments: see :class:`StateVisionEncoder`.
    """

    def __init__(
        self,
        urdf: RobotModel | str | Path | None,
        camera: Camera | str | Path,
        backbone: str = "resnet18",
        d_model: int = 128,
        variant: str = "full",
        history: int = 4,
        film_hidden: int = 64,
        image_size: tuple[int, int] | None = None,
        num_arms: int | None = None,
        backbone_weights: str | Path | None = None,
        ee_links: list[str] | None = None,
    ) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"unknown GeoProp variant {variant!r}; choose one of {sorted(VARIANTS)}")
        super().__init__(urdf, camera, backbone, d_model, image_size, num_arms, backbone_weights, ee_links)
        self.variant = variant
        self.use_film, self.use_motion = VARIANTS[variant]
        self.fusion = LevelFusion(self.backbone.channels, d_model)
        self.films = (
            nn.ModuleList([LocalFiLM(c, film_hidden) for c in self.backbone.channels]) if self.use_film else None
        )
        self.extrapolator = QuadraticExtrapolator(history) if self.use_motion else None
        n_types = 3 if self.use_motion else 2  # grounded, (look-ahead), global
        self.type_embedding = nn.Parameter(torch.zeros(n_types, d_model))
        self.out_of_view = nn.Parameter(torch.zeros(n_types - 1, d_model))
        self._warned_short_history = False
        nn.init.normal_(self.type_embedding, std=0.02)
        nn.init.normal_(self.out_of_view, std=0.02)

    def tokens_per_frame(self) -> int:
        return self.num_arms * (2 if self.use_motion else 1) + 1

    def modulate(
        self, levels: list[torch.Tensor], uv_px: torch.Tensor, proprio: torch.Tensor, visible: torch.Tensor
    ) -> list[torch.Tensor]:
        """Local FiLM on every level: (B, A, 2) pixels, (B, A, 8) proprio, (B, A) visible."""
        assert self.films is not None
        return [
            film(x, grid.aligned_cell(uv_px), proprio, visible)
            for film, x, grid in zip(self.films, levels, self.grids, strict=True)
        ]

    def film_change(
        self, levels: list[torch.Tensor], uv_px: torch.Tensor, proprio: torch.Tensor, visible: torch.Tensor
    ) -> torch.Tensor:
        """Change of the fusion's pre-activation caused by local FiLM on every level, (B, D, h, w)."""
        assert self.films is not None
        batch = torch.arange(uv_px.shape[0], device=uv_px.device)[:, None]
        deltas, cells, cell_of = [], [], {}
        for film, x, grid in zip(self.films, levels, self.grids, strict=True):
            if grid not in cell_of:
                cell_of[grid] = grid.aligned_cell(uv_px)  # (B, A, 2), shared by levels on one grid
            cell = cell_of[grid]
            deltas.append(film.delta(x[batch, :, cell[..., 1], cell[..., 0]], proprio, visible))
            cells.append(cell)
        return self.fusion.impulse_pre_activation(deltas, cells, self.grids, self.target_grid)

    def _grounded(self, feature: torch.Tensor, uv_px: torch.Tensor, visible: torch.Tensor, kind: int) -> torch.Tensor:
        tokens = sample_at_pixels(feature, self.target_grid, uv_px)  # (B*To, A, D)
        return torch.where(visible[..., None], tokens, self.out_of_view[kind])

    def encode(self, frames: torch.Tensor, B: int, To: int, state: RobotState | None) -> EncoderOutput:
        assert state is not None
        A = self.num_arms
        levels, pooled = self.backbone(frames)
        pos_t = state.positions[:, -To:]  # (B, To, A, 3)
        if self.use_motion:  # project now and look-ahead positions in one call
            assert self.extrapolator is not None
            needed = To + self.extrapolator.history - 1
            if state.positions.shape[1] < needed and not self._warned_short_history:
                warnings.warn(
                    f"the look-ahead fit wants {self.extrapolator.history} frames of EE history per observation frame "
                    f"({needed} state frames for {To} observation frames) but got {state.positions.shape[1]}; it falls "
                    "back to a lower order (hold / linear). Pass a longer q history (DemoWindowDataset(state_history=...)).",
                    stacklevel=3,
                )
                self._warned_short_history = True
            pos_pred = self.extrapolator(state.positions, state.valid, frames=To)
            uv_all, vis_all = self.project(torch.stack((pos_t, pos_pred)))
            (uv, uv_pred), (visible, vis_pred) = uv_all.unbind(0), vis_all.unbind(0)
        else:
            uv, visible = self.project(pos_t)
            uv_pred = vis_pred = None
        uv_f, vis_f = uv.reshape(B * To, A, 2), visible.reshape(B * To, A)
        pre_raw = self.fusion.pre_activation(levels, self.grids, self.target_grid)
        if self.use_film:
            # F_mod = FPN(levels with the aligned cells modulated), computed exactly from F_raw's
            # pre-activation plus the response to the modulated cells (see LevelFusion); both
            # maps go through the fusion head in one call.
            p_t = state.proprio[:, -To:].reshape(B * To, A, -1).to(levels[0].dtype)
            pre_mod = pre_raw + self.film_change(levels, uv_f, p_t, vis_f)
            feature_raw, feature_mod = self.fusion.head(torch.cat((pre_raw, pre_mod))).chunk(2)
        else:
            feature_raw = feature_mod = self.fusion.head(pre_raw)
        tokens = [self._grounded(feature_mod, uv_f, vis_f, 0) + self.type_embedding[0]]
        if self.use_motion:
            pre = self._grounded(feature_raw, uv_pred.reshape(B * To, A, 2), vis_pred.reshape(B * To, A), 1)
            tokens.append(pre + self.type_embedding[1])
        tokens.append(self.global_token(pooled) + self.type_embedding[-1])
        out = torch.cat(tokens, 1).reshape(B, To * self.tokens_per_frame(), self.d_model)
        return EncoderOutput(out, out.flatten(1), uv, visible, uv_pred, vis_pred)
