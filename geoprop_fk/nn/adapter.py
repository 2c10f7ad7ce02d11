"""``GeoPropAdapter``: the paper's encoder (geometric grounding, local FiLM, look-ahead token).

Per observation frame, with the EE position r_t projected to pixels q_t = Pi_K(R r_t + t):

1. Spatially-aligned FiLM (``film``): at every backbone level l the aligned cell
   c_t^l = round(rho_l(q_t)) becomes (1 + gamma_l(p_t)) * F_l[c] + beta_l(p_t); all other
   cells stay bit-identical. Applied BEFORE the aggregation: F_mod = FPN(modulated levels).
   With several arms each arm gets its own F_mod (only its own cells modulated), so one arm's
   grounded token never sees the other arm's modulation.
2. Geometric grounding: tau_t = bilinear sample of F_mod at rho(q_t) (of F_raw without FiLM).
3. Predictive kinematic sampling (``motion``): a quadratic fit per axis to the last
   ``history`` EE positions is extrapolated ``lookahead_steps`` ahead, projected, and tau_pre is
   sampled from F_raw = FPN(unmodulated levels), so it does not depend on the FiLM parameters.

Tokens per frame and camera: [tau_t (per arm), tau_pre (per arm, with motion), h_global] + a
learned token-type embedding (several cameras: see :mod:`geoprop_fk.nn.encoder_base`). An EE outside the image or behind the camera gets a learned
"out of view" token (and no FiLM), and ``EncoderOutput.visible`` says so.

Ablations (paper): ``variant="base"`` (grounding only), ``"mot"`` (+Mot), ``"film"`` (+FiLM),
``"full"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from ..exceptions import GeoPropError
from ..kinematics import RobotModel
from .encoder_base import CameraInput, EncoderInputs, EncoderOutput, EncoderSettings, StateVisionEncoder
from .film import LocalFiLM
from .fusion import LevelFusion
from .motion import QuadraticExtrapolator
from .sampling import sample_at_pixels


@dataclass(frozen=True)
class Variant:
    """Which of the paper's parts a GeoProp variant uses (grounding is always on)."""

    film: bool
    motion: bool


VARIANTS = {
    "base": Variant(film=False, motion=False),
    "mot": Variant(film=False, motion=True),
    "film": Variant(film=True, motion=False),
    "full": Variant(film=True, motion=True),
}


def _token(d_model: int) -> nn.Parameter:
    return nn.Parameter(torch.randn(d_model) * 0.02)


def _check_variant(variant: str) -> None:
    if variant not in VARIANTS:
        raise GeoPropError(f"unknown GeoProp variant {variant!r}; choose one of {sorted(VARIANTS)}")


