"""The training loop (``geoprop-fk train``): one process on a CPU up to many GPUs with Accelerate.

- Data: :class:`DemoWindowDataset` windows of the training episodes (the last
  ``val_episodes`` episodes are held out for the validation loss). The data order is a seeded
  permutation per epoch, split across processes; the crops and the diffusion noise of a step come
  from a generator seeded by (seed, process, step). So a resumed run repeats exactly what the
  uninterrupted one would have done.
- Extrinsic augmentation (``extrinsic_drift_cm_deg``): each training sample's EE is projected
  with its own randomly drifted camera (seeded by (seed, process, step) too); the images stay.
  The drifted extrinsics go in as the batch's per-sample ``T_cam_world`` (B, 4, 4), which the
  policy hands to the encoder's ``extrinsics`` (state MLPs still read the true state).
- Optimisation: AdamW, cosine schedule with linear warm-up (diffusers' ``get_scheduler``), EMA
  of the weights (diffusers' ``EMAModel``), bf16 autocast on request.
- Outputs in ``out/``: ``checkpoints/last.pt`` (weights, EMA, optimiser, scheduler, step, the
  resolved config; written atomically), ``metrics.jsonl`` (TensorBoard too when installed),
  ``loss.png``, ``train_config.yaml`` and ``policy/`` (the EMA policy, ``save_pretrained``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ..atomic_files import replace_folder, temporary_folder_beside, write_file_atomically, write_text_atomically
from ..camera import Camera
from ..camera.drift import sample_drifts
from ..data import DatasetError, DemoWindowDataset, EpisodeStore, normaliser_stats
from ..data.lerobot_format import open_episode_source
from ..exceptions import GeoPropError
from ..policy import DiffusionPolicy, PolicyConfig
from ..policy.config import STATE_MODE_OF_ENV
from ..policy.diffusion import EXTRINSICS_KEY
from ..policy.observation import cartesian_proprio, proprio_range
from .config import TrainConfig


@dataclass
class TrainResult:
    """What a run produced. ``policy_dir`` holds the policy to use (the EMA of the weights, as
    Diffusion Policy evaluates); ``policy`` is this process's model with its raw training weights,
    which act differently: load ``DiffusionPolicy.from_pretrained(result.policy_dir)`` to act."""

    policy_dir: Path | None
    steps: int
    total_steps: int
    train_loss: float
    val_loss: float | None
    seconds: float
    samples_per_s: float
    finished: bool
    policy: DiffusionPolicy | None = None  # this process's trained policy (training weights, not EMA)


# ---------------------------------------------------------------------------- set-up
def resolve_policy_config(config: PolicyConfig, store: EpisodeStore) -> PolicyConfig:
    """Fill ``state_mode``, ``robot``, ``camera`` and ``action_dim`` from the dataset; refuse a
    dataset that does not match the config (naming the file and the mismatch)."""
    attrs = store.attrs
    cameras = sorted(attrs.get("cameras", {}))
    if not cameras:
        raise DatasetError(f"{store.path}: the dataset records no camera calibration (attrs['cameras'])")
    wanted = config.camera_names or (cameras[0],)
    missing = [name for name in wanted if name not in cameras]
    if missing:
        raise DatasetError(f"{store.path}: no camera {missing[0]!r} in the dataset; it has {cameras}")
    camera = wanted[0]
    action_dim = int(np.prod(store.array("action").shape[1:]))
    if config.action_dim is not None and config.action_dim != action_dim:
        raise DatasetError(
            f"{store.path}: actions have {action_dim} values but the config says action_dim={config.action_dim}"
        )
    env = attrs.get("env", "tabletop")
    updates: dict[str, Any] = {"camera": camera, "action_dim": action_dim}
    if env == "metaworld":
        if config.state_mode == "joint" and config.robot is not None:
            raise DatasetError(
                f"{store.path} is a MetaWorld dataset (EE-delta actions, Cartesian state) but the config asks for "
                f"joint states of robot {config.robot!r}; use policy.state_mode=cartesian"
            )
        updates.update(state_mode=STATE_MODE_OF_ENV[env], robot=None)
        if "ee_quat_wxyz" not in store.keys:
            raise DatasetError(
                f"{store.path} has no 'ee_quat_wxyz' (the hand orientation the proprio vector carries); "
                "collect it again with this version (geoprop-fk collect --env metaworld ...)"
            )
    elif config.state_mode == "cartesian":  # EE position/orientation/gripper from the recorded keys
        updates["robot"] = None
    else:
        robot = attrs.get("robot")
        if config.robot is not None and robot is not None and Path(str(config.robot)).stem != robot:
            raise DatasetError(
                f"{store.path} was recorded with robot {robot!r} but the config says robot={config.robot!r}"
            )
        updates["robot"] = config.robot or robot
        if updates["robot"] is None:
            raise DatasetError(f"{store.path}: the dataset names no robot; set policy.robot")
    return replace(config, **updates)


def _check_joint_order(policy: DiffusionPolicy, store: EpisodeStore) -> None:
    robot = policy.encoder.robot
    names = store.attrs.get("joint_names")
    if robot is not None and names is not None and list(names) != list(robot.joint_names):
        raise DatasetError(
            f"{store.path}: joint order {list(names)} differs from robot {robot.name}'s {list(robot.joint_names)}"
        )


def proprio_stats(policy: DiffusionPolicy, dataset: DemoWindowDataset) -> dict[str, np.ndarray]:
    """Min/max of the proprio vector (A*8,) over the dataset's frames."""
    rows = np.array([t for t, *_ in dataset.index])  # one sample per frame of its episodes
    if policy.config.state_mode == "joint":
        assert policy.encoder.robot is not None
        p = policy.encoder.robot.proprio(torch.as_tensor(dataset.data["qpos"][rows], dtype=torch.float32))
    else:
        pos, quat, grip = (
            torch.as_tensor(dataset.data[key][rows], dtype=torch.float32)
            for key in (policy.config.ee_position_key, "ee_quat_wxyz", "gripper")
        )
        p = cartesian_proprio(pos, quat, grip, batch_dims=1)
    low, high = proprio_range(p)
    return {"min": low.numpy(), "max": high.numpy()}


