"""Collect -> train -> evaluate, resumable: the steps ``geoprop-fk demo`` and ``benchmarks/study.py`` run.

- :func:`ensure_demos`: a seed's demonstrations, reused when the dataset there matches.
- :func:`train_to_end`: a run trained to the end of its schedule, resuming a cut-off run of the
  same settings; a finished one is reused.
- :func:`untrained_twin`: the policy a run starts from (its seed's initial weights, the data's
  statistics), built without touching the global random state.
- :func:`check_held_out`: no evaluation episode starts where a demonstration started.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .exceptions import GeoPropError

if TYPE_CHECKING:
    from .training import TrainConfig, TrainResult


def ensure_demos(
    path: Path,
    env: str,
    task: str,
    n: int,
    image_size: int,
    seed: int,
    robot: str | None = None,
    refuse_other: bool = False,
    progress: bool = False,
    marker: bool = False,
    wrist_camera: bool = False,
) -> Path:
    """``n`` demonstrations of ``task`` from seed ``seed`` at ``path``: reused when the dataset there
    holds exactly those, collected (replacing it) otherwise.

    ``refuse_other``: a dataset of another task, size or seed, or with more demos, is refused
    instead of replaced (a study's data is not overwritten by a different setting).
    ``marker``: demonstrations with the robot's ArUco marker on the gripper (a dataset with or
    without one counts as another setting). ``wrist_camera``: also record the robot's eye-in-hand
    camera ``wrist`` (likewise part of the setting).
    """
    from .data import DatasetError, EpisodeStore
    from .sim.collect import collect_demos

    size = [image_size, image_size]
    if path.exists():
        try:
            store = EpisodeStore(path)
            attrs = store.attrs
            held = (attrs.get("task"), list(attrs.get("image_size", [])), attrs.get("seed"))
            same = held == (task, size, seed) and robot in (None, attrs.get("robot"))
            same = same and bool(attrs.get("marker")) == marker
            same = same and ("wrist" in attrs.get("cameras", {})) == wrist_camera
            if same and store.n_episodes == n:
                print(f"{path}: reusing {n} demos", flush=True)
                return path
            if refuse_other and (not same or store.n_episodes > n):
                raise GeoPropError(
                    f"{path} holds {store.n_episodes} {held[0]!r} demos at {held[1]} px from seed {held[2]}; "
                    f"wanted {n} {task!r} demos at {size} from seed {seed}: use another folder or remove it"
                )
            print(f"{path}: {store.n_episodes} demos of other settings or too few; collecting again", flush=True)
        except DatasetError as err:
            print(f"{path} is not usable ({err}); collecting again", flush=True)
    t0 = time.perf_counter()
    chosen = {"robot": robot} if robot is not None else {}  # None: the env's default robot
    size_wh = (image_size, image_size)
    report = collect_demos(
        env,
        task,
        n,
        path,
        image_size=size_wh,
        seed=seed,
        progress=progress,
        overwrite=True,
        marker=marker,
        wrist_camera=wrist_camera,
        **chosen,
    )
    if report.succeeded < n:
        raise GeoPropError(f"the {task} expert gave {report.succeeded} of {n} demos ({report.failed} failed)")
    print(f"{path}: {n} demos from seed {seed} ({report.steps} steps) in {time.perf_counter() - t0:.0f} s", flush=True)
    return path


def train_to_end(cfg: TrainConfig, refuse_other: bool = False) -> TrainResult | None:
    """Train ``cfg``'s run to the end of its schedule; None when it had already finished.

    A checkpoint of the same settings is resumed. One of other settings is trained over afresh,
    or refused with ``refuse_other`` (the error names what differs).
    """
    import torch

    from .training import train
    from .training.loop import config_dict, resume_mismatches

    resume = False
    if cfg.checkpoint_path.is_file():
        ckpt = torch.load(cfg.checkpoint_path, map_location="cpu", weights_only=False)
        changed = resume_mismatches(ckpt["train_config"], config_dict(cfg))
        if changed and refuse_other:
            raise GeoPropError(f"{cfg.checkpoint_path} is from other settings: {'; '.join(changed)}")
        if changed:
            print(f"{cfg.checkpoint_path} is from other settings ({'; '.join(changed)}); training afresh", flush=True)
        resume = not changed
        finished = resume and ckpt["step"] >= ckpt["total_steps"]
        if finished and (cfg.policy_dir / "config.json").is_file():
            return None
    return train(replace(cfg, resume=resume))


def untrained_twin(cfg: TrainConfig) -> tuple[Any, Any]:
    """(the policy ``cfg``'s run starts from, the run's validation windows or None).

    The policy has the same config and data statistics and the initial weights of seed
    ``cfg.seed`` (as :func:`~geoprop_fk.training.train` draws them), in eval mode. The global
    random state is left as it was."""
    import torch

    from .training import build_policy

    with torch.random.fork_rng():
        torch.manual_seed(cfg.seed)
        policy, _, val_ds = build_policy(replace(cfg, resume=False))
    return policy.eval(), val_ds


def check_held_out(dataset: Path, evaluation: Any, label: str = "held-out check") -> None:
    """Refuse an evaluation that shares an initial configuration (object and goal positions, not
    seed labels) with a demonstration of ``dataset``."""
    from .data import EpisodeStore
    from .evaluation.heldout import shared_configs

    store = EpisodeStore(dataset)
    shared = shared_configs(store.episode_configs, [e.initial_config for e in evaluation.episodes])
    if shared:
        seeds = store.episode_seeds
        pairs = ", ".join(f"demo seed {seeds[d]} = eval seed {evaluation.episodes[e].seed}" for d, e in shared[:5])
        raise GeoPropError(f"{label}: {len(shared)} evaluation episodes start where a demonstration did ({pairs})")