class GeoPropAdapter(StateVisionEncoder):
    """GeoProp encoder: images + joint-state history -> tokens (B, N, D).

    Args:
        urdf: RobotModel (the adapter keeps its own copy), spec name (``"panda"``), URDF path or
            XML (then name its EE link per arm: ``settings=EncoderSettings(ee_links=("tool0",))``),
            or None for Cartesian state (pass ``ee_positions`` and ``proprio`` to forward; set
            ``settings.num_arms``).
        camera: Camera or camera-file path, for the images the policy sees; or several cameras
            (a CameraRig or a mapping name -> Camera, e.g. front + a wrist camera mounted on the
            hand): tokens per (camera, arm), each from that camera's own calibration.
        variant: ``"full"`` (default), ``"base"``, ``"mot"`` or ``"film"`` (paper's ablations).
        history: frames in the quadratic look-ahead fit (paper: 4).
        lookahead_steps: control steps between the newest frame and the look-ahead point (paper: 1).
        history_stride: control steps between the frames of the fit (paper: 1).
        film_hidden: hidden width of each level's FiLM MLP.
        settings: backbone, token width and grid shared by every encoder (:class:`EncoderSettings`).
    """

    def __init__(
        self,
        urdf: RobotModel | str | Path | None,
        camera: CameraInput,
        *,
        variant: str = "full",
        history: int = 4,
        lookahead_steps: int = 1,
        history_stride: int = 1,
        film_hidden: int = 64,
        settings: EncoderSettings | None = None,
    ) -> None:
        _check_variant(variant)
        if isinstance(film_hidden, bool) or not isinstance(film_hidden, int) or film_hidden < 1:
            raise GeoPropError(
                f"film_hidden (each FiLM MLP's hidden width) must be a positive int, got {film_hidden!r}"
            )
        super().__init__(urdf, camera, settings=settings)
        d_model = self.d_model
        self.variant = variant
        self.parts = VARIANTS[variant]
        self.fusion = LevelFusion(self.backbone.channels, d_model)
        self.films = (
            nn.ModuleList([LocalFiLM(c, film_hidden) for c in self.backbone.channels]) if self.parts.film else None
        )
        self.extrapolator = (
            QuadraticExtrapolator(history, steps_ahead=lookahead_steps, stride=history_stride)
            if self.parts.motion
            else None
        )
        self.type_grounded = _token(d_model)
        self.type_global = _token(d_model)
        self.out_of_view_grounded = _token(d_model)
        if self.parts.motion:
            self.type_lookahead = _token(d_model)
            self.out_of_view_lookahead = _token(d_model)

    @property
    def reads_proprio(self) -> bool:
        return self.parts.film  # only the FiLM MLPs read orientation and gripper

    def camera_tokens_per_frame(self) -> int:
        return self.num_arms * (2 if self.parts.motion else 1) + 1

    def state_frames_needed(self, obs_horizon: int) -> int:
        return obs_horizon + (self.extrapolator.span - 1 if self.extrapolator is not None else 0)

    @classmethod
    def state_frames_for(
        cls,
        obs_horizon: int,
        variant: str = "full",
        history: int = 4,
        lookahead_steps: int = 1,
        history_stride: int = 1,
    ) -> int:
        _check_variant(variant)
        if not VARIANTS[variant].motion:
            return obs_horizon
        return obs_horizon + QuadraticExtrapolator(history, steps_ahead=lookahead_steps, stride=history_stride).span - 1

    def film_change(
        self, levels: list[torch.Tensor], uv_px: torch.Tensor, proprio: torch.Tensor, visible: torch.Tensor
    ) -> torch.Tensor:
        """Per-arm change of the fusion's pre-activation caused by local FiLM on every level.

        Args:
            levels: backbone levels (B, C_l, H_l, W_l).
            uv_px: (B, A, 2) EE pixels; proprio: (B, A, 8) normalised; visible: (B, A).

        Returns:
            (B, A, D, h, w): arm a's entry is the change from arm a's cells only.
        """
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

    def _lookahead_positions(self, inputs: EncoderInputs, To: int) -> torch.Tensor:
        assert self.extrapolator is not None and inputs.positions is not None
        needed = self.state_frames_needed(To)
        if inputs.positions.shape[1] < needed:
            self._warn_once(
                "short_history",
                f"the look-ahead fit wants {self.extrapolator.history} frames of EE history per observation frame "
                f"({needed} state frames for {To} observation frames) but got {inputs.positions.shape[1]}; it falls "
                "back to a lower order (hold / linear). Pass a longer q history (DemoWindowDataset(state_frames=...)).",
                depth=3,
            )
        return self.extrapolator(inputs.positions, inputs.valid, frames=To)

    def encode(self, frames: torch.Tensor, B: int, To: int, inputs: EncoderInputs) -> EncoderOutput:
        assert inputs.positions is not None
        A, N, D = self.num_arms, B * To, self.d_model
        levels, pooled = self.backbone_for(inputs)(frames)
        pos_t = inputs.positions[:, -To:]  # (B, To, A, 3)
        if self.parts.motion:  # project now and look-ahead positions in one call
            pos_pred = self._lookahead_positions(inputs, To)
            uv_all, vis_all = self.project(inputs, torch.stack((pos_t, pos_pred), 1))  # (B, 2, To, A, ...)
            (uv, uv_pred), (visible, vis_pred) = uv_all.unbind(1), vis_all.unbind(1)
        else:
            uv, visible = self.project(inputs, pos_t)
            uv_pred = vis_pred = None
        uv_f, vis_f = uv.reshape(N, A, 2), visible.reshape(N, A)
        pre_raw = self.fusion.pre_activation(levels, self.grids, self.target_grid)
        if self.parts.film:
            # F_mod per arm = FPN(levels with that arm's aligned cells modulated), computed exactly
            # from F_raw's pre-activation plus the response to the modulated cells (see
            # LevelFusion); F_raw and every arm's F_mod go through the fusion head in one call.
            assert inputs.proprio is not None
            p_t = inputs.proprio[:, -To:].reshape(N, A, -1).to(levels[0].dtype)
            pre_mod = pre_raw[:, None] + self.film_change(levels, uv_f, p_t, vis_f)  # (N, A, D, h, w)
            fused = self.fusion.head(torch.cat((pre_raw, pre_mod.flatten(0, 1))))
            feature_raw, feature_mod = fused[:N], fused[N:]  # (N, D, h, w), (N*A, D, h, w)
            tau = sample_at_pixels(feature_mod, self.target_grid, uv_f.reshape(N * A, 1, 2)).view(N, A, D)
        else:
            feature_raw = self.fusion.head(pre_raw)
            tau = sample_at_pixels(feature_raw, self.target_grid, uv_f)
        tokens = [torch.where(vis_f[..., None], tau, self.out_of_view_grounded) + self.type_grounded]
        if self.parts.motion:
            vis_pred_f = vis_pred.reshape(N, A)
            tau_pre = sample_at_pixels(feature_raw, self.target_grid, uv_pred.reshape(N, A, 2))
            tokens.append(torch.where(vis_pred_f[..., None], tau_pre, self.out_of_view_lookahead) + self.type_lookahead)
        tokens.append(self.global_token(pooled) + self.type_global)
        out = torch.cat(tokens, 1).reshape(B, To * self.camera_tokens_per_frame(), D)
        return EncoderOutput(out, out.flatten(1), uv, visible, uv_pred, vis_pred)