def build_policy(cfg: TrainConfig) -> tuple[DiffusionPolicy, DemoWindowDataset, DemoWindowDataset | None]:
    """The policy (normalisation set from the training episodes) and the train/val datasets."""
    # A zarr store or a local LeRobotDataset (a real one needs policy.robot and cameras; see open_episode_source).
    store = open_episode_source(cfg.dataset, robot=cfg.policy.robot, cameras=cfg.cameras or None)
    pcfg = resolve_policy_config(cfg.policy, store)
    rig = {name: Camera.from_dict(store.attrs["cameras"][name]) for name in pcfg.camera_names}
    camera = rig[pcfg.camera]
    policy = DiffusionPolicy(pcfg, camera if len(rig) == 1 else rig)
    _check_joint_order(policy, store)
    n = store.n_episodes
    n_val = min(cfg.val_episodes, n - 1)
    if n_val < cfg.val_episodes:
        warnings.warn(
            f"val_episodes={cfg.val_episodes} but {store.path} has {n} episode(s): holding out {n_val} for the "
            "validation loss" + (" (none: no validation loss)" if n_val == 0 else ""),
            stacklevel=3,
        )
    train_eps, val_eps = list(range(n - n_val)), list(range(n - n_val, n))
    size = tuple(store.attrs.get("image_size", camera.size))
    crop = pcfg.crop_size
    ref = pcfg.image_size or size
    if crop is not None and (crop[0] > ref[0] or crop[1] > ref[1]):
        raise GeoPropError(f"policy.crop_size {crop} is larger than the images {tuple(ref)} of {store.path}")

    train_ds = policy.demo_windows(store, train_eps)  # the store opened (its videos decoded) once for both
    val_ds = policy.demo_windows(store, val_eps) if val_eps else None
    if pcfg.uses_relative_actions:
        policy.set_action_stats(normaliser_stats(train_ds.action_offsets("qpos")))
    else:
        policy.set_action_stats(train_ds.stats["action"])
    if policy.encoder.uses_state:
        stats = proprio_stats(policy, train_ds)
        policy.encoder.set_state_normalisation(stats["min"], stats["max"])
    return policy, train_ds, val_ds


def epoch_batches(n: int, batch_size: int, world: int, rank: int, seed: int, epoch: int) -> list[list[int]]:
    """This process's batches of one epoch: a seeded permutation (the same on every process) cut
    into ``world * batch_size`` blocks (drop-last; repeated when n is smaller than one block)."""
    gen = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    perm = torch.randperm(n, generator=gen)
    block = batch_size * world
    if n < block:
        perm = perm.repeat(math.ceil(block / n))
    steps = len(perm) // block
    return [perm[s * block + rank * batch_size : s * block + (rank + 1) * batch_size].tolist() for s in range(steps)]


