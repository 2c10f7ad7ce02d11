"""Front camera alone against front + wrist camera, GeoProp (Full) and Vanilla, on press_button.

Written before the runs (the pre-registration):

- Question: does adding the Panda's eye-in-hand camera (robots/panda.yaml's
  ``tabletop.wrist_camera``, on ``panda_hand``) change a policy's success, and does it change
  GeoProp's and Vanilla's alike?
- Primary comparison, per variant: success(front + wrist) - success(front), paired on the same
  50 held-out episodes (env seeds 10,000-10,049) for each of 3 training seeds (1, 2, 3), each seed
  trained on its own 20 demonstrations; a 95% two-level bootstrap interval (seeds, then episodes:
  ``geoprop_fk.evaluation.stats.paired_difference``) and the smallest difference the design
  detects. Secondary: GeoProp - Vanilla with each camera set.
- Expectation: the wrist view shows the button close up during the final approach, so both
  variants may gain. GeoProp's grounded token in the wrist view sits at a nearly fixed pixel (the
  EE moves with the camera); its look-ahead point moves there. No GeoProp-specific gain is
  expected from the wrist camera itself.
- Settings: the CPU study's mini scale for press_button, unchanged (``benchmarks/study_plan.py``
  MINI: 64 px images, 56 px crops, stride-4 grounding, clean-chunk prediction, 1600 steps,
  batch 32, look-ahead 8 steps at stride 2). The only differences: every seed's demonstrations
  also record the wrist camera (the scripted expert does not look at images: the same
  trajectories), and the front + wrist policies see ``cameras=("front", "wrist")`` through one
  shared backbone. Front-only and front + wrist runs of a seed train on the same dataset (the
  front-only policy does not load the wrist images).

Every run is a resumable unit: demonstrations under ``outputs/wrist_camera/<scale>/``, training
resumes from its checkpoint, and ``<run>/result.json`` (with the per-episode ``eval.json``) is
written atomically once the run is evaluated, under ``benchmarks/results/wrist_camera/`` for the
mini scale (tracked by git). Runs go seed by seed (GeoProp front, GeoProp front + wrist, Vanilla
front, Vanilla front + wrist), so a cut-off run leaves whole seeds. A held-out check compares every
evaluation episode's initial configuration with every demonstration's.

    .venv/bin/python benchmarks/wrist_camera.py            # the 12 runs, then the report
    .venv/bin/python benchmarks/wrist_camera.py --report   # the report from the result files
    .venv/bin/python benchmarks/wrist_camera.py --quick    # machinery check: tiny, numbers mean nothing
    .venv/bin/python benchmarks/wrist_camera.py --geometry # where GeoProp's points fall in each view

``--geometry`` (after the runs) reads a trained front + wrist GeoProp policy of each seed on its
own demonstrations' windows: per camera, how often the EE and the look-ahead point are in view of
the centre crop, how far the look-ahead point lands from the EE (median, in cells of the grounding
grid) and how far the EE's grounded pixel moves over a demonstration (cells).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from study import (  # noqa: E402
    atomic_write_json,
    check_settings,
    cpu_model,
    git_commit,
    load_average,
    loss_curve,
    read_json,
    train_config,
    train_run,
    train_time,
)
from study_plan import EVAL_SEED_START, MINI, QUICK, Cell, Scale, demo_seed, run_settings  # noqa: E402

TASK = "press_button"
VARIANTS = ("geoprop", "vanilla")
CAMERA_SETS = {"front": ("front",), "front+wrist": ("front", "wrist")}
LABELS = {"geoprop": "GeoProp (Full)", "vanilla": "Vanilla"}
RESULTS = Path(__file__).resolve().parent / "results" / "wrist_camera"


def scale_of(quick: bool) -> Scale:
    return replace(QUICK, seeds=(0,)) if quick else MINI


def run_name(variant: str, cameras: str, seed: int) -> str:
    return f"{variant}-{cameras}-s{seed}"


def unit_settings(scale: Scale, variant: str, cameras: str, seed: int) -> tuple[Cell, dict[str, Any]]:
    """The run's cell (for the study's helpers) and every setting it depends on."""
    cell = Cell("main", TASK, variant, "resnet18", seed, run_name(variant, cameras, seed), scale.main_amount)
    settings = run_settings(scale, cell)
    names = CAMERA_SETS[cameras]
    settings["policy"]["cameras"] = list(names) if len(names) > 1 else None
    settings["demos"]["wrist_camera"] = True
    return cell, settings


def run_unit(scale: Scale, variant: str, cameras: str, seed: int, out: Path, results: Path, n_envs: int) -> dict:
    """Train (resuming), evaluate on the held-out episodes, write result.json and eval.json."""
    from geoprop_fk.evaluation import evaluate_policy
    from geoprop_fk.experiment import check_held_out, ensure_demos

    cell, settings = unit_settings(scale, variant, cameras, seed)
    run_dir = out / cell.run
    run_dir.mkdir(parents=True, exist_ok=True)
    check_settings(run_dir, settings, cell)
    size = scale.tabletop.image_size
    dataset = ensure_demos(
        out / f"demos_s{seed}.zarr", "tabletop", TASK, scale.demos, size, demo_seed(scale, seed), wrist_camera=True
    )
    cfg = train_config(scale, cell, out, dataset, settings)
    train_run(cfg, run_dir)
    train_s, samples_per_s, _ = train_time(run_dir)
    res = evaluate_policy(
        cfg.policy_dir,
        "tabletop",
        TASK,
        scale.episodes,
        seed=EVAL_SEED_START,
        n_envs=n_envs,
        max_steps=scale.tabletop.max_steps,
        progress=False,
    )
    check_held_out(dataset, res, cell.run)
    (results / cell.run).mkdir(parents=True, exist_ok=True)
    res.to_json(results / cell.eval_path)
    lo, hi = res.interval()
    result = {
        "run": cell.run,
        "scale": scale.name,
        "task": TASK,
        "variant": variant,
        "cameras": list(CAMERA_SETS[cameras]),
        "seed": seed,
        "success": res.successes,
        "n": res.n_episodes,
        "success_rate": res.success_rate,
        "interval": [lo, hi],
        "episode_success": [bool(e.success) for e in res.episodes],
        "eval_seeds": [e.seed for e in res.episodes],
        "train_wall_s": train_s,
        "eval_wall_s": res.wall_s,
        "samples_per_s": samples_per_s,
        "loss_curve": loss_curve(cfg.out_dir / "metrics.jsonl"),
        "held_out": "no evaluation episode starts from a demonstration's object/goal positions (checked)",
        "settings": settings,
        "git": git_commit(),
        "load_avg": load_average(),
        "cpu": cpu_model(),
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write_json(results / cell.result_path, result)
    return result


def report(scale: Scale, results: Path) -> str:
    """The per-run table and the paired differences (markdown) from the result files."""
    import numpy as np

    from geoprop_fk.evaluation.stats import paired_difference

    found: dict[tuple[str, str, int], dict] = {}
    for variant in VARIANTS:
        for cameras in CAMERA_SETS:
            for seed in scale.seeds:
                r = read_json(results / run_name(variant, cameras, seed) / "result.json")
                if r is not None:
                    found[variant, cameras, seed] = r
    lines = [
        f"Runs found: {len(found)} of {len(VARIANTS) * len(CAMERA_SETS) * len(scale.seeds)} "
        f"({TASK}, {scale.name} scale, {scale.episodes} held-out episodes per run, env seeds "
        f"{EVAL_SEED_START}-{EVAL_SEED_START + scale.episodes - 1})",
        "",
        "| variant | cameras | successes per seed | success % | train min per run (mean) |",
        "|---|---|---|---|---|",
    ]
    for variant in VARIANTS:
        for cameras in CAMERA_SETS:
            rows = [found[variant, cameras, s] for s in scale.seeds if (variant, cameras, s) in found]
            if not rows:
                continue
            per_seed = ", ".join(f"s{r['seed']} {r['success']}/{r['n']}" for r in rows)
            rate = 100 * sum(r["success"] for r in rows) / sum(r["n"] for r in rows)
            minutes = np.mean([r["train_wall_s"] for r in rows]) / 60
            lines.append(f"| {LABELS[variant]} | {cameras} | {per_seed} | {rate:.0f} | {minutes:.1f} |")

    def outcomes(variant: str, cameras: str, seeds: list[int]) -> np.ndarray:
        return np.array([found[variant, cameras, s]["episode_success"] for s in seeds], dtype=float)

    def paired(a: tuple[str, str], b: tuple[str, str], label: str) -> str | None:
        seeds = [s for s in scale.seeds if (*a, s) in found and (*b, s) in found]
        if not seeds:
            return None
        d = paired_difference(outcomes(*a, seeds), outcomes(*b, seeds))
        return (
            f"| {label} | {len(seeds)} x {d.n_episodes} | {100 * d.diff:+.1f} [{100 * d.low:+.1f}, {100 * d.high:+.1f}] "
            f"| {100 * d.detectable:.0f} |"
        )

    lines += [
        "",
        "| paired difference (pp) | seeds x episodes | difference [95% interval] | detectable at 80% power |",
        "|---|---|---|---|",
    ]
    rows = [paired((v, "front+wrist"), (v, "front"), f"{LABELS[v]}: front + wrist - front") for v in VARIANTS]
    rows += [paired(("geoprop", c), ("vanilla", c), f"GeoProp - Vanilla, {c}") for c in CAMERA_SETS]
    lines += [r for r in rows if r is not None]
    return "\n".join(lines) + "\n"


def geometry(scale: Scale, out: Path) -> str:
    """Per seed and camera: the EE and look-ahead point's visibility in the crop, the look-ahead
    distance and the EE's path length in grid cells, from a trained front + wrist GeoProp policy
    on its demonstrations (every window, centre crop)."""
    import numpy as np
    import torch

    from geoprop_fk.data import EpisodeStore
    from geoprop_fk.policy import DiffusionPolicy, stack_windows

    lines = [
        "| seed | camera | EE in view % | look-ahead in view % | look-ahead - EE, median cells | EE path per demo, median cells |",
        "|---|---|---|---|---|---|",
    ]
    for seed in scale.seeds:
        folder = out / run_name("geoprop", "front+wrist", seed) / "train" / "policy"
        if not (folder / "config.json").is_file():
            continue
        policy = DiffusionPolicy.from_pretrained(folder).eval()
        store = EpisodeStore(out / f"demos_s{seed}.zarr")
        windows = policy.demo_windows(store)
        per: dict[str, dict[str, list]] = {n: {"vis": [], "vis_pred": [], "ahead": [], "uv": []} for n in policy.views}
        episode = np.array([e for *_, e in windows.index])  # the demonstration of every window
        with torch.no_grad():
            for start in range(0, len(windows), 64):
                batch = stack_windows([windows[i] for i in range(start, min(start + 64, len(windows)))])
                images, kwargs = policy.encoder_inputs(batch, train=False)
                out_ = policy.encoder(images, **kwargs)
                for name, cam_out in out_.per_camera.items():
                    stride = policy.encoder.target_grid.stride
                    per[name]["vis"].append(cam_out.visible[:, -1, 0].numpy())
                    per[name]["vis_pred"].append(cam_out.visible_pred[:, -1, 0].numpy())
                    gap = (cam_out.uv_pred_px - cam_out.uv_px)[:, -1, 0].norm(dim=-1) / stride
                    per[name]["ahead"].append(gap.numpy())
                    per[name]["uv"].append(cam_out.uv_px[:, -1, 0].numpy() / stride)
        for name, values in per.items():
            vis, vis_pred = np.concatenate(values["vis"]), np.concatenate(values["vis_pred"])
            ahead, uv = np.concatenate(values["ahead"]), np.concatenate(values["uv"])
            lengths = [
                float(np.linalg.norm(np.diff(uv[episode == e], axis=0), axis=1).sum()) for e in np.unique(episode)
            ]
            lines.append(
                f"| {seed} | {name} | {100 * vis.mean():.0f} | {100 * vis_pred.mean():.0f} | "
                f"{np.median(ahead[vis & vis_pred]) if (vis & vis_pred).any() else float('nan'):.2f} | "
                f"{np.median(lengths):.1f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="machinery check (tiny; numbers mean nothing)")
    parser.add_argument("--report", action="store_true", help="only the report from the result files")
    parser.add_argument("--geometry", action="store_true", help="where GeoProp's points fall in each camera's view")
    parser.add_argument("--out", default=None, help="demos and runs (default outputs/wrist_camera/<scale>)")
    parser.add_argument(
        "--results", default=None, help="result files (default benchmarks/results/wrist_camera for mini)"
    )
    parser.add_argument("--envs", type=int, default=2, help="parallel evaluation envs")
    args = parser.parse_args(argv)
    scale = scale_of(args.quick)
    out = Path(args.out) if args.out else Path("outputs") / "wrist_camera" / scale.name
    results = Path(args.results) if args.results else (RESULTS if scale.name == "mini" else out / "results")
    if args.geometry:
        print(geometry(scale, out))
        return 0
    if not args.report:
        git_commit()  # cached now: the result files record the checkout the runs started from
        for seed in scale.seeds:
            for variant in VARIANTS:
                for cameras in CAMERA_SETS:
                    if (results / run_name(variant, cameras, seed) / "result.json").is_file():
                        continue
                    t0 = time.perf_counter()
                    r = run_unit(scale, variant, cameras, seed, out, results, args.envs)
                    print(
                        f"{r['run']}: {r['success']}/{r['n']} (train {r['train_wall_s'] / 60:.1f} min, "
                        f"eval {r['eval_wall_s'] / 60:.1f} min, unit {(time.perf_counter() - t0) / 60:.1f} min)",
                        flush=True,
                    )
    text = report(scale, results)
    print(text)
    if not args.quick:
        from geoprop_fk.atomic_files import write_text_atomically

        write_text_atomically(results / "report.md", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
