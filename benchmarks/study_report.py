"""Assemble the study's report (RESULTS.md) and figures from the cells' result files.

Only result files whose saved settings equal the current plan's are counted; the others are
listed as refused, the absent ones as missing. An entry (table, task, variant, steps) pools its
seeds: successes add up for the Wilson interval, and the per-episode outcomes of every seed feed
the paired comparisons (``geoprop_fk.evaluation.paired_difference``: a two-level bootstrap over
seeds and episodes, the same episodes for both variants).
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from study_plan import EVAL_SEED_START, REPOSITORY_REPORT, Scale, is_repository_report, policy_config

from geoprop_fk.evaluation.result import EvaluationResult
from geoprop_fk.evaluation.stats import paired_difference, pooled_difference, wilson_interval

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


#: Where the first word of a label would name two variants (the per-seed column).
SHORT_LABEL = {"vanilla_raw": "Vanilla-raw", "vanilla_matched": "Vanilla-matched"}


def short_label(variant: str) -> str:
    return SHORT_LABEL.get(variant) or VARIANT_LABEL.get(variant, variant).split(" ")[0]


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


#: The floor rule: a task where every main variant stays below this is reported as "floor" and
#: enters no mean; the pilot's bar for a reported task's best variant is BAR.
FLOOR, BAR = 0.15, 0.40
#: The primary comparisons (pre-registered in benchmarks/study_preregistration.md).
PRIMARY = (("geoprop", "vanilla"), ("geoprop", "no_proprio"))
PREREGISTRATION = Path(__file__).resolve().parent / "study_preregistration.md"
#: Beside the result files: the reading of a finished table, written by hand (the report quotes it).
READING_FILES = {
    "main": "READING.md",
    "curve": "READING_curve.md",
    "ablation": "READING_ablation.md",
    "drift": "READING.md",  # beside the drift notebook's kept results
}
READING_FILE = READING_FILES["main"]


def pooled(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Successes, episodes, rate, Wilson interval, wall times and per-seed outcomes of one entry."""
    results = sorted(results, key=lambda r: r["seed"])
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
        "seeds": [r["seed"] for r in results],
        "per_seed": [r["success"] for r in results],
        "outcomes": {r["seed"]: [bool(x) for x in r.get("episode_success", [])] for r in results},
        "metrics": {  # the evaluation's METRICS, mean over seeds (numbers only)
            name: float(np.mean([r["metrics"][name] for r in results]))
            for name, value in results[0].get("metrics", {}).items()
            if isinstance(value, (int, float)) and all(name in r.get("metrics", {}) for r in results)
        },
        "loss_curves": {r["seed"]: r.get("loss_curve") for r in results},
        "commits": sorted({((r.get("git") or {}).get("commit") or "?")[:7] for r in results}),
    }


def _fmt_pct(entry: dict[str, Any]) -> str:
    lo, hi = entry["interval"]
    return f"{100 * entry['rate']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def paired_outcomes(a: dict[str, Any], b: dict[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
    """(seeds, episodes) outcome matrices of two entries on their common seeds (None: no common
    seed with per-episode outcomes of equal length)."""
    common = [s for s in a["outcomes"] if s in b["outcomes"] and a["outcomes"][s] and b["outcomes"][s]]
    common = [s for s in common if len(a["outcomes"][s]) == len(b["outcomes"][s])]
    if not common:
        return None
    return np.array([a["outcomes"][s] for s in common]), np.array([b["outcomes"][s] for s in common])


def regime(entries: list[dict[str, Any]]) -> str:
    """'floor' (every variant below FLOOR), 'below bar' (best below BAR) or 'off the floor'."""
    best = max(e["rate"] for e in entries)
    return "floor" if best < FLOOR else "below bar" if best < BAR else "off the floor"


def _fmt_diff(d: Any) -> str:
    return f"{100 * d.diff:+.1f} [{100 * d.low:+.1f}, {100 * d.high:+.1f}]"


