"""``DDIMUpdate``: a configured ``diffusers.DDIMScheduler``'s deterministic step, coefficients precomputed.

Why by hand: ``DDIMScheduler.step`` rebuilds its coefficients from 0-d tensors at every call,
several times the cost of this update at batch 1 on a CPU (``benchmarks/policy.py --sections
kernels`` measures both; BENCHMARKS.md keeps the figures). It covers what :class:`DiffusionPolicy`
configures (eta = 0, ``clip_sample`` without thresholding, ``prediction_type`` epsilon or
sample) and agrees with ``DDIMScheduler.step`` to float rounding (``tests/test_policy.py``).
"""

from __future__ import annotations

import math
from typing import Any

import torch

from ..exceptions import GeoPropError


class DDIMUpdate:
    """``update(k, model_output, sample)``: step ``k`` of the scheduler's current timesteps.

    Built from a ``DDIMScheduler`` after ``set_timesteps``; ``model_output`` and ``sample`` are
    (B, Ta, action_dim) tensors; returns the previous sample (eta = 0, no noise).
    """

    def __init__(self, scheduler: Any) -> None:
        cfg = scheduler.config
        if cfg.thresholding or cfg.prediction_type not in ("epsilon", "sample"):
            raise GeoPropError(
                f"DDIMUpdate covers prediction_type epsilon or sample without thresholding, got "
                f"prediction_type={cfg.prediction_type!r}, thresholding={cfg.thresholding}"
            )
        if scheduler.num_inference_steps is None:
            raise GeoPropError("DDIMUpdate needs a scheduler whose set_timesteps has run")
        self.predicts_noise = cfg.prediction_type == "epsilon"
        self.clip = float(cfg.clip_sample_range) if cfg.clip_sample else None
        alphas = scheduler.alphas_cumprod.double()
        stride = cfg.num_train_timesteps // scheduler.num_inference_steps
        final = float(scheduler.final_alpha_cumprod)
        #: per step k: sqrt(a_t), sqrt(1 - a_t), sqrt(a_prev), sqrt(1 - a_prev) (a: alphas_cumprod)
        self.coefficients: list[tuple[float, float, float, float]] = []
        for t in scheduler.timesteps.tolist():
            a_t = float(alphas[t])
            a_prev = float(alphas[t - stride]) if t - stride >= 0 else final
            self.coefficients.append((math.sqrt(a_t), math.sqrt(1 - a_t), math.sqrt(a_prev), math.sqrt(1 - a_prev)))

    def __call__(self, k: int, model_output: torch.Tensor, sample: torch.Tensor) -> torch.Tensor:
        root_a, root_b, root_a_prev, root_b_prev = self.coefficients[k]
        if self.predicts_noise:
            x0, eps = (sample - root_b * model_output) / root_a, model_output
        else:  # the noise implied by the unclipped estimate, as diffusers computes it
            x0, eps = model_output, (sample - root_a * model_output) / root_b
        if self.clip is not None:
            x0 = x0.clamp(-self.clip, self.clip)
        return root_a_prev * x0 + root_b_prev * eps
