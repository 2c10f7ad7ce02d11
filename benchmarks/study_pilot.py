"""Pilot measurements that size the study: training samples/s and evaluation episodes/minute of
one cell at a scale's exact settings, in a scratch folder (no result files).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/study_pilot.py --steps 100 --episodes 4
    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/study_pilot.py --variants geoprop vanilla --steps 100

Prints one line per variant with the load average (the machine is shared; quote it).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import study  # noqa: E402
import study_plan as sp  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scale", default="mini", choices=sorted(sp.SCALES))
    parser.add_argument("--task", default="sweep-into")
    parser.add_argument("--variants", nargs="+", default=["geoprop"])
    parser.add_argument("--steps", type=int, default=100, help="training steps to time")
    parser.add_argument("--episodes", type=int, default=0, help="evaluation episodes to time (0: none)")
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument("--precision", choices=["fp32", "bf16"], help="override the scale's precision")
    parser.add_argument("--out", help="scratch folder (default: a temporary one; demos are reused from it)")
    args = parser.parse_args(argv)
    import torch

    from geoprop_fk.evaluation import evaluate_policy
    from geoprop_fk.training import train

    scale = replace(sp.SCALES[args.scale], steps=args.steps)
    if args.precision:
        scale = replace(scale, precision=args.precision)
    out = Path(args.out or tempfile.mkdtemp(prefix="study_pilot_"))
    print(
        f"pilot: {scale.name} settings, {args.task}, {args.steps} steps, OMP_NUM_THREADS="
        f"{os.environ.get('OMP_NUM_THREADS')}, {scale.precision}, torch threads {torch.get_num_threads()}, out {out}",
        flush=True,
    )
    for variant in args.variants:
        cell = sp.Cell("main", args.task, variant, scale.backbones[0], 0, f"{args.task}/pilot-{variant}")
        settings = sp.run_settings(scale, cell)
        dataset = study.ensure_demos(scale, out, cell.task, cell.env)
        cfg = replace(study.train_config(scale, cell, out, dataset, settings), checkpoint_every=10**9, val_every=10**9)
        res = train(cfg)
        line = (
            f"pilot: {variant}: {res.steps} steps x {scale.batch_size} in {res.seconds:.1f} s = "
            f"{res.samples_per_s:.1f} samples/s ({res.seconds / res.steps:.2f} s/step)"
        )
        if args.episodes:
            ev = evaluate_policy(
                cfg.policy_dir,
                cell.env,
                cell.task,
                args.episodes,
                seed=sp.EVAL_SEED_START,
                n_envs=args.n_envs,
                max_steps=sp.episode_cap(scale, cell),
                progress=False,
            )
            steps = sum(e.steps for e in ev.episodes)
            line += (
                f"; eval {args.episodes} episodes ({steps} env steps, {ev.successes} successes) in {ev.wall_s:.0f} s "
                f"= {ev.wall_s / args.episodes:.1f} s/episode"
            )
        print(line + f"; load {study.load_average()}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
