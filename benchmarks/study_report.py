"""Assemble the study's report (RESULTS.md) and bar charts from the cells' result files.

Only result files whose saved settings equal the current plan's are counted; the others are
listed as refused, the absent ones as missing. Seeds of one (table, task, variant, backbone,
multiple) are pooled (successes and episodes add up) before the Wilson interval.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from study_plan import EVAL_SEED_START, REPOSITORY_REPORT, Scale, is_repository_report, policy_config

from geoprop_fk.evaluation.stats import wilson_interval

RUN_FLAG = {"quick": " --quick", "paper": " --paper"}
PREDICTS = {"epsilon": "the noise (epsilon)", "sample": "the clean chunk (sample)"}
PAPER_CSV = Path(__file__).resolve().parent / "paper_metaworld_per_task.csv"
#: Our variant -> the paper CSV's column suffix.
PAPER_COLUMN = {"geoprop": "geoprop", "vanilla": "vanilla", "no_proprio": "no_proprio"}
VARIANT_LABEL = {
    "geoprop": "GeoProp (Full)",
    "vanilla": "Vanilla",
    "no_proprio": "No-Proprio",
    "geoprop_base": "Base (grounding)",
    "geoprop_mot": "+Mot",
    "geoprop_film": "+FiLM",
    "heatmap": "Heatmap",
    "rc_pe": "RC-PE",
    "vanilla_raw": "Vanilla (raw state)",
    "vanilla_matched": "Vanilla, parameter-matched",
}


def paper_numbers() -> dict[str, dict[str, float]]:
    """{task: {column: success %}} from the paper's per-task MetaWorld table."""
    rows = [line for line in PAPER_CSV.read_text().splitlines() if line and not line.startswith("#")]
    return {r["task"]: {k: float(v) for k, v in r.items() if k != "task"} for r in csv.DictReader(rows)}


def paper_value(task: str, variant: str, backbone: str) -> float | None:
    column = PAPER_COLUMN.get(variant)
    if column is None:
        return None
    prefix = "vitb" if backbone.startswith("vit") else "rn18"
    return paper_numbers().get(task, {}).get(f"{prefix}_{column}")


