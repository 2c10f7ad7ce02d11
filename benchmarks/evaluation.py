"""Evaluation throughput: episodes per minute with parallel envs against one env.

    .venv/bin/python benchmarks/evaluation.py [--episodes 8] [--max-steps 60] [--envs 2]

A small untrained tabletop policy (the CPU preset: 16-32-64-128 GroupNorm ResNet-18, 84 px
crops of 96 px images, UNet 64-128-256, 10 DDIM steps) on press_button; every episode runs
to ``--max-steps`` (the policy is untrained), so both settings do the same work. The same seeds
in both; their per-seed outcomes are checked to agree. Wall time includes the policy load and
the worker start-up (spawned processes import torch and MuJoCo); "steady" excludes it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import print_table  # noqa: E402

from geoprop_fk.evaluation import evaluate_policy  # noqa: E402
from geoprop_fk.policy import DiffusionPolicy, PolicyConfig  # noqa: E402
from geoprop_fk.sim.tabletop import TabletopEnv  # noqa: E402

TASK = "press_button"


def small_policy(directory: Path, encoder: str) -> Path:
    env = TabletopEnv("panda", TASK, image_size=(96, 96), render_images=False)
    camera, low, high = env.camera("front"), env.action_space.low, env.action_space.high
    env.close()
    config = PolicyConfig.cpu(encoder=encoder, robot="panda", camera="front", action_dim=len(low))
    torch.manual_seed(0)
    return DiffusionPolicy(config, camera, action_stats={"min": low, "max": high}).save_pretrained(directory)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=8, help="episodes per setting (default: %(default)s)")
    parser.add_argument("--max-steps", type=int, default=60, help="steps per episode (default: %(default)s)")
    parser.add_argument("--envs", type=int, default=2, help="parallel envs to compare with 1 (default: %(default)s)")
    parser.add_argument("--encoder", default="geoprop", help="policy encoder (default: %(default)s)")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads of the main process (inference) (default: %(default)s)"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        path = small_policy(Path(tmp) / "policy", args.encoder)
        rows, results = [], {}
        for n_envs in (1, args.envs):
            r = evaluate_policy(
                path, "tabletop", TASK, args.episodes, n_envs=n_envs, max_steps=args.max_steps, progress=False
            )
            results[n_envs] = r
            startup = r.extra["startup_s"]
            steady = 60.0 * r.n_episodes / (r.wall_s - startup)
            rows.append(
                [
                    str(n_envs),
                    f"{r.wall_s:.1f}",
                    f"{startup:.1f}",
                    f"{r.episodes_per_minute:.1f}",
                    f"{steady:.1f}",
                    f"{sum(e.steps for e in r.episodes) / (r.wall_s - startup):.0f}",
                ]
            )
    print(
        f"{args.encoder} CPU-preset policy, tabletop {TASK}, {args.episodes} episodes x {args.max_steps} steps, "
        f"torch threads {torch.get_num_threads()}"
    )
    print_table(["envs", "wall s", "start-up s", "episodes/min", "steady episodes/min", "steady steps/s"], rows)
    one, many = results[1], results[args.envs]
    same = [(e.seed, e.success, e.steps) for e in one.episodes] == [(e.seed, e.success, e.steps) for e in many.episodes]
    drift = np.abs(
        np.array([e.final_ee_pos for e in one.episodes]) - np.array([e.final_ee_pos for e in many.episodes])
    ).max()
    steady = [60.0 * r.n_episodes / (r.wall_s - r.extra["startup_s"]) for r in (one, many)]
    print(
        f"ratio {args.envs} envs / 1 env: episodes/min {many.episodes_per_minute / one.episodes_per_minute:.2f}x "
        f"(with start-up), {steady[1] / steady[0]:.2f}x (steady); same per-seed outcomes: {same}, "
        f"max final EE difference {drift:.1e} m"
    )


if __name__ == "__main__":
    main()
