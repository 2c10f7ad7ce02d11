#!/usr/bin/env python
"""GeoProp's success when the camera really moves, with and without online calibration.

Hypothesis (written 2026-12-20, before any run): when the rendered camera moves (someone knocked
it) and the policy keeps its old calibration, GeoProp's press_button success falls with the move's
size; keeping the calibration online from the ArUco marker on the gripper
(:class:`~geoprop_fk.calibration.online.OnlineCalibrator`) holds it within the nominal interval.
Primary comparison: online - uncorrected success at each move size, paired (the same 50 episodes,
env seeds 10000-10049, and the same move per episode for both). The policy: the study's
press_button GeoProp (Full) settings at the mini scale (64 px, 1600 steps, training seed 1),
trained on 20 demonstrations rendered with the marker (env seeds 1000-1019; held out on the
data: no evaluation episode starts from a demonstration's configuration).

Moves: a random direction per episode (``DriftSetting.random``, seed 0) of ``d`` cm and ``d``
degrees for d in --moves, from the first frame of the episode. ``--drift-mode calibration``
drifts only the calibration handed to the policy instead (the images stay; units
``drift<d>_<mode>.json``; its move-0 units are the camera mode's, the same evaluation). Resumable: demos, the training
run (its checkpoints) and every (move, mode) unit's result file are kept; a rerun continues.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/online_calibration_policy.py [--moves 0 1 2 4]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from study import train_config, train_run  # noqa: E402
from study_plan import EVAL_SEED_START, MINI, Cell, demo_seed, run_settings  # noqa: E402

from geoprop_fk.atomic_files import write_json_atomically  # noqa: E402

MODES = ("uncorrected", "online")
BASELINES = ("vanilla", "no_proprio")  # they take no camera: one mode (their actions ignore any calibration)


def cell_for(variant: str) -> Cell:
    """The study's press_button mini cell of ``variant``, training seed 1."""
    return Cell("main", "press_button", variant, "resnet18", 1, f"press_button/{variant}-s1", MINI.steps)


CELL = cell_for("geoprop")


def run_config(out: Path, cell: Cell = CELL) -> tuple[Path, object]:
    """Demos with the marker (shared by the variants; collected when missing) and ``cell``'s
    training config."""
    from geoprop_fk.experiment import ensure_demos

    size = MINI.env("tabletop").image_size
    dataset = ensure_demos(
        out / "demos_marker_s1.zarr",
        "tabletop",
        cell.task,
        MINI.demos,
        size,
        demo_seed(MINI, cell.seed),
        refuse_other=True,
        marker=True,
    )
    return dataset, train_config(MINI, cell, out, dataset, run_settings(MINI, cell))


def prepare(out: Path, cell: Cell = CELL) -> tuple[Path, Path]:
    """``cell``'s policy trained to the end on the marker demos; returns (the demos, the policy
    folder)."""
    dataset, cfg = run_config(out, cell)
    (out / cell.run).mkdir(parents=True, exist_ok=True)
    train_run(cfg, out / cell.run)
    return dataset, Path(cfg.out) / "policy"  # type: ignore[attr-defined]