def pooled(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Successes, episodes, rate, Wilson interval and wall times of one entry's seeds."""
    k = sum(r["success"] for r in results)
    n = sum(r["n"] for r in results)
    lo, hi = wilson_interval(k, n)
    return {
        "k": k,
        "n": n,
        "rate": k / n if n else float("nan"),
        "interval": (lo, hi),
        "train_s": sum(r["train_wall_s"] for r in results),
        "eval_s": sum(r["eval_wall_s"] for r in results),
        "steps": max(r["steps"] for r in results),
        "samples_per_s": sum(r["samples_per_s"] for r in results) / len(results),
    }


def _fmt_pct(entry: dict[str, Any]) -> str:
    lo, hi = entry["interval"]
    return f"{100 * entry['rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def collect(
    scale: Scale, cells: list[Any], results: Path, status: Callable[..., tuple[str, Any, str]]
) -> tuple[dict[tuple, dict[str, Any]], list[str], list[str]]:
    """({(table, backbone, task, variant, multiple): pooled entry}, missing keys, refused lines)
    from the result files under ``results``."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    missing, refused = [], []
    for cell in cells:
        state, result, why = status(scale, cell, results)
        key = (cell.table, cell.backbone, cell.task, cell.variant, cell.multiple)
        groups.setdefault(key, [])
        if state == "done":
            groups[key].append(result)
        elif state == "missing":
            missing.append(f"{cell.key} ({cell.result_path})")
        else:
            refused.append(f"{cell.key} ({cell.result_path}): {why}")
    return {k: pooled(v) for k, v in groups.items() if v}, missing, refused


def bar_chart(entries: dict[tuple, dict[str, Any]], table: str, backbone: str, path: Path, title: str) -> Path | None:
    """Grouped bars (tasks x variants) with the 95% intervals as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    keys = [k for k in entries if k[0] == table and k[1] == backbone]
    if not keys:
        return None
    labels = list(dict.fromkeys(f"{k[2]}" + (f" {k[4]}x" if k[4] is not None else "") for k in keys))
    variants = list(dict.fromkeys(k[3] for k in keys))
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(labels) * max(1, len(variants)) / 2), 3.8), dpi=110)
    width = 0.8 / len(variants)
    for j, variant in enumerate(variants):
        xs, ys, err_lo, err_hi = [], [], [], []
        for i, label in enumerate(labels):
            for k in keys:
                name = f"{k[2]}" + (f" {k[4]}x" if k[4] is not None else "")
                if k[3] == variant and name == label:
                    e = entries[k]
                    xs.append(i + (j - (len(variants) - 1) / 2) * width)
                    ys.append(100 * e["rate"])
                    err_lo.append(100 * (e["rate"] - e["interval"][0]))
                    err_hi.append(100 * (e["interval"][1] - e["rate"]))
        ax.bar(xs, ys, width, yerr=np.array([err_lo, err_hi]), capsize=2, label=VARIANT_LABEL.get(variant, variant))
    ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right")
    ax.set_ylabel("success % (95% Wilson)")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def table_lines(
    entries: dict[tuple, dict[str, Any]], table: str, backbone: str, tasks: list[str], variants: list[str], paper: bool
) -> list[str]:
    """A markdown table: one row per (task[, multiple]), per variant success % [interval] (n),
    the paper's number beside ours, the mean per variant over tasks (not over snapshots), wall
    times per row."""
    rows_keys = list(dict.fromkeys((k[2], k[4]) for k in entries if k[0] == table and k[1] == backbone))
    rows_keys += [(t, None) for t in tasks if all(r[0] != t for r in rows_keys)]
    head = ["task"] + [VARIANT_LABEL.get(v, v) + (" / paper" if paper and v in PAPER_COLUMN else "") for v in variants]
    head += ["n", "steps", "train min (sum)", "eval min (sum)", "samples/s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    sums: dict[str, list[float]] = {v: [] for v in variants}
    for task, multiple in rows_keys:
        name = task + (f" ({multiple}x)" if multiple is not None else "")
        cells, ns, steps, train_s, eval_s, rates = [], set(), set(), 0.0, 0.0, []
        for v in variants:
            e = entries.get((table, backbone, task, v, multiple))
            ref = paper_value(task, v, backbone) if paper else None
            ref_text = f" / {ref:.0f}" if ref is not None else ""
            if e is None:
                cells.append("missing" + ref_text)
                continue
            cells.append(_fmt_pct(e) + ref_text)
            sums[v].append(e["rate"])
            ns.add(e["n"])
            steps.add(e["steps"])
            train_s += e["train_s"]
            eval_s += e["eval_s"]
            rates.append(e["samples_per_s"])
        rate = f"{sum(rates) / len(rates):.1f}" if rates else "-"
        minutes = [f"{train_s / 60:.1f}", f"{eval_s / 60:.1f}"] if rates else ["-", "-"]
        lines.append(
            "| "
            + " | ".join(
                [name, *cells, ",".join(map(str, sorted(ns))) or "-", ",".join(map(str, sorted(steps))) or "-"]
                + [*minutes, rate]
            )
            + " |"
        )
    if len(rows_keys) > 1 and all(multiple is None for _, multiple in rows_keys):  # not over a curve's snapshots
        means = [f"{100 * sum(s) / len(s):.1f} ({len(s)} tasks)" if s else "-" for s in (sums[v] for v in variants)]
        lines.append("| **mean** | " + " | ".join(means) + " | | | | | |")
    return lines


def settings_lines(scale: Scale, cells: list[Any]) -> list[str]:
    example = next((c for c in cells if c.env == "metaworld"), cells[0]) if cells else None
    pcfg = policy_config(scale, example) if example is not None else None
    lines = [
        f"- scale `{scale.name}`{': ' + scale.notes if scale.notes else ''}",
        f"- images {scale.image_size} px recorded, policy crop "
        + (f"{pcfg.crop_size[0]} px" if pcfg and pcfg.crop_size else "none")
        + (f" (resized to {pcfg.image_size[0]} px first)" if pcfg and pcfg.image_size else ""),
        f"- backbone(s) {', '.join(scale.backbones)}, ResNet stem width {pcfg.backbone_width if pcfg else '-'}"
        f" ({'64 = full ResNet-18' if pcfg and pcfg.backbone_width == 64 else 'reduced-width GroupNorm ResNet'}), "
        f"token width {pcfg.d_model if pcfg else '-'}, UNet {list(pcfg.down_dims) if pcfg else '-'}",
        f"- training: {scale.steps or scale.epochs} {scale.unit} per main/ablation run, batch {scale.batch_size}, "
        f"lr {scale.lr:g} (AdamW, cosine, 10% warm-up, EMA), {scale.precision}; learning curve: one run per variant "
        f"to {scale.curve_multiples[-1]}x{scale.curve_base} {scale.unit}, snapshots at "
        + ", ".join(f"{m}x" for m in scale.curve_multiples),
        f"- diffusion: DDIM {pcfg.num_inference_steps if pcfg else '-'} steps, the UNet predicts "
        f"{PREDICTS.get(pcfg.prediction_type, pcfg.prediction_type) if pcfg else '-'}, "
        f"chunk {pcfg.action_horizon if pcfg else '-'}, "
        f"{pcfg.n_action_steps if pcfg else '-'} executed per prediction, obs horizon {pcfg.obs_horizon if pcfg else '-'}",
        f"- data: {scale.demos} scripted demos per task (seeds from 0; MetaWorld camera `{scale.metaworld_camera}`, "
        f"tabletop `{scale.tabletop_camera}`), identical for every variant of a task",
        f"- evaluation: {scale.episodes} episodes per training seed x {len(scale.seeds)} seed(s) "
        f"({', '.join(map(str, scale.seeds))}), env seeds {EVAL_SEED_START}..{EVAL_SEED_START + scale.episodes - 1} "
        "(no demonstration used them: checked against each dataset's recorded seeds), "
        f"episode limit: MetaWorld {scale.max_episode_steps or 'the task default (500)'} steps, tabletop "
        f"{scale.tabletop_max_steps or 'the task default (press_button 120)'}; 95% Wilson intervals",
    ]
    return lines


def write_report(
    scale: Scale,
    cells: list[Any],
    results: Path,
    path: Path,
    command: str,
    status: Callable[..., tuple[str, Any, str]],
    sizing: str = "",
    out: Path | None = None,
    drift_dir: Path | None = None,
) -> Path:
    """Write the markdown report and one PNG per table (benchmarks/results/ for the repo's
    RESULTS.md, next to the report otherwise); returns the report path. With ``drift_dir``
    (default for the repo's RESULTS.md: benchmarks/results/drift/) the drift notebook's kept
    full-mode results are added as a section."""
    entries, missing, refused = collect(scale, cells, results, status)
    repo = REPOSITORY_REPORT.parent
    repo_report = is_repository_report(path)
    png_dir = repo / "benchmarks" / "results" if repo_report else path.parent
    if drift_dir is None and repo_report:
        drift_dir = png_dir / "drift"

    def relative(p: Path, base: Path) -> str:
        try:
            return str(Path(p).resolve().relative_to(base.resolve()))
        except ValueError:
            return str(p)

    def shown_path(p: Path) -> str:  # in the report's text
        return relative(p, repo)

    def linked_path(p: Path) -> str:  # in a markdown link
        return relative(p, path.parent)

    png_dir_text = shown_path(png_dir) + "/"
    results_text = shown_path(results)
    default_results = scale.name == "mini" and results_text == "benchmarks/results/study/mini"
    out_flag = f" --out {out}" if out is not None and Path(out) != Path("outputs/study") / scale.name else ""
    lines = [
        f"# Study results ({scale.name} scale)",
        "",
        f"Written by `benchmarks/study.py` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from the result "
        f"files under `{results_text}`; do not edit by hand. Last command: `{command}`. Reassemble with "
        f"`benchmarks/study.py {'--' + scale.name + ' ' if scale.name != 'mini' else ''}--report"
        + out_flag
        + ("" if default_results else f" --results {results_text}")
        + "`.",
        "",
        "Run the study (resumable; every rerun continues it): "
        f"`OMP_NUM_THREADS=2 .venv/bin/python benchmarks/study.py{RUN_FLAG.get(scale.name, '')} [--max-minutes M]`. "
        f"Bar charts (95% intervals as error bars): `{png_dir_text}study_<table>.png`, written once a table has results.",
        "",
        "Success % [95% Wilson interval]; the paper's number (DP, its backbone) after the slash for MetaWorld "
        "tasks. Wall times are summed over the row's cells (train: sessions that reached the cell's step).",
        "",
    ]
    tables = list(dict.fromkeys(c.table for c in cells))
    titles = {
        "main": "Main table: GeoProp vs its baselines",
        "curve": "Learning curve (snapshots of one run per variant)",
        "ablation": "Ablation, alternatives and the parameter-matched control",
    }
    for table in tables:
        for backbone in scale.backbones:
            t_cells = [c for c in cells if c.table == table and c.backbone == backbone]
            tasks = list(dict.fromkeys(c.task for c in t_cells))
            variants = list(dict.fromkeys(c.variant for c in t_cells))
            name = f"study_{table}" + (f"_{backbone}" if len(scale.backbones) > 1 else "")
            lines += [f"## {titles[table]} ({backbone})", ""]
            lines += table_lines(entries, table, backbone, tasks, variants, paper=table == "main")
            done = {k: e for k, e in entries.items() if k[0] == table and k[1] == backbone}
            if done:
                runs: dict[tuple, float] = {}  # a curve run's training counts once (its latest snapshot)
                for k, e in done.items():
                    runs[k[2:4]] = max(runs.get(k[2:4], 0.0), e["train_s"])
                train_h = sum(runs.values()) / 3600
                eval_h = sum(e["eval_s"] for e in done.values()) / 3600
                lines += [
                    "",
                    f"Wall time of this table's {len(done)} finished entries: training {train_h:.2f} h + "
                    f"evaluation {eval_h:.2f} h = {train_h + eval_h:.2f} h (a run shared with another table "
                    "counts in both).",
                ]
            png = bar_chart(entries, table, backbone, png_dir / f"{name}.png", f"{titles[table]} ({scale.name})")
            if png is not None:
                lines += ["", f"![{name}]({linked_path(png)})"]
            lines.append("")
    if any(c.variant == "vanilla_matched" for c in cells):
        from study_plan import matched_state_hidden

        lines += ["Parameter-matched Vanilla (state MLP width solved from the parameter counts):", ""]
        for task, backbone in dict.fromkeys((c.task, c.backbone) for c in cells if c.variant == "vanilla_matched"):
            m = matched_state_hidden(scale, task, backbone)
            lines.append(
                f"- {task} ({backbone}): state_hidden {m['state_hidden']} -> {m['params']:,} parameters; GeoProp "
                f"{m['geoprop_params']:,}; Vanilla at the default width {m['vanilla_params']:,}"
            )
        lines.append("")
    if drift_dir is not None:
        from drift_report import drift_lines

        lines += drift_lines(drift_dir, linked_path)
    lines += ["## Settings", "", *settings_lines(scale, cells), ""]
    if sizing:
        lines += ["Sizing (measured):", "", "```", sizing.rstrip(), "```", ""]
    lines += [f"## Missing cells ({len(missing)})", ""]
    lines += [f"- {m}" for m in missing] or ["none"]
    lines += ["", f"## Refused cells ({len(refused)}: result files made with other settings, not in the tables)", ""]
    lines += [f"- {r}" for r in refused] or ["none"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path