def step_generator(seed: int, rank: int, step: int) -> torch.Generator:
    """The generator of one step's crops and noise (no state to save: resume is exact)."""
    return torch.Generator().manual_seed((seed * 7919 + rank) * 1_000_033 + step)


def extrinsic_drift_batch(
    policy: DiffusionPolicy, batch: dict[str, Any], drift_cm_deg: tuple[float, float] | None, rng: np.random.Generator
) -> dict[str, Any]:
    """``batch`` with per-sample extrinsics ``T_cam_world`` (B, 4, 4): the policy's camera under
    its own random drift of ``drift_cm_deg`` = (max translation cm, max rotation deg) for every
    sample (the batch itself for None, zero drift, or encoders that do not project)."""
    if drift_cm_deg is None or not policy.encoder.uses_camera or max(drift_cm_deg) <= 0:
        return batch
    camera = policy.nominal_camera
    drifts = sample_drifts(len(batch["action"]), drift_cm_deg[0] / 100.0, drift_cm_deg[1], rng, magnitudes="uniform")
    return {**batch, EXTRINSICS_KEY: torch.stack([d.apply(camera).T_cam_world.detach().double() for d in drifts])}


def drift_rng(seed: int, rank: int, step: int) -> np.random.Generator:
    """The generator of one step's extrinsic drifts (no state to save: resume is exact)."""
    return np.random.default_rng([seed, rank, step, 0xD21F7])


# ---------------------------------------------------------------------------- files
def _save_policy_atomically(policy: DiffusionPolicy, directory: Path) -> None:
    tmp = temporary_folder_beside(directory)
    try:
        policy.save_pretrained(tmp)
        replace_folder(tmp, directory)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _json_lines(path: Path) -> list[dict[str, Any]]:
    """The parsable lines of a JSONL file (a line torn by an interruption is skipped)."""
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


#: TrainConfig fields a resumed run may change (they do not change what the run computes).
RESUMABLE_CHANGES = (
    "resume",
    "stop_after_steps",
    "progress",
    "num_workers",
    "log_every",
    "val_every",
    "checkpoint_every",
)


#: TrainConfig fields that say where a run is, not what it computes (a run folder may be moved).
LOCATION_FIELDS = ("out",)


def _same_file(a: Any, b: Any) -> bool:
    """Whether two path strings name one file (``outputs/x.zarr`` and ``./outputs/x.zarr``)."""
    try:
        return Path(str(a)).resolve() == Path(str(b)).resolve()
    except (OSError, RuntimeError):
        return False


def resume_mismatches(saved: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """Fields of the resolved config that differ between a checkpoint and this run: dotted keys
    inside nested configs (``policy.encoder: 'geoprop' -> 'vanilla'``); the dataset compared as
    a file, the run folder's own location not at all."""
    keys = sorted((set(saved) | set(current)) - set(RESUMABLE_CHANGES) - set(LOCATION_FIELDS))
    changes = []
    for key in keys:
        old, new = saved.get(key), current.get(key)
        if old == new or (key == "dataset" and old and new and _same_file(old, new)):
            continue
        if isinstance(old, dict) and isinstance(new, dict):
            changes += [
                f"{key}.{k}: {old.get(k)!r} -> {new.get(k)!r}"
                for k in sorted(set(old) | set(new))
                if old.get(k) != new.get(k)
            ]
        else:
            changes.append(f"{key}: {old!r} -> {new!r}")
    return changes


def config_dict(cfg: TrainConfig) -> dict[str, Any]:
    import draccus

    return draccus.encode(cfg)


#: What the training loss measures, per ``PolicyConfig.prediction_type`` (the loss plot's label).
LOSS_LABEL = {"epsilon": "noise MSE", "sample": "clean-chunk MSE"}


def write_loss_plot(metrics_path: Path, png: Path, prediction_type: str = "epsilon") -> Path | None:
    """Loss curves (train, validation) from metrics.jsonl as a PNG; the label names what the UNet
    predicts (``prediction_type``)."""
    if not metrics_path.is_file():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _json_lines(metrics_path)
    train = [(r["step"], r["loss"]) for r in rows if "loss" in r]
    val = [(r["step"], r["val_loss"]) for r in rows if "val_loss" in r]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    if train:
        ax.plot(*zip(*train, strict=True), label=f"train ({LOSS_LABEL.get(prediction_type, prediction_type)})", lw=1)
    if val:
        ax.plot(*zip(*val, strict=True), "o-", label="validation (EMA weights)", ms=3)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png


class _Metrics:
    """metrics.jsonl (and TensorBoard when installed), kept consistent across resumes."""

    def __init__(self, out: Path, resume_step: int | None, enabled: bool) -> None:
        self.path = out / "metrics.jsonl"
        self.enabled = enabled
        self.tb = None
        if not enabled:
            return
        out.mkdir(parents=True, exist_ok=True)
        if resume_step is None:
            self.path.write_text("")
        elif self.path.is_file():  # drop lines past the checkpoint and a torn last line (an interruption)
            keep = [row for row in _json_lines(self.path) if row["step"] <= resume_step]
            write_text_atomically(self.path, "".join(json.dumps(row) + "\n" for row in keep))
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out / "tensorboard"))
        except ImportError:
            self.tb = None

    def log(self, row: dict[str, Any]) -> None:
        if not self.enabled:
            return
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if self.tb is not None:
            for key, value in row.items():
                if key != "step" and isinstance(value, (int, float)):
                    self.tb.add_scalar(key, value, row["step"])

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