def collect(
    scale: Scale, cells: list[Any], results: Path, status: Callable[..., tuple[str, Any, str]]
) -> tuple[dict[tuple, dict[str, Any]], list[str], list[str]]:
    """({(table, backbone, task, variant, steps): pooled entry}, missing keys, refused lines)
    from the result files under ``results``."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    missing, refused = [], []
    for cell in cells:
        state, result, why = status(scale, cell, results)
        key = (cell.table, cell.backbone, cell.task, cell.variant, cell.steps)
        groups.setdefault(key, [])
        if state == "done":
            if "metrics" not in result and (results / cell.eval_path).is_file():  # a cell run before METRICS
                result["metrics"] = EvaluationResult.from_json(results / cell.eval_path).metrics()
            groups[key].append(result)
        elif state == "missing":
            missing.append(f"{cell.key} ({cell.result_path})")
        else:
            refused.append(f"{cell.key} ({cell.result_path}): {why}")
    return {k: pooled(v) for k, v in groups.items() if v}, missing, refused


#: METRICS the success table shows already (the metrics table lists the others).
IN_SUCCESS_TABLE = {"successes", "episodes", "success", "lo", "hi", "wall_s"}


def metric_lines(entries: dict[tuple, dict[str, Any]], table: str, backbone: str, variants: list[str]) -> list[str]:
    """A markdown table of the evaluations' other metrics (geoprop_fk.evaluation.METRICS), mean over seeds."""
    chosen = [(k, e) for k, e in entries.items() if k[0] == table and k[1] == backbone and k[3] in variants]
    names = sorted({n for _, e in chosen for n in e["metrics"]} - IN_SUCCESS_TABLE)
    if not names:
        return []
    lines = ["| task | variant | " + " | ".join(names) + " |", "|" + "---|" * (len(names) + 2)]
    for (_, _, task, variant, steps), e in sorted(chosen, key=lambda x: (x[0][2], x[0][4], variants.index(x[0][3]))):
        values = [f"{e['metrics'][n]:.3g}" if n in e["metrics"] else "-" for n in names]
        lines.append(f"| {task} ({steps}) | {VARIANT_LABEL.get(variant, variant)} | " + " | ".join(values) + " |")
    return ["", "Other episode metrics (mean over seeds):", "", *lines]


def _row_label(table: str, task: str, steps: int, unit: str) -> str:
    return f"{task} ({steps} {unit})" if table == "curve" else task


