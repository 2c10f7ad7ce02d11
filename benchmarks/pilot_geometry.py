"""The grounding's geometry on recorded demonstrations, before any training: how many feature cells
span the policy's crop, how far the look-ahead point lands from the current EE (in cells), and how
many cells the EE's path covers, for candidate image sizes, crops, sampling strides and look-ahead
settings.

    .venv/bin/python benchmarks/pilot_geometry.py --tasks press_button sweep-into \
        --image-sizes 64 96 --crops 56 88 --strides 4 8 16 --lookahead 1:1 4:1 8:2

Demonstrations are collected once per (task, image size) into ``--out`` (default
``outputs/pilot/demos``) and reused. Prints one table row per setting; ``--json`` writes them.
The study's resolution rules (RESULTS.md, settings): >= 11 cells across the crop, and a
look-ahead that moves a median of >= 0.5 cell from the current EE.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geoprop_fk.sim.task_names import env_kind_of


def demos(task: str, image_size: int, n: int, out: Path) -> Path:
    from geoprop_fk.data import EpisodeStore
    from geoprop_fk.sim.collect import collect_demos

    path = out / f"{task}_{image_size}.zarr"
    if path.exists() and EpisodeStore(path).n_episodes >= n:
        return path
    return collect_demos(
        env_kind_of(task), task, n, path, image_size=(image_size, image_size), progress=False, overwrite=True
    ).path


def lookahead_cells(
    positions: list[np.ndarray], camera: Any, stride: int, steps_ahead: int, history_stride: int
) -> np.ndarray:
    """|pixel of the look-ahead point - pixel of the current EE| / stride for every frame of every
    episode (the fit uses only frames of its own episode, as the policy's valid mask does)."""
    from geoprop_fk.nn.motion import QuadraticExtrapolator

    fit = QuadraticExtrapolator(4, steps_ahead=steps_ahead, stride=history_stride)
    out = []
    for pos in positions:  # (T, A, 3)
        x = torch.as_tensor(pos, dtype=torch.float64)[None]  # (1, T, A, 3)
        T = x.shape[1]
        span = fit.span
        padded = torch.cat((x[:, :1].expand(1, span - 1, *x.shape[2:]), x), 1)
        valid = torch.cat((torch.zeros(1, span - 1, dtype=torch.bool), torch.ones(1, T, dtype=torch.bool)), 1)
        pred = torch.cat(
            [fit(padded[:, t : t + span], valid[:, t : t + span], frames=1) for t in range(T)], 1
        )  # (1, T, A, 3)
        uv_now, _, _ = camera.project(x[0])
        uv_pred, _, _ = camera.project(pred[0])
        out.append(((uv_pred - uv_now).norm(dim=-1) / stride).reshape(-1).numpy())
    return np.concatenate(out)


def path_cells(positions: list[np.ndarray], camera: Any, stride: int) -> np.ndarray:
    """Distinct feature cells each episode's projected EE visits (nearest cell)."""
    counts = []
    for pos in positions:
        uv, _, _ = camera.project(torch.as_tensor(pos, dtype=torch.float64))
        cells = torch.round(uv.reshape(-1, 2) / stride).long()
        counts.append(len({tuple(c) for c in cells.tolist()}))
    return np.asarray(counts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["press_button", "sweep-into"])
    parser.add_argument("--image-sizes", nargs="+", type=int, default=[64, 96])
    parser.add_argument("--crops", nargs="+", type=int, default=[56, 88], help="one crop per image size")
    parser.add_argument("--strides", nargs="+", type=int, default=[4, 8, 16])
    parser.add_argument(
        "--lookahead", nargs="+", default=["1:1", "4:1", "8:2"], help="steps_ahead:history_stride pairs"
    )
    parser.add_argument("--keys", nargs="+", default=["ee_pos", "tcp_pos"], help="EE position keys (MetaWorld)")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--out", default="outputs/pilot/demos")
    parser.add_argument("--json", help="write the rows here")
    args = parser.parse_args(argv)
    if len(args.crops) != len(args.image_sizes):
        parser.error("give one --crops value per --image-sizes value")
    from geoprop_fk.camera import Camera
    from geoprop_fk.data import EpisodeStore
    from geoprop_fk.policy import policy_camera

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    print(
        "task | image/crop | key | stride | cells across crop | look-ahead (steps:stride) -> median cells "
        "[p25, p75] | cells on the EE path (median of episodes)"
    )
    for task in args.tasks:
        for size, crop in zip(args.image_sizes, args.crops, strict=True):
            store = EpisodeStore(demos(task, size, args.demos, out))
            name = sorted(store.attrs["cameras"])[0] if env_kind_of(task) == "metaworld" else "front"
            camera = policy_camera(Camera.from_dict(store.attrs["cameras"][name]), None, (crop, crop))
            keys = [k for k in args.keys if k in store.keys] if env_kind_of(task) == "metaworld" else ["ee_pos"]
            for key in keys:
                data = store.array(key)
                positions = [data[sl].reshape(sl.stop - sl.start, -1, 3) for sl in store.episode_slices()]
                for stride in args.strides:
                    cells = len(range(0, crop, stride))
                    looks = {}
                    for pair in args.lookahead:
                        ahead, hs = (int(v) for v in pair.split(":"))
                        d = lookahead_cells(positions, camera, stride, ahead, hs)
                        looks[pair] = [float(np.median(d)), float(np.percentile(d, 25)), float(np.percentile(d, 75))]
                    visited = float(np.median(path_cells(positions, camera, stride)))
                    row = {
                        "task": task,
                        "image": size,
                        "crop": crop,
                        "key": key,
                        "stride": stride,
                        "cells": cells,
                        "lookahead_cells": looks,
                        "path_cells": visited,
                    }
                    rows.append(row)
                    look = ", ".join(f"{p} -> {m:.2f} [{a:.2f}, {b:.2f}]" for p, (m, a, b) in looks.items())
                    print(f"{task} | {size}/{crop} | {key} | {stride} | {cells} | {look} | {visited:.0f}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