# ---------------------------------------------------------------------------- the loop
@torch.no_grad()
def validation_loss(
    policy: DiffusionPolicy, dataset: DemoWindowDataset, batch_size: int, seed: int, autocast: Any
) -> float:
    """Mean loss over (up to 8 batches of) the held-out windows, fixed noise."""
    policy.eval()
    losses, n = [], len(dataset)
    for k, start in enumerate(range(0, min(n, 8 * batch_size), batch_size)):
        batch = torch.utils.data.default_collate([dataset[i] for i in range(start, min(start + batch_size, n))])
        with autocast():
            losses.append(float(policy.compute_loss(batch, step_generator(seed, 10_000, k))))
    policy.train()
    return float(np.mean(losses))


def _checked_checkpoint(cfg: TrainConfig, total: int, world: int, windows: int) -> dict[str, Any]:
    """The checkpoint to resume from, refused when resuming would not repeat its run."""
    ckpt = torch.load(cfg.checkpoint_path, map_location="cpu", weights_only=False)
    if ckpt["total_steps"] != total:
        raise GeoPropError(
            f"{cfg.checkpoint_path} was written for a {ckpt['total_steps']}-step schedule, this config has {total} steps"
        )
    changed = resume_mismatches(ckpt["train_config"], config_dict(cfg))
    if ckpt.get("world", world) != world:
        changed.append(f"processes: {ckpt['world']} -> {world}")
    if ckpt.get("dataset_windows", windows) != windows:
        changed.append(f"training windows: {ckpt['dataset_windows']} -> {windows} (the dataset changed)")
    if changed:
        raise GeoPropError(
            f"--resume: {cfg.checkpoint_path} is from a different run; resuming would not repeat it: "
            + "; ".join(changed)
        )
    return ckpt


@contextmanager
def _stop_on_interrupt(enabled: bool) -> Iterator[list[bool]]:
    """A first Ctrl-C (SIGINT) sets the flag the loop checks after each whole step, so the run
    stops there with a checkpoint that ``--resume`` continues (nothing since the last periodic
    checkpoint is lost); a second one interrupts at once. Only a single-process run in the main
    thread (processes stopping at different steps would wait for each other forever)."""
    requested = [False]
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield requested
        return
    previous, trainer = signal.getsignal(signal.SIGINT), os.getpid()

    def handler(signum: int, frame: Any) -> None:
        if os.getpid() != trainer:  # a forked data-loader worker: it serves batches until the loop stops
            return
        if requested[0]:
            signal.signal(signal.SIGINT, previous)
            raise KeyboardInterrupt
        requested[0] = True
        print(
            "\ntrain: interrupted; stopping after this step with a checkpoint (Ctrl-C again to stop at once)",
            file=sys.stderr,
            flush=True,
        )

    signal.signal(signal.SIGINT, handler)
    try:
        yield requested
    finally:
        signal.signal(signal.SIGINT, previous)


def _batches_until_interrupted(batches: Iterator[Any], interrupted: list[bool]) -> Iterator[Any]:
    """``batches`` until they end, or until the data loader's workers stop after the interrupt
    flag is set (forked workers ignore the Ctrl-C, spawned ones exit on it; the step that batch
    was for never started)."""
    while True:
        try:
            batch = next(batches)
        except StopIteration:
            return
        except RuntimeError:
            if interrupted[0]:
                return
            raise
        yield batch


