"""``TrainConfig``: one dataclass for a training run, loadable from YAML/JSON with command-line
overrides (draccus, as LeRobot uses): ``geoprop-fk train --config_path run.yaml --steps 2000
--policy.encoder vanilla``. The resolved config is written beside every checkpoint.

Paper defaults: Adam(W) betas (0.95, 0.999), lr 1e-4, weight decay 1e-6, cosine schedule with 10 percent
linear warm-up, batch 64, 100 epochs, EMA of the weights (diffusers' EMAModel, power 0.75).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ..exceptions import GeoPropError
from ..policy import PolicyConfig

PRECISIONS = ("fp32", "bf16")


@dataclass
class TrainConfig:
    """A training run.

    Attributes:
        ``dataset``: a zarr store written by ``geoprop-fk collect`` or a local LeRobotDataset folder.
        ``cameras``: {camera name: camera file} for a LeRobotDataset recorded without geoprop-fk's
            metadata (a real one); with ``policy.robot`` it tells the loop what the images are.
        ``out``: output folder (checkpoints/, policy/, metrics.jsonl, loss.png, train_config.yaml).
        ``policy``: the :class:`PolicyConfig` (``action_dim``, ``state_mode`` and ``robot`` are
            checked against / filled from the dataset).
        ``epochs``: passes over the training windows; ``steps`` (> 0) overrides it.
        ``batch_size``: per process.
        lr, betas, weight_decay, warmup_ratio: AdamW with cosine decay after a linear warm-up.
        ema_power, ema_max_decay: EMA warm-up schedule (DP: 0.75, 0.9999); the saved policy
            holds the EMA weights.
        ``val_episodes``: episodes held out for the validation loss (the last ones; 0 = none).
        val_every, log_every, checkpoint_every: in optimiser steps.
        ``precision``: ``fp32`` (the default: on the 2-core CPU bf16 autocast was not faster at the
            CPU setting, 0.87-1.00x of fp32 speed, see BENCHMARKS.md) or ``bf16`` (autocast; FK and projection
            stay in full precision).
        ``channels_last``: memory format of the images and backbone.
        ``num_workers``: DataLoader workers (0 = load in the training process).
        ``seed``: seeds the weights, the data order, the crops and the noise.
        ``resume``: continue from ``out/checkpoints/last.pt`` (the same schedule).
        ``stop_after_steps``: stop (with a checkpoint) once this many steps are done in total,
            without changing the schedule - a run cut into pieces that ``resume`` continues.
        ``progress``: show a progress bar.
        ``extrinsic_drift_cm_deg``: train-time extrinsic augmentation ``(translation_cm, rotation_deg)``:
            every training sample's EE is projected with its own randomly drifted camera (translation
            of norm uniform in [0, translation_cm] in a random direction, rotation of angle uniform in
            [0, rotation_deg] about a random axis, in the camera frame); the images are unchanged,
            as in the test-time drift protocol. None (default): no augmentation. Encoders that do
            not project (Vanilla, No-Proprio) are unaffected.
    """

    dataset: str = "outputs/pick_place.zarr"  # zarr store written by geoprop-fk collect, or a local LeRobotDataset
    # camera name -> camera file, for a LeRobotDataset without geoprop-fk metadata
    cameras: dict[str, str] = field(default_factory=dict)
    out: str = "outputs/train"  # output folder: checkpoints/, policy/, metrics.jsonl, loss.png
    policy: PolicyConfig = field(
        default_factory=PolicyConfig
    )  # the policy (encoder, backbone, horizons, UNet, schedule)
    epochs: int = 100  # passes over the training windows (steps > 0 overrides)
    steps: int = 0  # optimiser steps (0: from epochs)
    batch_size: int = 64  # windows per step and process
    lr: float = 1e-4  # AdamW learning rate
    betas: tuple[float, float] = (0.95, 0.999)  # AdamW betas
    weight_decay: float = 1e-6  # AdamW weight decay
    warmup_ratio: float = 0.1  # fraction of the steps with linear warm-up before the cosine decay
    ema_power: float = 0.75  # EMA warm-up power (DP: 0.75)
    ema_max_decay: float = 0.9999  # EMA maximum decay
    val_episodes: int = 1  # last episodes held out for the validation loss
    val_every: int = 200  # steps between validation losses
    log_every: int = 10  # steps between metrics lines
    checkpoint_every: int = 500  # steps between checkpoints
    precision: str = "fp32"  # fp32 | bf16 (autocast; geometry stays fp32)
    channels_last: bool = False  # channels_last memory format for the backbone
    num_workers: int = 0  # DataLoader workers (0: in process)
    seed: int = 0  # seeds weights, data order, crops and noise
    resume: bool = False  # continue from out/checkpoints/last.pt
    stop_after_steps: int = 0  # stop with a checkpoint after this many steps in total (0: never); resume continues
    progress: bool = True  # show a progress bar
    extrinsic_drift_cm_deg: tuple[float, float] | None = None  # random camera drifts while training (cm, deg)

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise GeoPropError(f"unknown precision {self.precision!r}; choose one of {PRECISIONS}")
        for name in ("batch_size", "log_every", "val_every", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise GeoPropError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.epochs < 1 and self.steps < 1:
            raise GeoPropError(f"train for epochs >= 1 or steps >= 1, got epochs={self.epochs}, steps={self.steps}")
        if not 0.0 <= self.warmup_ratio < 1.0:
            raise GeoPropError(f"warmup_ratio must be in [0, 1), got {self.warmup_ratio}")
        if self.lr <= 0:
            raise GeoPropError(f"lr must be > 0, got {self.lr}")
        if self.extrinsic_drift_cm_deg is not None:
            drift = tuple(float(v) for v in self.extrinsic_drift_cm_deg)
            if len(drift) != 2 or not all(math.isfinite(v) and v >= 0 for v in drift):
                raise GeoPropError(
                    "extrinsic_drift_cm_deg must be (translation_cm, rotation_deg), both finite and >= 0, "
                    f"got {self.extrinsic_drift_cm_deg!r}"
                )
            self.extrinsic_drift_cm_deg = drift  # type: ignore[assignment]
        for name in ("val_episodes", "stop_after_steps", "steps", "num_workers"):
            if getattr(self, name) < 0:
                raise GeoPropError(f"{name} must be >= 0, got {getattr(self, name)}")

    @property
    def out_dir(self) -> Path:
        return Path(self.out)

    @property
    def checkpoint_path(self) -> Path:
        return self.out_dir / "checkpoints" / "last.pt"

    @property
    def policy_dir(self) -> Path:
        return self.out_dir / "policy"