def report(results: Path, moves: list[float], drift_mode: str = "camera") -> str:
    """The table (markdown) and the figure of the result files present."""
    import numpy as np

    from geoprop_fk.evaluation.stats import paired_difference, wilson_interval

    loaded = {(d, m): read_result(results / unit_name(drift_mode, d, m)) for d in moves for m in MODES}
    baselines = {
        (d, b): read_result(results / b / unit_name(drift_mode, d, "uncorrected")) for d in moves for b in BASELINES
    }
    shown = [b for b in BASELINES if any(baselines[(d, b)] is not None for d in moves)]
    nominal = loaded.get((0.0, "uncorrected"))
    lines = [
        "| move (cm, deg) | uncorrected % [95% Wilson] | online % [95% Wilson] | online - uncorrected (pp) [95% bootstrap] "
        "| calibration error at the end, uncorrected -> online (mm, deg; median) |"
        + "".join(f" {b} % [95% Wilson] | online - {b} (pp) [95% bootstrap] |" for b in shown),
        "|---|---|---|---|---|" + "---|---|" * len(shown),
    ]
    curves: dict[str, list[tuple[float, float, float, float]]] = {m: [] for m in (*MODES, *shown)}
    for d in moves:
        cells = []
        outcomes = {}
        for m in MODES:
            r = loaded[(d, m)]
            if r is None:
                cells.append("not run")
                continue
            ok = np.array([e["success"] for e in r["episodes"]], dtype=float)
            outcomes[m] = ok
            lo, hi = wilson_interval(int(ok.sum()), len(ok))
            curves[m].append((d, ok.mean(), lo, hi))
            cells.append(f"{100 * ok.mean():.0f} [{100 * lo:.0f}, {100 * hi:.0f}]")
        if len(outcomes) == 2:
            diff = paired_difference(outcomes["online"][None], outcomes["uncorrected"][None])
            cells.append(f"{100 * diff.diff:+.1f} [{100 * diff.low:+.1f}, {100 * diff.high:+.1f}]")
            cal = [e["calibration"] for e in loaded[(d, "online")]["episodes"]]
            un = (
                np.median([c["uncorrected_error_mm"] for c in cal]),
                np.median([c["uncorrected_error_deg"] for c in cal]),
            )
            on = np.median([c["final_error_mm"] for c in cal]), np.median([c["final_error_deg"] for c in cal])
            cells.append(f"{un[0]:.1f} mm, {un[1]:.2f} deg -> {on[0]:.1f} mm, {on[1]:.2f} deg")
        else:
            cells += ["-", "-"]
        for b in shown:
            r = baselines[(d, b)]
            if r is None:
                cells += ["not run", "-"]
                continue
            ok = np.array([e["success"] for e in r["episodes"]], dtype=float)
            lo, hi = wilson_interval(int(ok.sum()), len(ok))
            curves[b].append((d, ok.mean(), lo, hi))
            cells.append(f"{100 * ok.mean():.0f} [{100 * lo:.0f}, {100 * hi:.0f}]")
            if "online" in outcomes:
                diff = paired_difference(outcomes["online"][None], ok[None])
                cells.append(f"{100 * diff.diff:+.1f} [{100 * diff.low:+.1f}, {100 * diff.high:+.1f}]")
            else:
                cells.append("-")
        lines.append(f"| {d:g} | " + " | ".join(cells) + " |")
    if nominal is not None:
        ok = [e["success"] for e in nominal["episodes"]]
        lo, hi = wilson_interval(sum(ok), len(ok))
        lines.append("")
        lines.append(f"Nominal interval (no move, uncorrected): [{100 * lo:.0f}, {100 * hi:.0f}]%.")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for m, color in zip(curves, ("C3", "C0", "C2", "C7"), strict=False):
        if curves[m]:
            x, y, lo, hi = (np.array(v) for v in zip(*curves[m], strict=True))
            ax.errorbar(x, 100 * y, yerr=[100 * (y - lo), 100 * (hi - y)], marker="o", capsize=3, color=color, label=m)
    ax.set_xlabel("camera move (cm and deg, random direction per episode)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"press_button (mini, seed 1): camera moved, {MINI.episodes} paired episodes", fontsize=9)
    ax.legend(title="GeoProp's calibration; baselines", fontsize=8)
    fig.tight_layout()
    fig.savefig(results / ("success_vs_move.png" if drift_mode == "camera" else "success_vs_drift.png"), dpi=110)
    plt.close(fig)
    return "\n".join(lines)


def unit_name(drift_mode: str, d: float, mode: str) -> str:
    """A unit's result file: ``move<d>_<mode>.json`` (camera moves), ``drift<d>_<mode>.json``
    (calibration drifts); no move or drift is one unit, ``move0_<mode>.json``, for both."""
    return f"{'move' if drift_mode == 'camera' or d == 0 else 'drift'}{d:g}_{mode}.json"


def read_result(path: Path) -> dict | None:
    import json

    return json.loads(path.read_text()) if path.is_file() else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="outputs/online_policy", help="demos and the training run")
    parser.add_argument("--results", default="benchmarks/results/online_policy", help="one result file per unit")
    parser.add_argument("--moves", type=float, nargs="+", default=[0.0, 1.0, 2.0, 4.0], help="cm and degrees")
    parser.add_argument("--episodes", type=int, default=MINI.episodes)
    parser.add_argument("--envs", type=int, default=2)
    parser.add_argument("--train-only", action="store_true")
    parser.add_argument("--report", action="store_true", help="only the table and figure of the result files")
    parser.add_argument(
        "--drift-mode",
        choices=("camera", "calibration"),
        default="camera",
        help="camera: the rendered camera moves; calibration: only the calibration handed to the policy drifts",
    )
    parser.add_argument(
        "--variant",
        choices=("geoprop", *BASELINES),
        default="geoprop",
        help="the policy: GeoProp (uncorrected and online), or a baseline (no camera: one mode; results in <results>/<variant>/)",
    )
    args = parser.parse_args(argv)
    if args.report:
        print(report(Path(args.results), args.moves, args.drift_mode))
        return 0
    cell = cell_for(args.variant)
    dataset, policy_dir = prepare(Path(args.out), cell)
    if args.train_only:
        return 0
    from geoprop_fk.evaluation import evaluate_policy
    from geoprop_fk.evaluation.drift import DriftSetting
    from geoprop_fk.experiment import check_held_out

    results = Path(args.results) / ("" if args.variant == "geoprop" else args.variant)
    results.mkdir(parents=True, exist_ok=True)
    for d in args.moves:
        for mode in MODES if args.variant == "geoprop" else MODES[:1]:
            path = results / unit_name(args.drift_mode, d, mode)
            if path.is_file():
                continue
            move = DriftSetting.random(d / 100.0, d, args.episodes, seed=0) if d > 0 else None
            t0 = time.perf_counter()
            result = evaluate_policy(
                str(policy_dir),
                "tabletop",
                cell.task,
                args.episodes,
                seed=EVAL_SEED_START,
                n_envs=args.envs,
                **({"camera_move": move} if args.drift_mode == "camera" else {"drift": move}),
                online_calibration="marker" if mode == "online" else None,
                marker=True,  # the policy was trained on images with the marker: both modes show it
            )
            check_held_out(dataset, result, f"move {d:g} {mode}")  # held out on the data, not on seed labels
            record = {"move_cm_deg": d, "mode": mode, "wall_s": time.perf_counter() - t0, **result.to_dict()}
            write_json_atomically(path, record)
            print(f"{args.variant} move {d:g} {mode}: {result.summary()}", flush=True)
    print(report(Path(args.results), args.moves, args.drift_mode))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