def bar_chart(
    entries: dict[tuple, dict[str, Any]], table: str, backbone: str, path: Path, title: str, unit: str
) -> Path | None:
    """Grouped bars (rows x variants) with the 95% Wilson intervals as error bars and each
    seed's rate as a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in entries if k[0] == table and k[1] == backbone]
    if not keys:
        return None
    labels = list(dict.fromkeys(_row_label(table, k[2], k[4], unit) for k in keys))
    variants = list(dict.fromkeys(k[3] for k in keys))
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(labels) * max(1, len(variants)) / 2), 3.8), dpi=110)
    width = 0.8 / len(variants)
    for j, variant in enumerate(variants):
        xs, ys, err_lo, err_hi, dots_x, dots_y = [], [], [], [], [], []
        for i, label in enumerate(labels):
            for k in keys:
                if k[3] == variant and _row_label(table, k[2], k[4], unit) == label:
                    e = entries[k]
                    x = i + (j - (len(variants) - 1) / 2) * width
                    xs.append(x)
                    ys.append(100 * e["rate"])
                    err_lo.append(100 * (e["rate"] - e["interval"][0]))
                    err_hi.append(100 * (e["interval"][1] - e["rate"]))
                    per_seed_n = e["n"] / len(e["seeds"])
                    dots_x += [x] * len(e["per_seed"])
                    dots_y += [100 * k_seed / per_seed_n for k_seed in e["per_seed"]]
        ax.bar(xs, ys, width, yerr=np.array([err_lo, err_hi]), capsize=2, label=VARIANT_LABEL.get(variant, variant))
        ax.plot(dots_x, dots_y, ".", ms=3, color="k")
    ax.axhline(100 * FLOOR, color="grey", lw=0.8, ls=":")
    ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right")
    ax.set_ylabel("success % (95% Wilson; dots: seeds)")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def loss_figure(entries: dict[tuple, dict[str, Any]], table: str, backbone: str, task: str, path: Path) -> Path | None:
    """One panel per cell of a task (rows: variants, columns: seeds): train loss and validation
    loss (EMA weights) against the optimiser step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in entries if k[0] == table and k[1] == backbone and k[2] == task]
    if not keys:
        return None
    seeds = sorted({s for k in keys for s in entries[k]["loss_curves"]})
    fig, axes = plt.subplots(
        len(keys), len(seeds), figsize=(2.6 * len(seeds), 1.9 * len(keys)), dpi=100, squeeze=False, sharey=True
    )
    for r, k in enumerate(keys):
        for c, seed in enumerate(seeds):
            ax = axes[r][c]
            curve = entries[k]["loss_curves"].get(seed)
            if curve and curve["step"]:
                ax.plot(curve["step"], curve["loss"], lw=0.8, label="train")
                ax.plot(curve["val_step"], curve["val_loss"], "o-", ms=2, lw=0.8, label="validation")
            ax.set_yscale("log")
            ax.grid(alpha=0.3)
            ax.set_title(f"{VARIANT_LABEL.get(k[3], k[3])}, seed {seed}", fontsize=7)
            ax.tick_params(labelsize=6)
    axes[0][0].legend(fontsize=6)
    fig.suptitle(f"{task}: loss per cell ({table} table)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def table_lines(
    entries: dict[tuple, dict[str, Any]],
    table: str,
    backbone: str,
    rows: list[tuple[str, int]],
    variants: list[str],
    paper: bool,
    unit: str,
) -> list[str]:
    """A markdown table: one row per (task[, steps]), per variant success % [Wilson] over its
    seeds, the paper's number beside ours (MetaWorld), the seeds' successes, wall times."""
    head = ["task"] + [VARIANT_LABEL.get(v, v) + (" / paper" if paper and v in PAPER_COLUMN else "") for v in variants]
    head += ["successes per seed", "seeds x episodes", "train min (sum)", "eval min (sum)", "samples/s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for task, steps in rows:
        cells, per_seed, design, train_s, eval_s, rates = [], [], set(), 0.0, 0.0, []
        for v in variants:
            e = entries.get((table, backbone, task, v, steps))
            ref = paper_value(task, v, backbone) if paper else None
            ref_text = f" / {ref:.0f}" if ref is not None else ""
            if e is None:
                cells.append("missing" + ref_text)
                continue
            cells.append(_fmt_pct(e) + ref_text)
            per_seed.append(f"{short_label(v)} {', '.join(map(str, e['per_seed']))}")
            design.add(f"{len(e['seeds'])} x {e['n'] // max(1, len(e['seeds']))}")
            train_s += e["train_s"]
            eval_s += e["eval_s"]
            rates.append(e["samples_per_s"])
        rate = f"{sum(rates) / len(rates):.0f}" if rates else "-"
        minutes = [f"{train_s / 60:.0f}", f"{eval_s / 60:.0f}"] if rates else ["-", "-"]
        row = [
            _row_label(table, task, steps, unit),
            *cells,
            "; ".join(per_seed) or "-",
            ", ".join(sorted(design)) or "-",
        ]
        lines.append("| " + " | ".join(row + minutes + [rate]) + " |")
    return lines


def comparison_lines(
    entries: dict[tuple, dict[str, Any]], backbone: str, tasks: list[str], steps: int
) -> tuple[list[str], dict[str, Any]]:
    """The primary comparisons per task (paired differences with their bootstrap intervals and
    the smallest detectable difference), the regime of every task, and the pooled estimate over
    the tasks off the floor. Returns (lines, {"regime": {task: ...}, "pooled": {pair: diff}})."""
    head = ["task", "regime (best variant)"]
    head += [f"{short_label(a)} - {VARIANT_LABEL[b]} (pp) [95%]" for a, b in PRIMARY]
    head += ["detectable at 80% power (pp)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    regimes, pooled_pairs = {}, {pair: [] for pair in PRIMARY}
    for task in tasks:
        main = [entries.get(("main", backbone, task, v, steps)) for v in ("geoprop", "vanilla", "no_proprio")]
        if any(e is None for e in main):
            lines.append(f"| {task} | incomplete | " + " | ".join("-" for _ in PRIMARY) + " | - |")
            continue
        regimes[task] = regime(main)
        best = max(main, key=lambda e: e["rate"])
        diffs, detectable = [], []
        for a, b in PRIMARY:
            pair = paired_outcomes(
                entries[("main", backbone, task, a, steps)], entries[("main", backbone, task, b, steps)]
            )
            if pair is None:
                diffs.append("no paired outcomes")
                continue
            d = paired_difference(*pair)
            diffs.append(_fmt_diff(d))
            detectable.append(f"{100 * d.detectable:.0f}")
            if regimes[task] != "floor":
                pooled_pairs[(a, b)].append(pair)
        lines.append(
            f"| {task} | {regimes[task]} ({100 * best['rate']:.0f}%) | "
            + " | ".join(diffs)
            + f" | {', '.join(detectable)} |"
        )
    pooled_out = {}
    lines.append("")
    off = [t for t, r in regimes.items() if r != "floor"]
    for (a, b), pairs in pooled_pairs.items():
        if not pairs:
            continue
        d = pooled_difference(pairs)
        pooled_out[(a, b)] = d
        lines.append(
            f"- Pooled over the {len(pairs)} tasks off the floor ({', '.join(off)}), each weighted equally: "
            f"{VARIANT_LABEL[a]} - {VARIANT_LABEL[b]} = {_fmt_diff(d)} pp; the design detects "
            f"{100 * d.detectable:.0f} pp at 80% power."
        )
    floor = [t for t, r in regimes.items() if r == "floor"]
    if floor:
        lines.append(f"- Floor (every variant below {100 * FLOOR:.0f}%; in no mean): {', '.join(floor)}.")
    below = [t for t, r in regimes.items() if r == "below bar"]
    if below:
        lines.append(f"- Best variant below the pilot's {100 * BAR:.0f}% bar (reported, pooled): {', '.join(below)}.")
    return lines, {"regime": regimes, "pooled": pooled_out}


#: The ablation's references: each of its variants against the full adapter and against the main table's Vanilla.
ABLATION_REFERENCES = (("ablation", "geoprop"), ("main", "vanilla"))


def ablation_comparison_lines(
    entries: dict[tuple, dict[str, Any]], backbone: str, tasks: list[str], variants: list[str], steps: int
) -> list[str]:
    """Per ablation task and variant: its paired difference to GeoProp (Full) and to Vanilla (the
    main table's run of the same seeds), with the two-level bootstrap interval, on the seeds both
    entries have."""
    head = ["task", "variant", "seeds"]
    head += [f"- {VARIANT_LABEL[ref]} (pp) [95%]" for _, ref in ABLATION_REFERENCES] + ["detectable (pp)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for task in tasks:
        for variant in variants:
            entry = entries.get(("ablation", backbone, task, variant, steps))
            if entry is None or variant == "geoprop":
                continue
            diffs, detectable, seeds = [], [], set(entry["seeds"])
            for table, ref in ABLATION_REFERENCES:
                other = entries.get((table, backbone, task, ref, steps))
                pair = paired_outcomes(entry, other) if other is not None else None
                if pair is None:
                    diffs.append("-")
                    continue
                seeds &= set(other["seeds"])
                d = paired_difference(*pair)
                diffs.append(_fmt_diff(d))
                detectable.append(f"{100 * d.detectable:.0f}")
            row = [task, VARIANT_LABEL.get(variant, variant), ", ".join(map(str, sorted(seeds))) or "-"]
            lines.append("| " + " | ".join(row + diffs + [", ".join(detectable) or "-"]) + " |")
    return lines


def reading_lines(reading: Path, shown: Callable[[Path], str]) -> list[str]:
    """A hand-written reading of a finished table or sweep, quoted as it is (nothing when absent)."""
    if not reading.is_file():
        return []
    head = f"Reading (written by hand after the runs, `{shown(reading)}`):"
    return ["", head, "", *reading.read_text().strip().splitlines()]


def settings_lines(scale: Scale, cells: list[Any]) -> list[str]:
    lines = [f"- scale `{scale.name}`{': ' + scale.notes if scale.notes else ''}"]
    for kind in ("tabletop", "metaworld"):
        example = next((c for c in cells if c.env == kind), None)
        if example is None:
            continue
        env = scale.env(kind)
        pcfg = policy_config(scale, example)
        lines.append(
            f"- {kind}: images {env.image_size} px recorded (camera `{env.camera}`), policy crop {env.crop} px, "
            f"grounding grid stride {env.sampling_stride or 16} = {env.cells_across_crop} x {env.cells_across_crop} "
            f"cells across the crop"
            + (f", grounded point `{pcfg.ee_position_key}`" if kind == "metaworld" else ", grounded point the EE link")
            + f"; evaluation episode cap {env.max_steps or 'the task default'}"
        )
    pcfg = policy_config(scale, cells[0]) if cells else None
    if pcfg is None:
        return lines
    lines += [
        f"- backbone(s) {', '.join(scale.backbones)}, ResNet stem width {pcfg.backbone_width}"
        f" ({'64 = full ResNet-18' if pcfg.backbone_width == 64 else 'reduced-width GroupNorm ResNet'}), "
        f"token width {pcfg.d_model}, UNet {list(pcfg.down_dims)}, global token: {pcfg.spatial_softmax_keypoints} "
        "spatial-softmax keypoints",
        f"- look-ahead: quadratic fit to {pcfg.history} EE positions {pcfg.history_stride} control steps apart, "
        f"extrapolated {pcfg.lookahead_steps} steps ahead",
        f"- training: {scale.main_amount} {scale.unit} per main/ablation run, batch {scale.batch_size}, "
        f"lr {scale.lr:g} (AdamW, cosine, 10% warm-up, EMA), {scale.precision}; learning curve: separate runs of "
        + ", ".join(f"{n}" for n in scale.curve_steps)
        + f" {scale.unit}, each with its own full schedule",
        f"- diffusion: DDIM {pcfg.num_inference_steps} steps, the UNet predicts "
        f"{PREDICTS.get(pcfg.prediction_type, pcfg.prediction_type)}, chunk {pcfg.action_horizon}, "
        f"{pcfg.n_action_steps} executed per prediction, obs horizon {pcfg.obs_horizon}",
        f"- data: {scale.demos} scripted demos per task and training seed"
        + (" (seed s: its own demonstrations, from env seed 1000 s)" if scale.demos_per_seed else " (from env seed 0)")
        + ", identical for every variant of a (task, seed)",
        f"- seeds: main {', '.join(map(str, scale.seeds))}; ablation "
        f"{', '.join(map(str, scale.ablation_seeds or scale.seeds))}; curve {', '.join(map(str, scale.curve_seeds or scale.seeds))}",
        f"- evaluation: {scale.episodes} episodes per training seed, env seeds {EVAL_SEED_START}.."
        f"{EVAL_SEED_START + scale.episodes - 1} for every variant and seed (paired); held out on the data: each "
        "cell's evaluation episodes are checked to start from object/goal positions that no demonstration of its "
        "dataset started from; 95% Wilson intervals per entry, paired differences with a two-level bootstrap "
        "(10,000 draws of seeds, then episodes within each seed)",
    ]
    return lines


def write_report(
    scale: Scale,
    cells: list[Any],
    results: Path,
    path: Path,
    command: str,
    status: Callable[..., tuple[str, Any, str]],
    out: Path | None = None,
    drift_dir: Path | None = None,
    pilot: Path | None = None,
) -> Path:
    """Write the markdown report and its figures (benchmarks/results/ for the repo's RESULTS.md,
    next to the report otherwise); returns the report path. With ``drift_dir`` (default for the
    repo's RESULTS.md: benchmarks/results/drift/) the drift notebook's kept full-mode results are
    added as a section; with ``pilot`` (default for the repo's: benchmarks/results/pilot/PILOT.md)
    the pilot's record joins the settings."""
    entries, missing, refused = collect(scale, cells, results, status)
    repo = REPOSITORY_REPORT.parent
    repo_report = is_repository_report(path)
    png_dir = repo / "benchmarks" / "results" if repo_report else path.parent
    if drift_dir is None and repo_report:
        drift_dir = png_dir / "drift"
    if pilot is None and repo_report:
        pilot = png_dir / "pilot" / "PILOT.md"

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
    commits = sorted({c for e in entries.values() for c in e["commits"]})
    lines = [
        f"# Study results ({scale.name} scale)",
        "",
        f"Written by `benchmarks/study.py` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from the result "
        f"files under `{results_text}`; do not edit by hand. Last command: `{command}`. Reassemble with "
        f"`benchmarks/study.py {'--' + scale.name + ' ' if scale.name != 'mini' else ''}--report"
        + out_flag
        + ("" if default_results else f" --results {results_text}")
        + "`."
        + (f" The cells ran at commit(s) {', '.join(commits)} (each result file records its own)." if commits else ""),
        "",
        "Run the study (resumable; every rerun continues it): "
        f"`OMP_NUM_THREADS=2 .venv/bin/python benchmarks/study.py{RUN_FLAG.get(scale.name, '')} [--max-minutes M]`. "
        f"Figures: `{png_dir_text}study_<table>.png` (success), `{png_dir_text}study_loss_<task>.png` (the loss "
        "of every cell).",
        "",
        "MetaWorld results measured before 2026-12-19 are gone from this report: MetaWorld ignored the reset "
        "seed, so their 'held-out' episodes replayed the demonstrations' configurations.",
        "",
    ]
    if scale.name == "mini" and PREREGISTRATION.is_file():
        lines += [
            "## The primary comparison (written down before the main runs)",
            "",
            f"From `{shown_path(PREREGISTRATION)}` (its git history dates it):",
            "",
            *("> " + line if line else ">" for line in PREREGISTRATION.read_text().strip().splitlines()),
            "",
        ]
    titles = {
        "main": "Main table: GeoProp vs its baselines",
        "curve": "Learning curve (separate runs, each with its full schedule)",
        "ablation": "Ablation, alternatives and the parameter-matched control",
    }
    for table in dict.fromkeys(c.table for c in cells):
        for backbone in scale.backbones:
            t_cells = [c for c in cells if c.table == table and c.backbone == backbone]
            rows = list(dict.fromkeys((c.task, c.steps) for c in t_cells))
            variants = list(dict.fromkeys(c.variant for c in t_cells))
            name = f"study_{table}" + (f"_{backbone}" if len(scale.backbones) > 1 else "")
            lines += [f"## {titles[table]} ({backbone})", ""]
            lines += [
                "Success % [95% Wilson] over the seeds' episodes pooled; the paper's number (DP, its backbone) "
                "after the slash for MetaWorld tasks.",
                "",
            ]
            lines += table_lines(entries, table, backbone, rows, variants, paper=table == "main", unit=scale.unit)
            lines += metric_lines(entries, table, backbone, variants)
            if table == "main":
                tasks = list(dict.fromkeys(t for t, _ in rows))
                comp, _ = comparison_lines(entries, backbone, tasks, scale.main_amount)
                lines += ["", "Paired differences (same episodes for every variant and seed):", "", *comp]
                lines += reading_lines(results / READING_FILES[table], shown_path)
                for task in tasks:
                    png = loss_figure(entries, table, backbone, task, png_dir / f"study_loss_{task}.png")
                    if png is not None:
                        lines += ["", f"![loss {task}]({linked_path(png)})"]
            if table == "ablation":
                tasks = list(dict.fromkeys(t for t, _ in rows))
                comp = ablation_comparison_lines(entries, backbone, tasks, variants, scale.main_amount)
                if len(comp) > 2:
                    lines += ["", "Paired differences (same episodes and seeds; Vanilla is the main table's run):", ""]
                    lines += comp
            if table != "main":
                lines += reading_lines(results / READING_FILES[table], shown_path)
            done = {k: e for k, e in entries.items() if k[0] == table and k[1] == backbone}
            if done:
                train_h = sum(e["train_s"] for e in done.values()) / 3600
                eval_h = sum(e["eval_s"] for e in done.values()) / 3600
                lines += [
                    "",
                    f"Wall time of this table's {len(done)} finished entries: training {train_h:.2f} h + "
                    f"evaluation {eval_h:.2f} h = {train_h + eval_h:.2f} h (a run shared with another table "
                    "counts in both).",
                ]
            png = bar_chart(
                entries, table, backbone, png_dir / f"{name}.png", f"{titles[table]} ({scale.name})", scale.unit
            )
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

        drift = drift_lines(drift_dir, linked_path)
        lines += drift
        if drift:
            lines += [*reading_lines(drift_dir / READING_FILES["drift"], shown_path)[1:], ""]  # after a blank
    lines += ["## Settings", "", *settings_lines(scale, cells), ""]
    if pilot is not None and pilot.is_file():
        lines += [f"How the pilot chose them (`{shown_path(pilot)}`, written by the pilot's scripts):", ""]
        lines += pilot.read_text().strip().splitlines()
        lines.append("")
    lines += [f"## Missing cells ({len(missing)})", ""]
    lines += [f"- {m}" for m in missing] or ["none"]
    lines += ["", f"## Refused cells ({len(refused)}: result files made with other settings, not in the tables)", ""]
    lines += [f"- {r}" for r in refused] or ["none"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path