@contextmanager
def _ema_weights(ema: Any, policy: DiffusionPolicy) -> Iterator[None]:
    """The policy holds the EMA weights inside the block, its training weights again after it."""
    ema.store(policy.parameters())
    ema.copy_to(policy.parameters())
    try:
        yield
    finally:
        ema.restore(policy.parameters())


def _optimisation(cfg: TrainConfig, policy: DiffusionPolicy, total: int) -> dict[str, Any]:
    """AdamW, diffusers' cosine schedule with warm-up and EMA of the weights, by checkpoint name."""
    from diffusers.optimization import get_scheduler
    from diffusers.training_utils import EMAModel

    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay)
    scheduler = get_scheduler(
        "cosine", optimizer, num_warmup_steps=int(cfg.warmup_ratio * total), num_training_steps=total
    )
    ema = EMAModel(policy.parameters(), decay=cfg.ema_max_decay, use_ema_warmup=True, power=cfg.ema_power)
    return {"optimizer": optimizer, "scheduler": scheduler, "ema": ema}


def _write_train_config(cfg: TrainConfig) -> None:
    import draccus

    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    with (cfg.out_dir / "train_config.yaml").open("w") as f:
        draccus.dump(cfg, f)


def _log_row(cfg: TrainConfig, step: int, epoch: int, stop_at: int, loss: float, lr: float, rate: float) -> dict:
    """The metrics.jsonl row of ``step`` (empty between ``log_every`` steps)."""
    if step % cfg.log_every and step != stop_at:
        return {}
    return {"step": step, "epoch": epoch, "loss": loss, "lr": lr, "samples_per_s": rate}


@dataclass
class _Run:
    """A run about to train: its policy, data, schedule, optimisation state and first step."""

    policy: DiffusionPolicy
    train_ds: DemoWindowDataset
    val_ds: DemoWindowDataset | None
    parts: dict[str, Any]  # what a checkpoint holds, by name: policy, optimizer, scheduler, ema
    total: int
    steps_per_epoch: int
    step: int


def _start_run(cfg: TrainConfig, world: int, rank: int) -> _Run:
    """Build the policy and its optimisation (seed ``cfg.seed``), resuming from the checkpoint."""
    if cfg.resume and not cfg.checkpoint_path.is_file():
        raise GeoPropError(f"--resume: no checkpoint at {cfg.checkpoint_path} (train without --resume first)")
    torch.manual_seed(cfg.seed)
    policy, train_ds, val_ds = build_policy(cfg)
    if cfg.channels_last:
        policy.encoder.backbone.to(memory_format=torch.channels_last)
    steps_per_epoch = len(epoch_batches(len(train_ds), cfg.batch_size, world, rank, cfg.seed, 0))
    total = cfg.steps if cfg.steps > 0 else cfg.epochs * steps_per_epoch
    parts: dict[str, Any] = {"policy": policy, **_optimisation(cfg, policy, total)}
    step = 0
    if cfg.resume:
        ckpt = _checked_checkpoint(cfg, total, world, len(train_ds))
        for name, part in parts.items():
            part.load_state_dict(ckpt[name])
        step = int(ckpt["step"])
    return _Run(policy, train_ds, val_ds, parts, total, steps_per_epoch, step)


