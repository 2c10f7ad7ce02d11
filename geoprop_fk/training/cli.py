"""``geoprop-fk train``: options are the fields of :class:`TrainConfig` (draccus), e.g.

    geoprop-fk train --dataset outputs/pick_place.zarr --out outputs/train --steps 2000 \\
        --policy.encoder vanilla --policy.crop_size "[84, 84]"
    geoprop-fk train --config_path run.yaml --resume true

``--config_path`` reads a YAML/JSON config; the command line overrides it. ``geoprop-fk train
--help`` lists every field with its default.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence


def add_parser(sub: argparse._SubParsersAction) -> None:
    """List ``train`` in ``geoprop-fk --help`` (its arguments are parsed by draccus in :func:`run`)."""
    sub.add_parser(
        "train",
        help="train a Diffusion Policy on a demonstration dataset (options: geoprop-fk train --help)",
        add_help=False,
    )


def run(argv: Sequence[str]) -> int:
    """Parse the TrainConfig from ``argv`` (draccus), validate it, train, print a summary."""
    import draccus

    from .config import TrainConfig

    cfg = draccus.parse(config_class=TrainConfig, args=list(argv))
    from .loop import train

    result = train(cfg)
    state = "finished" if result.finished else f"stopped at step {result.steps} (resume with --resume true)"
    val = f", validation loss {result.val_loss:.4f}" if result.val_loss is not None else ""
    print(
        f"train: {state}; {result.steps}/{result.total_steps} steps in {result.seconds:.0f} s "
        f"({result.samples_per_s:.1f} samples/s), loss {result.train_loss:.4f}{val}; policy: {result.policy_dir}"
    )
    return 0
