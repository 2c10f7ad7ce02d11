"""Training-step precision (fp32 vs bf16 autocast) and the look-ahead horizon's geometry.

    .venv/bin/python benchmarks/training_setup.py [--dataset DIR.zarr]

1. Samples/s of one GeoProp training step (AdamW on ``compute_loss``, batch 32), fp32 and bf16
   autocast interleaved, at 64 px images / 56 px crops and 96 / 84 px: the ratio decides
   ``TrainConfig.precision``'s default.
2. How far the EE moves in the image per control step (camera resized to 224 px; in pixels and
   stride-16 cells), 1/2/4/8 steps ahead: what ``lookahead_steps`` looks at.
Datasets are collected here (tabletop ``press_button``) unless given.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from geoprop_fk.camera import Camera
from geoprop_fk.data import EpisodeStore
from geoprop_fk.policy import PolicyConfig
from geoprop_fk.sim.collect import collect_demos
from geoprop_fk.training import TrainConfig, build_policy


def dataset(size: int, n: int, folder: Path) -> Path:
    return collect_demos(
        "tabletop", "press_button", n, folder / f"press_{size}.zarr", image_size=(size, size), progress=False
    ).path


def precision(path: Path, crop: int, repeats: int = 6) -> None:
    cfg = TrainConfig(
        dataset=str(path),
        out=tempfile.mkdtemp(),
        steps=10,
        batch_size=32,
        policy=PolicyConfig(
            encoder="geoprop", camera="front", crop_size=(crop, crop), action_horizon=16, n_action_steps=8
        ),
    )
    policy, ds, _ = build_policy(cfg)
    opt = torch.optim.AdamW(policy.parameters(), 1e-4)
    batch = torch.utils.data.default_collate([ds[i] for i in range(32)])
    times: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for rep in range(repeats):
        for prec in ("fp32", "bf16"):
            t = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=prec == "bf16"):
                loss = policy.compute_loss(batch, torch.Generator().manual_seed(rep))
            loss.backward()
            opt.step()
            opt.zero_grad()
            if rep:  # the first round warms up
                times[prec].append(time.perf_counter() - t)
    med = {k: float(np.median(v)) for k, v in times.items()}
    size = EpisodeStore(path).attrs["image_size"][0]
    print(
        f"{size} px images, {crop} px crops: fp32 {32 / med['fp32']:.1f} samples/s, bf16 autocast "
        f"{32 / med['bf16']:.1f} samples/s -> bf16/fp32 speed {med['fp32'] / med['bf16']:.2f}x"
    )


def lookahead(path: Path) -> None:
    store = EpisodeStore(path)
    cam = Camera.from_dict(store.attrs["cameras"]["front"]).resized(224, 224)
    uv, _, _ = cam.project(store.array("ee_pos")[:, 0])
    for k in (1, 2, 4, 8):
        d = np.concatenate([np.linalg.norm(uv[sl][k:] - uv[sl][:-k], axis=-1) for sl in store.episode_slices()])
        print(f"  {k} steps ahead: median {np.median(d):.2f} px = {np.median(d) / 16:.2f} cells at 224 px")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--demos", type=int, default=20, help="demos per collected dataset (default: 20)")
    args = parser.parse_args()
    torch.set_num_threads(2)
    folder = Path(tempfile.mkdtemp())
    small, large = dataset(64, args.demos, folder), dataset(96, max(3, args.demos // 5), folder)
    print("1. training step, GeoProp CPU miniature, batch 32")
    precision(small, 56)
    precision(large, 84)
    print("2. EE motion per control step, tabletop press_button (20 Hz), camera at 224 px")
    lookahead(small)


if __name__ == "__main__":
    main()