def train(cfg: TrainConfig) -> TrainResult:
    """Train a policy as ``cfg`` says; resumable (``cfg.resume``) and interruptible
    (``cfg.stop_after_steps``). Launch with ``accelerate launch`` / ``torchrun`` for several
    processes (DDP; gloo on CPUs)."""
    from accelerate import Accelerator, DistributedDataParallelKwargs

    accelerator = Accelerator(
        cpu=not torch.cuda.is_available(), kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)]
    )
    rank, world, main = accelerator.process_index, accelerator.num_processes, accelerator.is_main_process
    out = cfg.out_dir
    run = _start_run(cfg, world, rank)
    train_ds, val_ds, total, step = run.train_ds, run.val_ds, run.total, run.step
    if main and cfg.batch_size * world > len(train_ds):
        warnings.warn(
            f"batch_size {cfg.batch_size} x {world} process(es) is more than the {len(train_ds)} training windows: "
            "every batch repeats windows",
            stacklevel=2,
        )
    if main and cfg.progress:
        val_note = f"{len(val_ds)} validation windows" if val_ds is not None else "no validation episodes"
        print(
            f"train: {len(train_ds)} training windows, {val_note}; {total} steps of batch {cfg.batch_size} "
            f"({total / run.steps_per_epoch:.1f} epochs)" + (f", resuming at step {step}" if step else ""),
            flush=True,
        )
    scheduler, ema = run.parts["scheduler"], run.parts["ema"]
    ema.to(accelerator.device)
    model, optimizer = accelerator.prepare(run.policy, run.parts["optimizer"])
    unwrapped: DiffusionPolicy = accelerator.unwrap_model(model)
    parts = {**run.parts, "policy": unwrapped, "optimizer": optimizer}  # what a checkpoint saves
    autocast = partial(torch.autocast, accelerator.device.type, dtype=torch.bfloat16, enabled=cfg.precision == "bf16")
    metrics = _Metrics(out, step if cfg.resume else None, main)
    if main:
        _write_train_config(cfg)

    def checkpoint() -> None:
        if main:
            saved = {name: part.state_dict() for name, part in parts.items()}
            saved.update(step=step, total_steps=total, train_config=config_dict(cfg), world=world)
            saved.update(policy_config=unwrapped.config.to_dict(), dataset_windows=len(train_ds))
            write_file_atomically(cfg.checkpoint_path, lambda tmp: torch.save(saved, tmp))
        accelerator.wait_for_everyone()

    stop_at = min(total, cfg.stop_after_steps) if cfg.stop_after_steps else total
    bar = tqdm(total=total, initial=step, desc=f"train {unwrapped.config.encoder}", disable=not (main and cfg.progress))
    t0, samples, last_loss, val = time.perf_counter(), 0, float("nan"), None
    model.train()
    with _stop_on_interrupt(world == 1) as interrupted:
        while step < stop_at:
            epoch, offset = divmod(step, run.steps_per_epoch)
            batches = epoch_batches(len(train_ds), cfg.batch_size, world, rank, cfg.seed, epoch)[offset:]
            # pinned host memory makes the copies to a GPU asynchronous; on a CPU-only machine it is moot
            pin = torch.cuda.is_available()
            loader = torch.utils.data.DataLoader(
                train_ds, batch_sampler=batches, num_workers=cfg.num_workers, pin_memory=pin
            )
            for batch in _batches_until_interrupted(iter(loader), interrupted):
                batch = extrinsic_drift_batch(
                    unwrapped, batch, cfg.extrinsic_drift_cm_deg, drift_rng(cfg.seed, rank, step)
                )
                with autocast():
                    loss = model(batch, step_generator(cfg.seed, rank, step))
                accelerator.backward(loss)
                optimizer.step()
                scheduler.step()
                optimizer.zero_grad(set_to_none=True)
                ema.step(unwrapped.parameters())
                step += 1
                samples += len(batch["action"]) * world
                last_loss = float(loss.detach())
                rate = samples / max(time.perf_counter() - t0, 1e-9)
                bar.update(1)
                bar.set_postfix(loss=f"{last_loss:.4f}", samples_s=f"{rate:.1f}")
                row = _log_row(cfg, step, epoch, stop_at, last_loss, scheduler.get_last_lr()[0], rate)
                if main and val_ds is not None and (step % cfg.val_every == 0 or step == total):
                    with _ema_weights(ema, unwrapped):
                        val = validation_loss(unwrapped, val_ds, cfg.batch_size, cfg.seed, autocast)
                    row = {**(row or {"step": step, "epoch": epoch}), "val_loss": val}
                if row:
                    metrics.log(row)
                if step % cfg.checkpoint_every == 0 and step < stop_at:
                    checkpoint()
                if step >= stop_at or interrupted[0]:  # the checkpoint after the loop is this step's
                    break
            if interrupted[0]:
                break
    bar.close()
    checkpoint()
    seconds = time.perf_counter() - t0
    if main:
        with _ema_weights(ema, unwrapped):
            _save_policy_atomically(unwrapped, cfg.policy_dir)
        write_loss_plot(metrics.path, out / "loss.png", cfg.policy.prediction_type)
    metrics.close()
    accelerator.wait_for_everyone()
    policy_dir, rate = cfg.policy_dir if main else None, samples / max(seconds, 1e-9)
    return TrainResult(policy_dir, step, total, last_loss, val, seconds, rate, step >= total, unwrapped)
