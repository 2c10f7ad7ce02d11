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
from typing import Any


def add_parser(sub: argparse._SubParsersAction) -> None:
    """List ``train`` in ``geoprop-fk --help`` (its arguments are parsed by draccus in :func:`run`)."""
    sub.add_parser(
        "train",
        help="train a Diffusion Policy on a demonstration dataset (options: geoprop-fk train --help)",
        add_help=False,
    )


def _flags_with_values(argv: list[str], flags: set[str]) -> list[str]:
    """``--resume`` alone (at the end or before another option) -> ``--resume true``: draccus
    reads a bool field only with a value."""
    out = []
    for i, token in enumerate(argv):
        out.append(token)
        if token in flags and (i + 1 == len(argv) or argv[i + 1].startswith("--")):
            out.append("true")
    return out


def parse_config(argv: Sequence[str]) -> Any:
    """The TrainConfig of ``argv``; a bad value is one GeoPropError naming it (draccus wraps the
    config's own check in ParsingError and a type error in DecodingError, each with a traceback)."""
    import dataclasses

    import draccus
    from draccus.utils import DecodingError, ParsingError

    from ..exceptions import GeoPropError
    from .config import TrainConfig

    bools = {f"--{f.name}" for f in dataclasses.fields(TrainConfig) if f.type in (bool, "bool")}
    try:
        return draccus.parse(config_class=TrainConfig, args=_flags_with_values(list(argv), bools))
    except DecodingError as err:
        text = " ".join(str(err).split())
        raise GeoPropError(f'{text} (a tuple or list is written as "[84, 84]")') from None
    except ParsingError as err:
        cause = err.__cause__ or err.__context__
        while cause is not None and not isinstance(cause, GeoPropError):
            cause = cause.__cause__ or cause.__context__
        raise (cause if cause is not None else GeoPropError(" ".join(str(err).split()))) from None
    except FileNotFoundError as err:
        raise GeoPropError(f"--config_path: {err.filename}: no such file") from None


def run(argv: Sequence[str]) -> int:
    """Parse the TrainConfig from ``argv`` (draccus), validate it, train, print a summary.

    ``--overwrite`` (not a TrainConfig field) lets a run replace the one its ``--out`` holds;
    without it or ``--resume true`` such a folder is refused, so nothing is lost by a forgotten flag."""
    import math

    from ..exceptions import GeoPropError

    argv = list(argv)
    overwrite = "--overwrite" in argv
    argv = [a for a in argv if a != "--overwrite"]
    cfg = parse_config(argv)
    held = [p for p in (cfg.checkpoint_path, cfg.policy_dir / "config.json") if p.is_file()]
    if held and not cfg.resume and not overwrite:
        raise GeoPropError(
            f"--out {cfg.out} already holds a run ({', '.join(str(p) for p in held)}); give --resume true to "
            "continue it, or --overwrite to train a new one over it"
        )
    from .loop import train

    result = train(cfg)
    if result.finished and math.isnan(result.train_loss):
        print(f"train: the run in {cfg.out} had already finished ({result.total_steps} steps); nothing to train")
        return 0
    state = "finished" if result.finished else f"stopped at step {result.steps} (resume with --resume true)"
    val = f", validation loss {result.val_loss:.4f}" if result.val_loss is not None else ""
    print(
        f"train: {state}; {result.steps}/{result.total_steps} steps in {result.seconds:.0f} s "
        f"({result.samples_per_s:.1f} samples/s), loss {result.train_loss:.4f}{val}; policy: {result.policy_dir}"
    )
    return 0
