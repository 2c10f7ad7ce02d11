"""The study's pilot: train and evaluate candidate settings on a few tasks before the main runs,
GeoProp and Vanilla alike, in a scratch folder (never the study's result files).

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/study_pilot.py --name s1 \\
        --tasks press_button sweep-into --variants geoprop vanilla --episodes 20
    ... --name s2 --steps 1600 --prediction-type epsilon --image-size 96 --crop 88 --stride 8

Every option not given keeps the CPU study's value (``study_plan.MINI``). Each (task, variant)
is one cell of seed ``--seed`` run by ``study.run_cell`` (resumable: a cut-off pilot continues);
its line (success, loss at the end, train and eval minutes, samples/s, load) is printed and
appended to ``--log`` (``benchmarks/results/pilot/pilot.jsonl``). ``--summary`` prints every line recorded so
far; ``--report`` writes PILOT.md from that record, the geometry rows and the hand-written choice.
The geometry side of the pilot (cells across the crop, look-ahead distance) is
``benchmarks/pilot_geometry.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import study  # noqa: E402
import study_plan as sp  # noqa: E402


def pilot_scale(args: argparse.Namespace) -> sp.Scale:
    """MINI with the given options replaced (per env kind for the image settings)."""
    scale = replace(sp.MINI, name=f"pilot-{args.name}", episodes=args.episodes, seeds=(args.seed,))
    top: dict[str, object] = {}
    for option, field in (
        ("steps", "steps"),
        ("prediction_type", "prediction_type"),
        ("lookahead_steps", "lookahead_steps"),
        ("history_stride", "history_stride"),
        ("batch_size", "batch_size"),
        ("demos", "demos"),
        ("lr", "lr"),
    ):
        if getattr(args, option) is not None:
            top[field] = getattr(args, option)
    scale = replace(scale, **top)
    env_changes = {
        k: v
        for k, v in {
            "image_size": args.image_size,
            "crop": args.crop,
            "sampling_stride": args.stride,
            "ee_position_key": args.ee_key,
        }.items()
        if v is not None
    }
    tabletop = replace(scale.tabletop, **{k: v for k, v in env_changes.items() if k != "ee_position_key"})
    metaworld = replace(scale.metaworld, **env_changes)
    return replace(scale, tabletop=tabletop, metaworld=metaworld)


def summary_line(row: dict) -> str:
    return (
        f"pilot {row['name']}: {row['task']} {row['variant']} seed {row['seed']}: {row['success']}/{row['n']} "
        f"({100 * row['success'] / row['n']:.0f}%); {row['steps']} steps, final loss {row['final_loss']:.4f}, "
        f"val {row['final_val_loss']}; train {row['train_min']:.1f} min at {row['samples_per_s']:.0f} samples/s, "
        f"eval {row['eval_min']:.1f} min; load {row['load_avg']}; {row['changes']}"
    )


def pilot_report(log: Path, geometry: Path | None, decision: Path | None, command: str) -> str:
    """PILOT.md: the recorded cells (``log``), the geometry rows (``geometry``, from
    pilot_geometry.py --json) and the hand-written choice (``decision``), as markdown."""
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.is_file() else []
    lines = [
        f"Written by `{command}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from `{log.as_posix()}`"
        + (f" and `{geometry.as_posix()}`" if geometry is not None and geometry.is_file() else "")
        + "; the choice below it is written by hand.",
        "",
        "Training runs (seed 0, held-out episodes 10000 upwards; every option not listed is the CPU study's "
        "setting; samples/s is the training throughput on this 2-core machine, load the 1-, 5- and 15-minute load averages at the end):",
        "",
        "| setting | task | variant | success | steps | final train loss | final val loss | train min | "
        "eval min | samples/s | load | options |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        opts = ", ".join(f"{k}={v}" for k, v in r["changes"].items() if k not in ("name", "seed", "episodes", "n_envs"))
        lines.append(
            f"| {r['name']} | {r['task']} | {r['variant']} | {r['success']}/{r['n']} "
            f"({100 * r['success'] / r['n']:.0f}%) | {r['steps']} | {r['final_loss']:.5f} | {r['final_val_loss']} | "
            f"{r['train_min']:.1f} | {r['eval_min']:.1f} | {r['samples_per_s']:.0f} | {r['load_avg']} | "
            f"{opts or 'none'} |"
        )
    if not rows:
        lines.append("| (no cell recorded yet) |  |  |  |  |  |  |  |  |  |  |  |")
    if geometry is not None and geometry.is_file():
        geo = json.loads(geometry.read_text())
        pairs = list(dict.fromkeys(p for g in geo for p in g["lookahead_cells"]))
        lines += [
            "",
            "Geometry on 10 recorded demonstrations per task (`benchmarks/pilot_geometry.py`): feature cells across "
            "the crop, the look-ahead point's distance from the current EE in cells (median [p25, p75] over "
            "every frame; steps ahead : history stride), distinct cells the EE path visits (median episode):",
            "",
            "| task | image/crop | point | stride | cells | "
            + " | ".join(f"look-ahead {p}" for p in pairs)
            + " | path cells |",
            "|---|---|---|---|---|" + "---|" * len(pairs) + "---|",
        ]
        for g in geo:
            looks = " | ".join(
                "{:.2f} [{:.2f}, {:.2f}]".format(*g["lookahead_cells"][p]) if p in g["lookahead_cells"] else ""
                for p in pairs
            )
            lines.append(
                f"| {g['task']} | {g['image']}/{g['crop']} | {g['key']} | {g['stride']} | {g['cells']} | {looks} | "
                f"{g['path_cells']:.0f} |"
            )
    if decision is not None and decision.is_file():
        lines += ["", decision.read_text().strip()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--name", required=False, default="s1", help="label of this candidate setting")
    parser.add_argument("--tasks", nargs="+", default=["press_button"])
    parser.add_argument("--variants", nargs="+", default=["geoprop", "vanilla"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--demos", type=int)
    parser.add_argument("--lr", type=float)
    parser.add_argument("--prediction-type", choices=["epsilon", "sample"])
    parser.add_argument("--lookahead-steps", type=int)
    parser.add_argument("--history-stride", type=int)
    parser.add_argument("--image-size", type=int)
    parser.add_argument("--crop", type=int)
    parser.add_argument("--stride", type=int, help="sampling stride")
    parser.add_argument("--ee-key", help="MetaWorld's grounded point: ee_pos (hand) or tcp_pos")
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("outputs/pilot"))
    parser.add_argument(
        "--log",
        type=Path,
        default=Path("benchmarks/results/pilot/pilot.jsonl"),
        help="the pilot's record, one JSON line per cell (kept in the repository: PILOT.md is made from it)",
    )
    parser.add_argument("--summary", action="store_true", help="print the recorded lines and exit")
    parser.add_argument(
        "--report",
        type=Path,
        nargs="?",
        const=Path("benchmarks/results/pilot/PILOT.md"),
        help="write the pilot's markdown (default benchmarks/results/pilot/PILOT.md; RESULTS.md quotes it) and exit",
    )
    parser.add_argument("--geometry", type=Path, default=Path("benchmarks/results/pilot/geometry.json"))
    parser.add_argument(
        "--decision",
        type=Path,
        default=Path("benchmarks/results/pilot/decision.md"),
        help="the hand-written choice the report ends with",
    )
    args = parser.parse_args(argv)
    log = args.log
    log.parent.mkdir(parents=True, exist_ok=True)
    if args.summary:
        for line in log.read_text().splitlines() if log.is_file() else []:
            print(summary_line(json.loads(line)))
        return 0
    if args.report is not None:
        command = "benchmarks/study_pilot.py --report" + (
            f" {args.report.as_posix()}" if args.report != Path("benchmarks/results/pilot/PILOT.md") else ""
        )
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(pilot_report(log, args.geometry, args.decision, command))
        print(f"wrote {args.report}")
        return 0
    scale = pilot_scale(args)
    changes = {
        k: v
        for k, v in vars(args).items()
        if v is not None and k not in ("out", "log", "summary", "report", "geometry", "decision", "tasks", "variants")
    }
    out = args.out / args.name
    print(f"pilot {args.name}: OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, {changes}", flush=True)
    for task in args.tasks:
        for variant in args.variants:
            cell = sp.Cell(
                "main",
                task,
                variant,
                scale.backbones[0],
                args.seed,
                f"{task}/{variant}-s{args.seed}",
                scale.main_amount,
            )
            t0 = time.perf_counter()
            status, result, _ = study.result_status(scale, cell, out / "results")
            if status == "done":
                print(f"pilot {args.name}: {cell.key} is complete in {out}; reported again", flush=True)
            else:
                result = study.run_cell(scale, cell, out, out / "results", args.n_envs, "benchmarks/study_pilot.py")
            curve = result["loss_curve"]
            row = {
                "name": args.name,
                "task": task,
                "variant": variant,
                "seed": args.seed,
                "success": result["success"],
                "n": result["n"],
                "steps": result["steps"],
                "final_loss": sum(curve["loss"][-5:]) / max(1, len(curve["loss"][-5:])),
                "final_val_loss": round(curve["val_loss"][-1], 4) if curve["val_loss"] else None,
                "train_min": result["train_wall_s"] / 60,
                "eval_min": result["eval_wall_s"] / 60,
                "samples_per_s": result["samples_per_s"],
                "wall_min": (time.perf_counter() - t0) / 60,
                "load_avg": result["load_avg"],
                "changes": changes,
                "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            }
            with log.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(summary_line(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
