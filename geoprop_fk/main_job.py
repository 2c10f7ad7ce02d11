"""The main job (``geoprop-fk demo``, ``make demo``): the whole loop on the built-in default.

1. (in the CLI) FK of a few Panda configurations projected with the example camera, and the
   grounding overlay of a rendered tabletop frame (``overlay.png``).
2. Scripted demonstrations of a tabletop task (``demos.zarr``; reused when already there).
3. A GeoProp Diffusion Policy trained on them (``train/``: checkpoints, ``metrics.jsonl``,
   ``loss.png``, the saved policy) - resumable: a cut-off run continues where it stopped.
4. Evaluation of the trained policy and of the same policy untrained, on fixed seeds that no
   demonstration used: success with 95% Wilson intervals, side by side.

The quick setting fits the 2-core CPU machine in minutes; :data:`FULL` is the full setting
(``geoprop-fk demo --full``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .exceptions import GeoPropError


@dataclass(frozen=True)
class MainJobSettings:
    """What the main job collects, trains and evaluates."""

    task: str = "press_button"
    robot: str = "panda"
    demos: int = 20
    image_size: int = 64
    crop: int = 56
    train_steps: int = 800  # ~4-8 min of training on the 2-core VM (its speed varies 60-105 samples/s)
    batch_size: int = 32
    #: 1e-3 for the short quick schedule (the paper's 1e-4 left the noise loss at 0.13 after 800
    #: steps and the policy at 0/20; 1e-3 reached 0.025); the full setting uses the paper's 1e-4.
    lr: float = 1e-3
    episodes: int = 20
    encoder: str = "geoprop"
    #: backbone level of the global token's keypoints (-1: the last; see PolicyConfig)
    global_pool_level: int = -1
    #: what the UNet predicts. "sample" (the clean chunk) for the quick schedule: after 800 steps the
    #: epsilon-trained policy's sampled chunks still scattered 2-3 cm about their mean and it pressed
    #: the button in 2-6 of 20 episodes; the sample-trained one learned the button's position
    #: (BENCHMARKS.md, "Main job", runs 16-18). The full setting keeps Diffusion Policy's epsilon.
    prediction_type: str = "sample"
    seed: int = 0


#: ``geoprop-fk demo``'s flags for the settings (``--train-steps`` for ``train_steps``, ...):
#: field -> (older names of the flag, help).
SETTING_FLAGS: dict[str, tuple[tuple[str, ...], str]] = {
    "demos": ((), "demonstrations to collect"),
    "train_steps": ((), "optimiser steps"),
    "batch_size": ((), "training batch"),
    "global_pool_level": ((), "backbone level the global token's keypoints pool, 0 (stride 4) to -1 (the last)"),
    "prediction_type": ((), "what the UNet predicts: epsilon (the noise) or sample (the clean action chunk)"),
    "episodes": ((), "evaluation episodes per policy"),
    "image_size": (("--policy-size",), "recorded image size of the policy's demos, square"),
    "crop": (("--policy-crop",), "random/centre crop of the policy images"),
}
QUICK = MainJobSettings()
FULL = MainJobSettings(
    demos=50, image_size=96, crop=84, train_steps=6000, batch_size=64, episodes=50, lr=1e-4, prediction_type="epsilon"
)


@dataclass
class MainJobReport:
    trained: Any
    untrained: Any
    train_seconds: float
    policy_dir: Path
    loss_png: Path


def train_config(settings: MainJobSettings, dataset: Path, out: Path, progress: bool) -> Any:
    from .policy import PolicyConfig
    from .training import TrainConfig

    policy = PolicyConfig(
        encoder=settings.encoder,
        camera="front",
        crop_size=(settings.crop, settings.crop),
        global_pool_level=settings.global_pool_level,
        prediction_type=settings.prediction_type,
        action_horizon=16,
        n_action_steps=8,
    )
    return TrainConfig(
        dataset=str(dataset),
        out=str(out),
        policy=policy,
        steps=settings.train_steps,
        batch_size=settings.batch_size,
        lr=settings.lr,
        val_every=max(1, settings.train_steps // 4),
        checkpoint_every=max(1, settings.train_steps // 8),
        log_every=10,
        seed=settings.seed,
        progress=progress,
    )


def heldout_action_error(policy: Any, dataset: Any, max_windows: int = 64) -> float:
    """Mean |executed action - expert action| over (up to ``max_windows``) windows of ``dataset``,
    sampled with fixed noise: an open-loop measure of what the policy learned."""
    import torch

    step = max(1, len(dataset) // max_windows)
    batch = torch.utils.data.default_collate([dataset[i] for i in range(0, len(dataset), step)][:max_windows])
    pred = policy.predict_action(batch, generator=torch.Generator().manual_seed(0))
    expert = torch.as_tensor(batch["action"]).to(pred)
    return float((policy.executed_actions(pred) - policy.executed_actions(expert)).abs().mean())


def run_main_job(
    settings: MainJobSettings = QUICK, out_dir: str | Path = "outputs", n_envs: int = 2, progress: bool = True
) -> MainJobReport:
    """Collect, train, evaluate (trained vs untrained); resumable; prints the comparison."""
    from .evaluation import evaluate_policy
    from .experiment import check_held_out, ensure_demos, train_to_end, untrained_twin
    from .policy import DiffusionPolicy

    if settings.crop > settings.image_size:
        raise GeoPropError(f"crop {settings.crop} is larger than the image size {settings.image_size}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = settings
    dataset = ensure_demos(
        out / "demos.zarr", "tabletop", s.task, s.demos, s.image_size, s.seed, s.robot, progress=progress
    )
    cfg = train_config(settings, dataset, out / "train", progress)
    result = train_to_end(cfg)
    seconds = float("nan") if result is None else result.seconds
    if result is None:
        print(f"main job: reusing the trained policy in {cfg.policy_dir}")
    else:
        print(f"main job: trained {result.steps} steps in {seconds:.0f} s ({result.samples_per_s:.1f} samples/s)")
    untrained, val_ds = untrained_twin(cfg)
    policies = {"untrained": untrained, "trained": DiffusionPolicy.from_pretrained(cfg.policy_dir)}
    results = {}
    for name, policy in policies.items():
        res = evaluate_policy(policy, "tabletop", s.task, s.episodes, n_envs=n_envs, robot=s.robot, progress=progress)
        check_held_out(dataset, res, f"main job ({name})")
        res.to_json(out / f"eval_{name}.json")
        results[name] = res
        lo, hi = res.interval()
        print(
            f"main job: {name:9s} GeoProp policy on {s.task}: {res.successes}/{res.n_episodes} = "
            f"{100 * res.success_rate:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] (95% Wilson)"
        )
    action_error = _action_errors(val_ds, policies)
    report = MainJobReport(results["trained"], results["untrained"], seconds, cfg.policy_dir, cfg.out_dir / "loss.png")
    print(f"main job: loss curve {report.loss_png}, policy {report.policy_dir}")
    summary = {"settings": settings.__dict__, "train_seconds": seconds, "heldout_action_error": action_error}
    summary.update({name: res.to_dict() for name, res in results.items()})
    (out / "main_job.json").write_text(json.dumps(summary, indent=2) + "\n")
    return report


def _action_errors(val_ds: Any, policies: dict[str, Any]) -> dict[str, float]:
    """Open loop on the held-out demonstration episodes (``val_ds``): each policy's executed-action error."""
    if val_ds is None:
        return {}
    errors = {name: heldout_action_error(policy, val_ds) for name, policy in policies.items()}
    print(
        "main job: executed-action error on the held-out demo episode (mean |a - a_expert|, joint units): "
        + ", ".join(f"{name} {error:.4f}" for name, error in errors.items())
    )
    return errors
