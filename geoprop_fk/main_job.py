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
from dataclasses import dataclass, replace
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


def _demos(settings: MainJobSettings, path: Path, progress: bool) -> Path:
    """Collect the demonstrations unless a matching complete dataset is already there."""
    from .data import DatasetError, EpisodeStore
    from .sim.collect import collect_demos

    size = [settings.image_size, settings.image_size]
    if path.exists():
        try:
            store = EpisodeStore(path)
            attrs = store.attrs
            if (
                attrs.get("task") == settings.task
                and attrs.get("robot") == settings.robot
                and list(attrs.get("image_size", [])) == size
                and store.n_episodes >= settings.demos
            ):
                print(f"main job: reusing {path} ({store.n_episodes} demos)")
                return path
        except DatasetError as err:
            print(f"main job: {path} is not usable ({err}); collecting again")
    report = collect_demos(
        "tabletop",
        settings.task,
        settings.demos,
        path,
        image_size=(settings.image_size, settings.image_size),
        seed=settings.seed,
        robot=settings.robot,
        progress=progress,
        overwrite=True,
    )
    print(f"main job: {report.succeeded} demos ({report.steps} steps) in {report.seconds:.0f} s -> {report.path}")
    return report.path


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
    from .policy import DiffusionPolicy
    from .training import build_policy, train
    from .training.loop import config_dict, resume_mismatches

    if settings.crop > settings.image_size:
        raise GeoPropError(f"crop {settings.crop} is larger than the image size {settings.image_size}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dataset = _demos(settings, out / "demos.zarr", progress)
    cfg = train_config(settings, dataset, out / "train", progress)
    done = cfg.policy_dir / "config.json"
    if cfg.checkpoint_path.is_file():
        import torch

        ckpt = torch.load(cfg.checkpoint_path, map_location="cpu", weights_only=False)
        changed = resume_mismatches(ckpt["train_config"], config_dict(cfg))
        if changed:  # another setting's run: train afresh rather than reuse or resume it
            print(f"main job: {cfg.checkpoint_path} is from other settings ({'; '.join(changed)}); training afresh")
        same = not changed and ckpt["total_steps"] == settings.train_steps
        finished = same and ckpt["step"] >= ckpt["total_steps"] and done.is_file()
        cfg = replace(cfg, resume=same and not finished)
    else:
        finished = False
    if finished:
        print(f"main job: reusing the trained policy in {cfg.policy_dir}")
        seconds = float("nan")
    else:
        result = train(cfg)
        seconds = result.seconds
        print(f"main job: trained {result.steps} steps in {seconds:.0f} s ({result.samples_per_s:.1f} samples/s)")
    trained = DiffusionPolicy.from_pretrained(cfg.policy_dir)
    import torch

    torch.manual_seed(settings.seed)  # the training run's initial weights
    untrained, _, val_ds = build_policy(replace(cfg, resume=False))  # same config and statistics, untrained
    untrained.eval()
    action_error = {}
    if val_ds is not None:  # open loop on the held-out demonstrations: how far from the expert's actions
        action_error = {
            "untrained": heldout_action_error(untrained, val_ds),
            "trained": heldout_action_error(trained, val_ds),
        }
    results = {}
    for name, policy in (("untrained", untrained), ("trained", trained)):
        res = evaluate_policy(
            policy, "tabletop", settings.task, settings.episodes, n_envs=n_envs, robot=settings.robot, progress=progress
        )
        res.to_json(out / f"eval_{name}.json")
        results[name] = res
    report = MainJobReport(results["trained"], results["untrained"], seconds, cfg.policy_dir, cfg.out_dir / "loss.png")
    for name in ("untrained", "trained"):
        res = results[name]
        lo, hi = res.interval()
        print(
            f"main job: {name:9s} GeoProp policy on {settings.task}: {res.successes}/{res.n_episodes} = "
            f"{100 * res.success_rate:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] (95% Wilson)"
        )
    if action_error:
        print(
            f"main job: executed-action error on the held-out demo episode (mean |a - a_expert|, joint units): "
            f"untrained {action_error['untrained']:.4f}, trained {action_error['trained']:.4f}"
        )
    print(f"main job: loss curve {report.loss_png}, policy {report.policy_dir}")
    (out / "main_job.json").write_text(
        json.dumps(
            {
                "settings": settings.__dict__,
                "train_seconds": seconds,
                "heldout_action_error": action_error,
                "trained": results["trained"].to_dict(),
                "untrained": results["untrained"].to_dict(),
            },
            indent=2,
        )
        + "\n"
    )
    return report
