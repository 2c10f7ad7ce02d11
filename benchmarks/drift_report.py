"""The drift-robustness section of RESULTS.md, from what ``benchmarks/drift_notebook.py`` kept.

Reads ``drift_sweep.csv``, ``drift_augmentation.csv`` and ``drift_summary.json`` (written by
``notebooks/drift_robustness.ipynb`` in full mode and copied to ``benchmarks/results/drift/``)
and returns markdown lines: per task, GeoProp's successes per drift point, the baselines, the
drift at which GeoProp falls below them, the train-time augmentation, the recovery by
re-calibration and the online calibration under a moving camera, with the notebook's figures.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from geoprop_fk.evaluation.drift_study import KINDS

#: drift kind -> its unit, as the sweep writes it
UNITS = {kind: unit for kind, (unit, _) in KINDS.items()}


def _rows(path: Path) -> list[dict[str, Any]]:
    """The CSV's rows with the numbers as numbers (``cells``/``px`` and the differences' columns
    where present)."""
    if not path.is_file():
        return []
    numbers = {"magnitude": float, "successes": int, "episodes": int, "cells": float, "px": float}
    numbers |= {"diff": float, "diff_lo": float, "diff_hi": float}
    with path.open(newline="") as f:
        return [{k: numbers[k](v) if k in numbers and v != "" else v for k, v in r.items()} for r in csv.DictReader(f)]


def _pct(rate: float, lo: float, hi: float) -> str:
    return f"{100 * rate:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def _pp(d: dict[str, Any]) -> str:
    return f"{100 * d['diff']:+.0f} [{100 * d['diff_lo']:+.0f}, {100 * d['diff_hi']:+.0f}]"


def sweep_table(
    rows: list[dict[str, Any]], task: str, policy: str, differences: list[dict[str, Any]] | None = None
) -> list[str]:
    """One markdown table per drift kind of ``policy``'s successes/episodes per axis and magnitude.

    A sweep sized in feature cells (rows with ``cells``: each axis has its own magnitudes) gets one
    column per point in order (nominal, then the targets), each entry the drift, the median shift
    it gave in cells and the successes, with the paired difference from nominal in points [95%]
    where ``differences`` (drift_differences.csv) has it. Older sweeps (one magnitude list for
    every axis) get one column per magnitude."""
    lines: list[str] = []
    ours = [r for r in rows if r["task"] == task and r["policy"] == policy]
    diff_of = {
        (d["kind"], d["axis"], d["magnitude"]): d
        for d in differences or []
        if d["task"] == task and d["policy"] == policy
    }
    for kind, unit in UNITS.items():
        of_kind = [r for r in ours if r["kind"] == kind]
        if not of_kind:
            continue
        axes = list(dict.fromkeys(r["axis"] for r in of_kind))
        if all(isinstance(r.get("cells"), float) for r in of_kind):
            by_axis = {a: sorted((r for r in of_kind if r["axis"] == a), key=lambda r: r["magnitude"]) for a in axes}
            width = max(len(v) for v in by_axis.values())
            lines += [
                f"| {kind} | nominal | " + " | ".join(f"drift {i}" for i in range(1, width)) + " |",
                "|---|" + "---|" * width,
            ]
            for axis, points in by_axis.items():
                entries = []
                for r in points:
                    d = diff_of.get((kind, axis, r["magnitude"]))
                    text = f"{r['successes']}/{r['episodes']}"
                    if r["magnitude"] != 0.0:
                        text = f"{r['magnitude']:g} {unit} ({r['cells']:.1f} cells): " + text
                        text += f", {_pp(d)}" if d is not None else ""
                    entries.append(text)
                lines.append(f"| {axis} | " + " | ".join(entries + [""] * (width - len(entries))) + " |")
            lines.append("")
            continue
        magnitudes = sorted({r["magnitude"] for r in of_kind})
        lines += [
            "| " + kind + " | " + " | ".join(f"{m:g} {unit}" for m in magnitudes) + " |",
            "|---|" + "---|" * len(magnitudes),
        ]
        for axis in axes:
            by_m = {r["magnitude"]: r for r in of_kind if r["axis"] == axis}
            cells = [f"{by_m[m]['successes']}/{by_m[m]['episodes']}" if m in by_m else "" for m in magnitudes]
            lines.append(f"| {axis} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def crossing_lines(records: list[dict[str, Any]], paired: list[dict[str, Any]] | None = None) -> list[str]:
    """'kind: axis at m unit, ...' from the summary's crossing records (NaN: never below); with
    the paired crossings (``crossings_with_intervals``), each with the paired difference from
    the baseline there and the first drift whose interval is below 0."""

    def missing(x: Any) -> bool:
        return x is None or (isinstance(x, float) and math.isnan(x))

    lines = []
    if paired:
        for kind, unit in UNITS.items():
            parts = []
            for r in (r for r in paired if r["kind"] == kind):
                if missing(r["below"]):
                    parts.append(f"{r['axis']} never")
                    continue
                surely = (
                    "its interval never entirely below 0"
                    if missing(r["surely_below"])
                    else f"interval below 0 from {r['surely_below']:g} {unit}"
                )
                parts.append(f"{r['axis']} at {r['below']:g} {unit} ({_pp(r)} points; {surely})")
            if parts:
                lines.append(f"  - {kind}: " + ", ".join(parts))
        return lines
    for kind, unit in UNITS.items():
        of_kind = [r for r in records if r["kind"] == kind]
        if not of_kind:
            continue
        hit = [r for r in of_kind if not missing(r["magnitude"])]
        never = [r["axis"] for r in of_kind if r not in hit]
        parts = [f"{r['axis']} at {r['magnitude']:g} {unit}" for r in hit] + [f"{a} never" for a in never]
        lines.append(f"  - {kind}: " + ", ".join(parts))
    return lines


def drift_lines(drift_dir: Path, shown: Callable[[Path], str]) -> list[str]:
    """The RESULTS.md section (empty when the notebook's full mode has not been kept in ``drift_dir``)."""
    summary_path = drift_dir / "drift_summary.json"
    if not summary_path.is_file():
        return []
    summary = json.loads(summary_path.read_text())
    if summary.get("mode") != "full":
        return []
    sweep, augmented = _rows(drift_dir / "drift_sweep.csv"), _rows(drift_dir / "drift_augmentation.csv")
    differences = _rows(drift_dir / "drift_differences.csv")
    seed = summary.get("training_seed")
    episodes = summary["episodes_per_point"]
    tasks = summary["tasks"]
    lines = [
        "## Drift robustness (`notebooks/drift_robustness.ipynb`, full mode)",
        "",
        "Made by `MUJOCO_GL=egl HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1 .venv/bin/python benchmarks/drift_notebook.py "
        f"--tasks {' '.join(tasks)}" + (f" --seed {seed}" if seed is not None else "") + "` "
        f"(resumable per drift point; its last run took {summary['wall_s'] / 60:.0f} min and reused the points saved "
        "by earlier runs, BENCHMARKS.md has the whole cost); the executed notebook is "
        f"`{shown(drift_dir / 'drift_robustness_full.ipynb')}`. The study's saved policies (main table"
        + (f", training seed {seed}" if seed is not None else "")
        + f") and evaluation seeds, {episodes} episodes per point; only the calibration given to the policy drifts, "
        "the rendered images do not. Axes are the camera's OpenCV axes (z = depth; roll about z, pitch about x, yaw "
        "about y)."
        + (
            f" Each axis is swept to the drifts that move the projected EE by a median of "
            f"{', '.join(f'{c:g}' for c in summary['drift_cells'])} cells of the grounding grid; every entry is "
            "successes/episodes and the paired difference from nominal on the same episodes, in points [95% bootstrap]."
            if summary.get("drift_cells")
            else ""
        ),
        "",
    ]
    if summary.get("pixel_shift_224"):
        shifts = ", ".join(f"{name} {max(px):.1f} px" for name, px in summary["pixel_shift_224"].items())
        lines += [
            "How far a drift moves the EE's projection, measured on a 224 x 224 render of the tabletop's front camera "
            f"(the notebook's section 4): {shifts}. In a smaller image the shift shrinks in proportion; other cameras "
            "(MetaWorld's corner camera) shift by other amounts, with their distance to the EE.",
            "",
        ]
    lines += ["GeoProp's successes per drift point, per task:", ""]
    for task in tasks:
        lines += [f"### {task}", ""]
        lines += sweep_table(sweep, task, "GeoProp", differences)
        baselines = summary["baselines"].get(task, {})
        unaffected = all(v for k, v in summary["baselines_unaffected"].items() if k.startswith(f"{task}/"))
        nominal = [r for r in sweep if r["task"] == task and r["policy"] == "GeoProp" and r["magnitude"] == 0.0]
        if nominal:
            n = nominal[0]
            lines.append(f"- GeoProp at nominal: {n['successes']}/{n['episodes']}.")
        rebuilt = [
            k.split("/", 1)[1]
            for k, same in summary.get("study_policy_match", {}).items()
            if k.startswith(f"{task}/") and not same
        ]
        if rebuilt:
            lines.append(
                f"- Not the policies the study's main table evaluated: {', '.join(rebuilt)} (rebuilt with `--policies` "
                "from the same data, seed and settings, but not bit-identical). Their points here, nominal included, "
                "are their own evaluations, not the main table's cells."
            )
        lines.append(
            "- Baselines at nominal (they do not use the camera; each also run at the largest depth drift): "
            + "; ".join(f"{label} {_pct(*v)}" for label, v in baselines.items())
            + (
                ". Their successes were the same at both points."
                if unaffected
                else ". Their successes CHANGED with the drift."
            )
        )
        reference = max((v[0] for v in baselines.values()), default=float("nan"))
        lines.append(
            f"- Smallest swept drift at which GeoProp's success is below the better baseline ({100 * reference:.0f}%):"
        )
        lines += crossing_lines(summary["crossings"].get(task, []), summary.get("paired_crossings", {}).get(task))
        aug = [r for r in augmented if r["task"] == task]
        if aug:
            drift_cm, drift_deg = summary["augmentation_drift_cm_deg"]
            lines += ["", f"GeoProp trained with random drifts up to {drift_cm:g} cm and {drift_deg:g} deg:", ""]
            lines += sweep_table(augmented, task, "GeoProp + drift aug")
            # every axis's zero is one evaluation: count it once
            distinct = [r for r in aug if r["magnitude"] != 0.0] + [r for r in aug if r["magnitude"] == 0.0][:1]
            pairs = [
                (r, p)
                for r in distinct
                for p in sweep
                if p["task"] == task
                and p["policy"] == "GeoProp"
                and (p["kind"], p["axis"], p["magnitude"]) == (r["kind"], r["axis"], r["magnitude"])
            ]
            plain = sum(p["successes"] for _, p in pairs)
            with_aug = sum(r["successes"] for r, _ in pairs)
            total = sum(r["episodes"] for r, _ in pairs)
            lines.append(
                f"- Over these {len(pairs)} distinct drifts: {with_aug}/{total} successes with the augmentation, "
                f"{plain}/{total} without."
            )
        png = drift_dir / f"drift_{task}.png"
        if png.is_file():
            lines += ["", f"![drift {task}]({shown(png)})"]
        lines.append("")
    recovery = summary.get("recovery")
    if recovery:
        drift = recovery.get("drift", {})
        lines += [
            "### Recovery by hand-eye re-calibration (press_button)",
            "",
            f"The calibration is off by translation {drift.get('translation_m')} m and rotation "
            f"{drift.get('rotation_deg')} deg; hand-eye calibration on rendered board views re-estimates it.",
            "",
            "| camera given to GeoProp | pose error (mm, deg) | success |",
            "|---|---|---|",
        ]
        for name in ("nominal", "drifted", "recovered"):
            r = recovery[name]
            mm, deg = r["pose_error_mm_deg"]
            lines.append(f"| {name} | {mm:.2f}, {deg:.3f} | {_pct(r['success'], r['lo'], r['hi'])} |")
        lines.append("")
    lines += online_calibration_lines(summary.get("online_calibration"))
    for name in (
        "drift_augmentation.png",
        "drift_recovery.png",
        "drift_online_calibration.png",
        "drift_qualitative.png",
    ):
        if (drift_dir / name).is_file():
            lines += [f"![{name[:-4]}]({shown(drift_dir / name)})", ""]
    if "online_calibration" not in summary:
        lines += [
            "The kept run predates the notebook's section 5c (the rendered camera itself moves, with and without "
            "online calibration); a rerun of `benchmarks/drift_notebook.py` adds it here.",
            "",
        ]
    return lines


def online_calibration_lines(online: dict[str, Any] | None) -> list[str]:
    """Section 5c's table: success and the final calibration error per drift mode, with and
    without online calibration from the marker (empty without the summary's entry)."""
    if not online:
        return []
    move = online["move_cm_deg"]
    lines = [
        "### The camera itself moves, and online calibration (press_button)",
        "",
        f"Each episode a random move of {move:g} cm and {move:g} deg: of the calibration only (the images stay) or "
        "of the rendered camera (the policy keeps its calibration), with and without online calibration from the "
        "gripper's marker; the same episodes and moves in all four.",
        "",
        "| drift mode | online calibration | success | final calibration error (mm, deg) | uncorrected (mm) |",
        "|---|---|---|---|---|",
    ]
    for r in online["rows"]:
        mm, deg, raw = (
            r.get(k) for k in ("final calibration error mm", "final calibration error deg", "uncorrected error mm")
        )
        error = "-" if mm is None or (isinstance(mm, float) and math.isnan(mm)) else f"{mm:.2f}, {deg:.3f}"
        uncorrected = "-" if raw is None or (isinstance(raw, float) and math.isnan(raw)) else f"{raw:.1f}"
        lines.append(
            f"| {r['drift mode']} | {r['online calibration']} | {_pct(r['success'], r['lo'], r['hi'])} | {error} | "
            f"{uncorrected} |"
        )
    return [*lines, ""]
